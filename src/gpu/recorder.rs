//! Recording dispatches: uniform parameters, cached bind groups, one encoder per submission.

use std::collections::HashMap;

use bytemuck::Pod;

use crate::error::{Error, Result};

use super::pipeline::Kernel;
use super::profiler::Profiler;
use super::GpuContext;

/// Parameter blocks of one submission, packed at the device's uniform offset alignment and
/// uploaded with a single `write_buffer` before submit.
struct UniformArena {
    buffer: wgpu::Buffer,
    capacity: u64,
    align: u64,
    data: Vec<u8>,
}

impl UniformArena {
    const SLOT_MAX: u64 = 256;

    fn new(device: &wgpu::Device, align: u64, capacity: u64) -> Self {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("uniform arena"),
            size: capacity,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            buffer,
            capacity,
            align,
            data: Vec::new(),
        }
    }

    fn push(&mut self, bytes: &[u8]) -> u32 {
        assert!(
            bytes.len() as u64 <= Self::SLOT_MAX,
            "parameter block too large"
        );
        let offset = self.data.len().next_multiple_of(self.align as usize);
        self.data.resize(offset, 0);
        self.data.extend_from_slice(bytes);
        offset as u32
    }
}

/// What a [`Recorder`] keeps from one recording to the next: bind groups keyed by kernel and
/// buffers (the same workspace buffers are bound every layer and every call, so they are
/// created once), the uniform arena, and the profiler when one is on.
#[derive(Default)]
pub struct RecorderState {
    groups: HashMap<(wgpu::ComputePipeline, Vec<wgpu::Buffer>), wgpu::BindGroup>,
    arena: Option<UniformArena>,
    /// When set, every pass records its GPU time under the recorder's current stage.
    pub profiler: Option<Profiler>,
    /// (dispatches, compute passes) of the last submission.
    last: (u32, u32),
}

impl RecorderState {
    /// (dispatches, compute passes) of the last submission recorded with this state.
    pub fn last_submission(&self) -> (u32, u32) {
        self.last
    }
}

/// How a dispatch uses a buffer: it must be how the shader declares the binding
/// (`var<storage, read>` or `var<storage, read_write>`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    Write,
}

/// A buffer for the shader binding of that name (see [`read()`] and [`write()`]).
#[derive(Clone, Copy, Debug)]
pub struct Bind<'a> {
    name: &'a str,
    access: Access,
    buffer: &'a wgpu::Buffer,
}

/// `buffer` for the read-only binding `name`.
pub fn read<'a>(name: &'a str, buffer: &'a wgpu::Buffer) -> Bind<'a> {
    Bind {
        name,
        access: Access::Read,
        buffer,
    }
}

/// `buffer` for the read-write binding `name`.
pub fn write<'a>(name: &'a str, buffer: &'a wgpu::Buffer) -> Bind<'a> {
    Bind {
        name,
        access: Access::Write,
        buffer,
    }
}

/// The buffers of `binds` in the order of `kernel`'s bindings, or what does not fit the
/// shader's interface: a binding without a buffer or with two, a name the entry point does
/// not use, a buffer read where the shader writes (or the reverse), a parameter block of the
/// wrong size.
fn arrange(
    kernel: &Kernel,
    params_size: usize,
    binds: &[Bind],
) -> std::result::Result<Vec<wgpu::Buffer>, (String, String)> {
    if params_size != kernel.params_size as usize {
        return Err((
            kernel.bindings[0].name.clone(),
            format!(
                "the uniform block is {} bytes in WGSL, {params_size} in Rust",
                kernel.params_size
            ),
        ));
    }
    if let Some(b) = binds
        .iter()
        .find(|b| !kernel.bindings[1..].iter().any(|k| k.name == b.name))
    {
        return Err((
            b.name.to_string(),
            "no such binding is used by this entry point".into(),
        ));
    }
    let mut out = Vec::with_capacity(binds.len());
    for k in &kernel.bindings[1..] {
        let mut named = binds.iter().filter(|b| b.name == k.name);
        let (Some(b), None) = (named.next(), named.next()) else {
            let n = binds.iter().filter(|b| b.name == k.name).count();
            return Err((k.name.clone(), format!("{n} buffers given, one expected")));
        };
        let wanted = if k.writes {
            Access::Write
        } else {
            Access::Read
        };
        if b.access != wanted {
            return Err((
                k.name.clone(),
                format!(
                    "the entry point {} it, the dispatch binds it with `{}`",
                    if k.writes { "writes" } else { "only reads" },
                    match b.access {
                        Access::Read => "read",
                        Access::Write => "write",
                    }
                ),
            ));
        }
        out.push(b.buffer.clone());
    }
    Ok(out)
}

/// Records dispatches into one command encoder.
pub struct Recorder<'a> {
    gpu: &'a GpuContext,
    cache: &'a mut RecorderState,
    encoder: wgpu::CommandEncoder,
    pending: Vec<Pending>,
    params: Vec<u8>,
    stage: &'static str,
    label: String,
    /// Validation, out-of-memory and internal errors of this recording are caught here
    /// rather than reaching the device's uncaptured-error handler (which panics by default).
    scopes: Vec<wgpu::ErrorScopeGuard>,
    /// The first dispatch that did not fit its kernel's interface; `submit` returns it.
    error: Option<Error>,
    /// Dispatches and compute passes recorded so far.
    dispatches: u32,
    passes: u32,
}

struct Pending {
    stage: &'static str,
    kernel: std::sync::Arc<Kernel>,
    buffers: Vec<wgpu::Buffer>,
    offset: u32,
    groups: Groups,
}

/// Workgroups of a recorded dispatch.
enum Groups {
    Fixed([u32; 3]),
    Indirect(wgpu::Buffer, u64),
}

/// How many workgroups a dispatch runs.
#[derive(Clone, Copy, Debug)]
pub enum Grid<'a> {
    /// Known when recording.
    Groups([u32; 3]),
    /// Read by the GPU from `args` at `offset` (three u32) when the dispatch runs; `most` is
    /// what it can be at most, checked against the device's limits.
    Indirect {
        /// The arguments' buffer (`INDIRECT` usage).
        args: &'a wgpu::Buffer,
        /// Byte offset of (x, y, z).
        offset: u64,
        /// Upper bound of (x, y, z).
        most: [u32; 3],
    },
}

impl<'a> Recorder<'a> {
    /// Starts recording; `cache` keeps bind groups across recordings.
    pub fn new(gpu: &'a GpuContext, cache: &'a mut RecorderState, label: &str) -> Self {
        let scopes = [
            wgpu::ErrorFilter::Internal,
            wgpu::ErrorFilter::OutOfMemory,
            wgpu::ErrorFilter::Validation,
        ]
        .into_iter()
        .map(|f| gpu.device().push_error_scope(f))
        .collect();
        let encoder = gpu
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        Self {
            gpu,
            cache,
            encoder,
            pending: Vec::new(),
            params: Vec::new(),
            stage: "other",
            label: label.to_string(),
            scopes,
            error: None,
            dispatches: 0,
            passes: 0,
        }
    }

    /// Labels the dispatches that follow (for the profiler).
    pub fn stage(&mut self, stage: &'static str) {
        self.stage = stage;
    }

    /// Queues `kernel` over `groups` workgroups with `params` as its uniform block and each
    /// storage binding's buffer named in `binds` (any order). A dispatch that does not fit the
    /// kernel's reflected interface is not recorded; `submit` returns its error, which names
    /// the shader, the entry point and the binding.
    pub fn dispatch<P: Pod>(
        &mut self,
        kernel: &std::sync::Arc<Kernel>,
        params: &P,
        binds: &[Bind],
        groups: [u32; 3],
    ) {
        self.dispatch_bytes(
            kernel,
            bytemuck::bytes_of(params),
            binds,
            Grid::Groups(groups),
        )
    }

    /// [`Recorder::dispatch`] over a [`Grid`], which may be read by the GPU.
    pub fn dispatch_on<P: Pod>(
        &mut self,
        kernel: &std::sync::Arc<Kernel>,
        params: &P,
        binds: &[Bind],
        grid: Grid,
    ) {
        self.dispatch_bytes(kernel, bytemuck::bytes_of(params), binds, grid)
    }

    /// [`Recorder::dispatch`] with the uniform block as bytes (for generated kernels).
    pub(crate) fn dispatch_bytes(
        &mut self,
        kernel: &std::sync::Arc<Kernel>,
        params: &[u8],
        binds: &[Bind],
        grid: Grid,
    ) {
        if self.error.is_some() {
            return;
        }
        let buffers = match arrange(kernel, params.len(), binds) {
            Ok(b) => b,
            Err((binding, message)) => {
                self.error = Some(Error::Binding {
                    kernel: kernel.name.clone(),
                    binding,
                    message,
                });
                return;
            }
        };
        let (groups, most) = match grid {
            Grid::Groups(g) => (Groups::Fixed(g), g),
            Grid::Indirect { args, offset, most } => (Groups::Indirect(args.clone(), offset), most),
        };
        if most.contains(&0) {
            return;
        }
        let limit = self.gpu.limits().max_compute_workgroups_per_dimension;
        if most.iter().any(|&g| g > limit) {
            self.error = Some(Error::TooLarge(format!(
                "{}: {most:?} workgroups, this device dispatches at most {limit} per dimension",
                kernel.name
            )));
            return;
        }
        let align = self.gpu.limits().min_uniform_buffer_offset_alignment as usize;
        let offset = self.params.len().next_multiple_of(align);
        self.params.resize(offset, 0);
        self.params.extend_from_slice(params);
        self.pending.push(Pending {
            stage: self.stage,
            kernel: kernel.clone(),
            buffers,
            offset: offset as u32,
            groups,
        });
    }

    /// Records dispatches queued so far into the encoder (keeps their order with copies).
    fn flush_dispatches(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let device = self.gpu.device();
        let align = self.gpu.limits().min_uniform_buffer_offset_alignment as u64;
        let need = (self.params.len() as u64 + UniformArena::SLOT_MAX).next_multiple_of(align);
        // Flushes within one recording (split by copies) append; the next recording starts
        // over at 0, which is safe because write_buffer is ordered after earlier submits.
        let grow = match &self.cache.arena {
            Some(a) => a.capacity < a.data.len() as u64 + need,
            None => true,
        };
        if grow {
            let cap = (need * 2).max(64 * 1024).next_power_of_two();
            self.cache.arena = Some(UniformArena::new(device, align, cap));
            self.cache.groups.clear();
        }
        let arena = self.cache.arena.as_mut().expect("arena");
        let base = arena.push(&[]);
        arena.data.extend_from_slice(&self.params);
        self.gpu
            .queue()
            .write_buffer(&arena.buffer, base as u64, &arena.data[base as usize..]);
        let arena_buffer = arena.buffer.clone();
        let pending: Vec<(Pending, wgpu::BindGroup)> = self
            .pending
            .drain(..)
            .map(|p| {
                let key = (p.kernel.pipeline.clone(), p.buffers.clone());
                let group = self.cache.groups.entry(key).or_insert_with(|| {
                    let mut entries = vec![wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                            buffer: &arena_buffer,
                            offset: 0,
                            size: wgpu::BufferSize::new(UniformArena::SLOT_MAX),
                        }),
                    }];
                    for (binding, b) in p.kernel.bindings[1..].iter().zip(&p.buffers) {
                        entries.push(wgpu::BindGroupEntry {
                            binding: binding.index,
                            resource: b.as_entire_binding(),
                        });
                    }
                    device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some(&p.kernel.name),
                        layout: &p.kernel.layout,
                        entries: &entries,
                    })
                });
                (p, group.clone())
            })
            .collect();
        // One compute pass for everything between two copies: wgpu orders the dispatches of
        // a pass by their bindings, so a pass per dispatch only costs encoding. A profiler
        // needs a pass per stage to time it.
        let mut i = 0;
        while i < pending.len() {
            let stage = pending[i].0.stage;
            let end = match self.cache.profiler {
                Some(_) => pending[i..]
                    .iter()
                    .position(|(p, _)| p.stage != stage)
                    .map_or(pending.len(), |k| i + k),
                None => pending.len(),
            };
            let timestamp_writes = self
                .cache
                .profiler
                .as_mut()
                .and_then(|pr| pr.next_pass(stage));
            let mut pass = self
                .encoder
                .begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(&self.label),
                    timestamp_writes,
                });
            for (p, group) in &pending[i..end] {
                pass.set_pipeline(&p.kernel.pipeline);
                pass.set_bind_group(0, group, &[base + p.offset]);
                match &p.groups {
                    Groups::Fixed([x, y, z]) => pass.dispatch_workgroups(*x, *y, *z),
                    Groups::Indirect(args, offset) => {
                        pass.dispatch_workgroups_indirect(args, *offset)
                    }
                }
            }
            self.dispatches += (end - i) as u32;
            self.passes += 1;
            i = end;
        }
        self.params.clear();
    }

    /// Copies `size` bytes between buffers, after the dispatches queued so far.
    pub fn copy(
        &mut self,
        src: &wgpu::Buffer,
        src_off: u64,
        dst: &wgpu::Buffer,
        dst_off: u64,
        size: u64,
    ) {
        self.flush_dispatches();
        if size > 0 {
            self.encoder
                .copy_buffer_to_buffer(src, src_off, dst, dst_off, size);
        }
    }

    /// Zeroes a buffer, after the dispatches queued so far.
    pub fn clear(&mut self, buffer: &wgpu::Buffer) {
        self.flush_dispatches();
        self.encoder.clear_buffer(buffer, 0, None);
    }

    /// Finishes recording and submits; returns the submission index, or the first GPU error
    /// the recording caused.
    pub fn submit(mut self) -> Result<wgpu::SubmissionIndex> {
        if let Some(e) = self.error.take() {
            // Nothing of a recording with a misfit dispatch runs.
            while let Some(scope) = self.scopes.pop() {
                drop(super::scope::pop_now(scope, self.gpu.deferred()));
            }
            return Err(e);
        }
        self.flush_dispatches();
        if let Some(a) = self.cache.arena.as_mut() {
            // Parameters of this submission stay put until the next recording starts over.
            a.data.clear();
        }
        if let Some(p) = &self.cache.profiler {
            p.resolve(&mut self.encoder);
        }
        self.cache.last = (self.dispatches, self.passes);
        let index = self.gpu.queue().submit([self.encoder.finish()]);
        let mut error = None;
        while let Some(scope) = self.scopes.pop() {
            if let Some(e) = super::scope::pop_now(scope, self.gpu.deferred()) {
                error.get_or_insert(e);
            }
        }
        self.gpu.check_lost()?;
        if let Some(e) = error {
            return Err(Error::Gpu {
                context: self.label.clone(),
                source: Box::new(e),
            });
        }
        if let Some(p) = self.cache.profiler.as_mut() {
            // Profiling waits for each submission; timings are only read in benchmarks.
            if let Err(e) = p.collect(self.gpu) {
                log::warn!("profiler: {e}");
            }
        }
        Ok(index)
    }
}
