//! Pipelines made ready before their first use, each one timed.
//!
//! Drivers compile at different moments: most when a pipeline is created, lavapipe (Mesa's
//! llvmpipe) at a pipeline's first dispatch, in its queue thread. So a matcher or extractor
//! whose pipelines were only created would still compile inside its first call, minutes on a
//! cold cache, with nothing to show for it. [`GpuContext::prepare_pipelines`] dispatches every
//! pipeline created since its last call once, with no workgroups (nothing runs, nothing is
//! read or written), times each, tells a progress hook, and stores wgpu's pipeline cache.

use super::Instant;
use std::sync::Arc;

use crate::error::{Error, Result};

use super::pipeline::{BindKind, Kernel};
use super::GpuContext;

/// Where [`GpuContext::prepare_pipelines`] stands, as its progress hook is told: before each
/// pipeline (`next` is its name) and once at the end (`done == total`, `next` is `None`).
#[derive(Clone, Copy, Debug)]
pub struct PrepareProgress<'a> {
    /// Pipelines prepared so far in this call.
    pub done: usize,
    /// Pipelines this call prepares.
    pub total: usize,
    /// The pipeline being prepared now.
    pub next: Option<&'a str>,
    /// The adapter's name, for the message.
    pub adapter: &'a str,
}

/// Called as pipelines are prepared (see [`GpuContext::set_prepare_hook`]).
pub type PrepareHook = Arc<dyn Fn(&PrepareProgress) + Send + Sync>;

impl GpuContext {
    /// Compiles every pipeline created since the last call by dispatching it once with no
    /// workgroups, so that the driver's compilation happens now rather than inside the first
    /// match or extraction; records how long each took ([`super::PipelineCache::timings`],
    /// also logged at debug level) and writes wgpu's pipeline cache file where one is used.
    /// Matchers and extractors call this when they are built; it costs a fraction of a
    /// millisecond per pipeline once the driver's cache is warm.
    ///
    /// In a browser this does nothing: WebGPU compiles when a pipeline is created, and a
    /// dispatch there could not be waited for.
    pub fn prepare_pipelines(&self) -> Result<()> {
        let pending = self.pipelines().take_pending();
        if cfg!(target_arch = "wasm32") {
            return Ok(());
        }
        if !pending.is_empty() {
            let hook = self.prepare_hook();
            let adapter = self.adapter().name.clone();
            let total = pending.len();
            let tell = |done: usize, next: Option<&str>| {
                if let Some(h) = &hook {
                    h(&PrepareProgress {
                        done,
                        total,
                        next,
                        adapter: &adapter,
                    });
                }
            };
            for (done, kernel) in pending.iter().enumerate() {
                tell(done, Some(&kernel.name));
                let start = Instant::now();
                self.dispatch_empty(kernel)?;
                let took = start.elapsed();
                log::debug!("pipeline {}: first dispatch {took:.1?}", kernel.name);
                self.pipelines().record_first_dispatch(&kernel.name, took);
            }
            tell(total, None);
        }
        self.pipelines().store()
    }

    /// One dispatch of no workgroups on throwaway buffers of the smallest sizes the kernel
    /// binds, waited for.
    fn dispatch_empty(&self, kernel: &Kernel) -> Result<()> {
        let device = self.device();
        let buffers: Vec<wgpu::Buffer> = kernel
            .bindings
            .iter()
            .map(|b| {
                let usage = match b.kind {
                    BindKind::Uniform => wgpu::BufferUsages::UNIFORM,
                    BindKind::ReadOnly | BindKind::ReadWrite => wgpu::BufferUsages::STORAGE,
                };
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("prepare"),
                    size: b.min_size.max(16).next_multiple_of(16),
                    usage,
                    mapped_at_creation: false,
                })
            })
            .collect();
        let entries: Vec<wgpu::BindGroupEntry> = kernel
            .bindings
            .iter()
            .zip(&buffers)
            .map(|(b, buffer)| wgpu::BindGroupEntry {
                binding: b.index,
                resource: buffer.as_entire_binding(),
            })
            .collect();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("prepare"),
            layout: &kernel.layout,
            entries: &entries,
        });
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("prepare"),
        });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(&kernel.name),
                timestamp_writes: None,
            });
            pass.set_pipeline(&kernel.pipeline);
            // Binding 0, the parameter block, is bound with a dynamic offset.
            pass.set_bind_group(0, &group, &[0]);
            pass.dispatch_workgroups(0, 0, 0);
        }
        let index = self.queue().submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader {
                file: kernel.name.clone(),
                line: 0,
                column: 0,
                message: format!("wgpu rejected the first dispatch of {}: {e}", kernel.name),
            });
        }
        device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(index),
                timeout: None,
            })
            .map_err(|e| Error::Gpu {
                context: format!("compiling {}", kernel.name),
                source: Box::new(e),
            })?;
        self.check_lost()
    }
}

/// A hook that tells a person at a terminal (standard error) that GPU kernels are being
/// compiled, with the count done, for [`GpuContext::set_prepare_hook`]: the line is rewritten
/// in place, then replaced by one with the total time if preparing took a second or more (a
/// cold driver cache, typically a device's first run), or cleared if it was quick. When
/// standard error is not a terminal it prints nothing, so logs and error output stay as they
/// were.
pub fn stderr_progress() -> PrepareHook {
    use std::io::{IsTerminal, Write};
    let start = std::sync::Mutex::new(Instant::now());
    let terminal = std::io::stderr().is_terminal();
    Arc::new(move |p: &PrepareProgress| {
        if !terminal {
            return;
        }
        let mut start = start.lock().unwrap_or_else(|e| e.into_inner());
        if p.done == 0 {
            *start = Instant::now();
        }
        let elapsed = start.elapsed().as_secs_f64();
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r\x1b[2K");
        match p.next {
            Some(_) => {
                let _ = write!(
                    err,
                    "Compiling GPU kernels for {} (once per device and driver): {}/{}",
                    p.adapter, p.done, p.total
                );
            }
            None if elapsed >= 1.0 => {
                let _ = writeln!(err, "Compiled {} GPU kernels in {elapsed:.1} s", p.total);
            }
            None => {}
        }
        let _ = err.flush();
    })
}
