//! GPU work that a render loop polls once per frame, without an executor.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll, Waker};

/// A future of GPU work (an extraction, a match, or a chain of them in one `async` block)
/// that a frame loop polls once per frame instead of awaiting: [`Pending::poll`] never blocks.
///
/// With [`crate::GpuContext::set_caller_polls`] on, polling it is all the driving the work
/// needs (each poll polls the device without blocking) and no thread of this crate waits for
/// the GPU. A typical frame:
///
/// ```no_run
/// # use lightglue_wgpu::{Pending, Result};
/// # fn frame(task: &mut Option<Pending<'static, Result<usize>>>) {
/// if let Some(done) = task.as_mut().and_then(Pending::poll) {
///     *task = None;
///     // use `done`; draw from the buffers it wrote
/// }
/// // record and submit this frame's rendering, which never waits for the task
/// # }
/// ```
pub struct Pending<'a, T> {
    future: Option<Pin<Box<dyn Future<Output = T> + 'a>>>,
}

impl<'a, T> Pending<'a, T> {
    /// Starts nothing: the work runs as far as it can at each [`Pending::poll`].
    pub fn new(future: impl Future<Output = T> + 'a) -> Self {
        Self {
            future: Some(Box::pin(future)),
        }
    }

    /// Runs the work as far as it can without blocking: its output once done (exactly once),
    /// else `None`.
    pub fn poll(&mut self) -> Option<T> {
        let future = self.future.as_mut()?;
        match future
            .as_mut()
            .poll(&mut Context::from_waker(Waker::noop()))
        {
            Poll::Ready(v) => {
                self.future = None;
                Some(v)
            }
            Poll::Pending => None,
        }
    }

    /// Whether the output was taken by [`Pending::poll`].
    pub fn is_done(&self) -> bool {
        self.future.is_none()
    }
}
