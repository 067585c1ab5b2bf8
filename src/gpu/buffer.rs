//! Buffer creation, uploads and readbacks.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};

use bytemuck::Pod;

use crate::error::{Error, Result};

use super::GpuContext;

/// Usage of every storage buffer we make: bound to kernels, filled by uploads, copied out.
pub const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

/// Rounds a size up to the next of 2^k or 1.5·2^k, so buffers sized for one input can be
/// reused for nearby sizes (less than 50 % waste).
pub fn size_class(n: u64) -> u64 {
    if n <= 4 {
        return 4;
    }
    let p = n.next_power_of_two();
    let three_quarters = p / 4 * 3;
    if n <= three_quarters {
        three_quarters
    } else {
        p
    }
}

impl GpuContext {
    /// A storage buffer of `bytes` (at least 4), checked against the device's limits.
    pub fn storage(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
        self.buffer(label, bytes, STORAGE)
    }

    /// A buffer of `bytes` (at least 4) with `usage`, checked against the device's limits on
    /// a buffer and on a storage binding.
    pub fn buffer(
        &self,
        label: &str,
        bytes: u64,
        usage: wgpu::BufferUsages,
    ) -> Result<wgpu::Buffer> {
        let bytes = bytes.max(4).next_multiple_of(4);
        let limits = self.limits();
        let max = limits
            .max_buffer_size
            .min(limits.max_storage_buffer_binding_size);
        if bytes > max {
            return Err(Error::TooLarge(format!(
                "buffer `{label}` needs {bytes} bytes; this device binds at most {max}"
            )));
        }
        Ok(self.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes,
            usage,
            mapped_at_creation: false,
        }))
    }

    /// A storage buffer holding `data`.
    pub fn upload<T: Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buffer = self.storage(label, bytes.len() as u64)?;
        self.write(&buffer, 0, data);
        Ok(buffer)
    }

    /// Writes `data` at `offset` bytes into `buffer` (queue-ordered).
    pub fn write<T: Pod>(&self, buffer: &wgpu::Buffer, offset: u64, data: &[T]) {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if !bytes.is_empty() {
            self.queue().write_buffer(buffer, offset, bytes);
        }
    }

    /// Copies `count` elements from `buffer` at element `start` back to the CPU, blocking
    /// until the GPU is done. For tests and tools; the matcher uses [`Readback`].
    pub fn read<T: Pod>(
        &self,
        buffer: &wgpu::Buffer,
        start: usize,
        count: usize,
    ) -> Result<Vec<T>> {
        if count == 0 {
            // A staging buffer holds at least 4 bytes; nothing of it is asked for.
            return Ok(Vec::new());
        }
        let mut rb = Readback::new(self, "read", (count * std::mem::size_of::<T>()) as u64);
        let mut enc = self
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("read"),
            });
        rb.record(&mut enc, buffer, (start * std::mem::size_of::<T>()) as u64);
        self.queue().submit([enc.finish()]);
        rb.wait(self)
    }
}

/// A staging buffer for reading results back, reused across calls.
pub struct Readback {
    staging: wgpu::Buffer,
    size: u64,
}

impl Readback {
    /// A staging buffer of `size` bytes.
    pub fn new(gpu: &GpuContext, label: &str, size: u64) -> Self {
        let size = size.max(4).next_multiple_of(4);
        let staging = gpu.device().create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { staging, size }
    }

    /// The staging buffer's size in bytes.
    pub fn size(&self) -> u64 {
        self.size
    }

    /// Records a copy of this readback's size from `src` at `offset`.
    pub fn record(&mut self, enc: &mut wgpu::CommandEncoder, src: &wgpu::Buffer, offset: u64) {
        enc.copy_buffer_to_buffer(src, offset, &self.staging, 0, self.size);
    }

    /// The staging buffer, for copies recorded elsewhere.
    pub fn staging(&self) -> &wgpu::Buffer {
        &self.staging
    }

    /// Maps and reads the staging buffer, blocking the thread until the GPU is done.
    pub fn wait<T: Pod>(&self, gpu: &GpuContext) -> Result<Vec<T>> {
        self.wait_for(gpu, None)
    }

    /// [`Readback::wait`] for the copy recorded in submission `index`: later submissions may
    /// still run (the matcher's next layer, recorded before this readback).
    pub fn wait_for<T: Pod>(
        &self,
        gpu: &GpuContext,
        index: Option<wgpu::SubmissionIndex>,
    ) -> Result<Vec<T>> {
        let state = self.start_map();
        // Another thread polling the same device may be the one that runs our callback, a
        // moment after our own poll returned; give it time once the GPU is idle.
        let mut idle_since: Option<std::time::Instant> = None;
        let result = loop {
            let polled = gpu.device().poll(wgpu::PollType::Wait {
                submission_index: index.clone(),
                timeout: None,
            });
            if let Err(e) = polled {
                // A destroyed device never gets the submission; its lost callback runs on a
                // wait for whatever it did get.
                let _ = gpu.device().poll(wgpu::PollType::wait_indefinitely());
                gpu.check_lost()?;
                return Err(Error::Gpu {
                    context: "waiting for the GPU".into(),
                    source: Box::new(e),
                });
            }
            if let Some(r) = state.lock().expect("readback state").result.take() {
                break Some(r);
            }
            let since = *idle_since.get_or_insert_with(std::time::Instant::now);
            if since.elapsed() > std::time::Duration::from_secs(10) {
                break None;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        };
        self.finish(result)
    }

    /// Maps and reads the staging buffer without blocking the thread: a helper thread waits
    /// for the GPU, and the buffer-map callback wakes the future, so an executor (or a render
    /// loop that polls once per frame) keeps running, and nothing spins, while the GPU works.
    /// Where the caller drives the device ([`GpuContext::set_caller_polls`]) there is no
    /// helper thread: each poll of the future polls the device without blocking.
    pub async fn wait_async<T: Pod>(&self, gpu: &GpuContext) -> Result<Vec<T>> {
        self.wait_async_for(gpu, None).await
    }

    /// [`Readback::wait_async`] for the copy recorded in submission `index` (see
    /// [`Readback::wait_for`]).
    pub async fn wait_async_for<T: Pod>(
        &self,
        gpu: &GpuContext,
        index: Option<wgpu::SubmissionIndex>,
    ) -> Result<Vec<T>> {
        let state = self.start_map();
        let result = MapFuture {
            gpu: gpu.clone(),
            state,
            index,
        }
        .await;
        if let Some(Err(_)) = &result {
            // As in `wait_for`: a destroyed device's lost callback runs on a wait.
            let _ = gpu.device().poll(wgpu::PollType::wait_indefinitely());
            gpu.check_lost()?;
        }
        self.finish(result)
    }

    fn start_map(&self) -> Arc<Mutex<MapState>> {
        let state = Arc::new(Mutex::new(MapState::default()));
        let s = state.clone();
        self.staging
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |r| {
                let mut s = s.lock().expect("readback state");
                s.result = Some(r.map_err(|e| e.to_string()));
                if let Some(w) = s.waker.take() {
                    w.wake();
                }
            });
        state
    }

    fn finish<T: Pod>(&self, result: Option<std::result::Result<(), String>>) -> Result<Vec<T>> {
        match result {
            Some(Ok(())) => {}
            Some(Err(e)) => {
                return Err(Error::Gpu {
                    context: "mapping a readback buffer".into(),
                    source: e.into(),
                })
            }
            None => {
                return Err(Error::DeviceLost(
                    "the readback never completed (device lost?)".into(),
                ))
            }
        }
        let view = self
            .staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| Error::Gpu {
                context: "reading a mapped buffer".into(),
                source: Box::new(e),
            })?;
        let out = bytemuck::pod_collect_to_vec(&view[..]);
        drop(view);
        self.staging.unmap();
        Ok(out)
    }
}

#[derive(Default)]
struct MapState {
    result: Option<std::result::Result<(), String>>,
    waker: Option<Waker>,
    /// Whether a thread already waits on the device for this map.
    polling: bool,
}

struct MapFuture {
    gpu: GpuContext,
    state: Arc<Mutex<MapState>>,
    index: Option<wgpu::SubmissionIndex>,
}

impl Future for MapFuture {
    type Output = Option<std::result::Result<(), String>>;

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        if let Err(e) = self.gpu.device().poll(wgpu::PollType::Poll) {
            return Poll::Ready(Some(Err(e.to_string())));
        }
        let mut s = self.state.lock().expect("readback state");
        if let Some(r) = s.result.take() {
            return Poll::Ready(Some(r));
        }
        s.waker = Some(cx.waker().clone());
        // A caller that drives the device runs the map callback from its own polls; in a
        // browser the page's event loop runs it.
        let driven = self.gpu.caller_polls() || cfg!(target_arch = "wasm32");
        if !driven && !std::mem::replace(&mut s.polling, true) {
            // On native nothing drives wgpu's callbacks but polls of the device: one thread
            // blocks until the copy's submission is done; the map callback then wakes us.
            let device = self.gpu.device().clone();
            let state = self.state.clone();
            let submission_index = self.index.clone();
            std::thread::spawn(move || {
                let wait = wgpu::PollType::Wait {
                    submission_index,
                    timeout: None,
                };
                if let Err(e) = device.poll(wait) {
                    let mut s = state.lock().expect("readback state");
                    s.result.get_or_insert(Err(e.to_string()));
                    if let Some(w) = s.waker.take() {
                        w.wake();
                    }
                }
            });
        }
        Poll::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_are_monotone_and_tight() {
        assert_eq!(size_class(1), 4);
        assert_eq!(size_class(5), 6);
        assert_eq!(size_class(7), 8);
        assert_eq!(size_class(1000), 1024);
        assert_eq!(size_class(700), 768);
        let mut last = 0;
        for n in 1..5000u64 {
            let c = size_class(n);
            assert!(
                c >= n && c >= last && (c as f64) < (n as f64 * 1.5).max(5.0),
                "{n} -> {c}"
            );
            last = c;
        }
    }
}
