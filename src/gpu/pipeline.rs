//! Compute pipelines, compiled once per device and specialisation.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::Instant;

use crate::error::{Error, Result};

use super::shader::{specialize, validate, ShaderSource};

/// How a shader binding is bound; reflected from the WGSL with naga.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BindKind {
    /// `var<uniform>`: always bound with a dynamic offset into the uniform arena.
    Uniform,
    /// `var<storage, read>`.
    ReadOnly,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// One binding of an entry point, as naga reflects it from the WGSL.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Binding {
    /// `@binding(n)`.
    pub index: u32,
    /// The WGSL variable's name: what a dispatch names its buffer by.
    pub name: String,
    /// Uniform, read-only or read-write storage, as declared (what the layout binds).
    pub kind: BindKind,
    /// Whether this entry point writes it (a dispatch must bind it with `gpu::write`).
    pub writes: bool,
    /// The smallest buffer the binding takes, bytes (a runtime-sized array's one element).
    pub min_size: u64,
}

/// A compiled compute kernel with its reflected interface.
///
/// Binding convention (every shader follows it): `@group(0) @binding(0)` is the uniform
/// parameter block; bindings 1.. are storage buffers, inputs first, outputs last. A file with
/// several entry points declares the union of their bindings; each entry point's layout holds
/// the bindings it uses, and dispatches name a buffer for each of those (`gpu::read`,
/// `gpu::write`), checked against this reflection.
#[derive(Debug)]
pub struct Kernel {
    /// `file:entry[CONST=value,...]`, also the wgpu label.
    pub name: String,
    /// The pipeline.
    pub pipeline: wgpu::ComputePipeline,
    /// Layout of group 0.
    pub layout: wgpu::BindGroupLayout,
    /// `@workgroup_size` of the entry point.
    pub workgroup_size: [u32; 3],
    /// Bindings used by the entry point, in binding order; the first is the uniform block.
    pub bindings: Vec<Binding>,
    /// Size in bytes of the uniform block's WGSL struct.
    pub params_size: u32,
}

impl Kernel {
    /// Workgroups that cover `invocations` along each axis with this entry point's
    /// `@workgroup_size`.
    pub fn groups(&self, invocations: [u32; 3]) -> [u32; 3] {
        std::array::from_fn(|i| invocations[i].div_ceil(self.workgroup_size[i]))
    }
}

/// Declares a struct holding entry points of one shader, compiled by its `new(gpu)` (or taken
/// from the device's [`PipelineCache`]) with the uniform mirror `P` checked against the WGSL:
///
/// ```ignore
/// kernels! {
///     /// The scan and gather kernels.
///     pub struct Compact from "matcher/compact" with Params {
///         scan: "scan",
///         gather: "gather",
///     }
/// }
/// ```
///
/// Each field is an `Arc<Kernel>` named as the dispatch code calls it, set to the entry point
/// after the colon; the struct's methods go in an `impl` block of their own.
macro_rules! kernels {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident from $file:literal with $params:ty {
            $($field:ident: $entry:literal),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $($field: ::std::sync::Arc<$crate::gpu::Kernel>,)+
        }

        impl $name {
            /// Compiles the kernels, or takes them from the device's pipeline cache.
            pub fn new(gpu: &$crate::gpu::GpuContext) -> $crate::error::Result<Self> {
                let src = $crate::shader!($file);
                Ok(Self {
                    $($field: gpu.pipelines().get::<$params>(&src, $entry, &[])?,)+
                })
            }
        }
    };
}
pub(crate) use kernels;

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct Key {
    file: &'static str,
    entry: &'static str,
    consts: Vec<(String, u32)>,
}

/// How long one pipeline took to get ready: what [`PipelineCache::timings`] reports, so
/// the kernels that are slow to compile on a driver are known.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineTiming {
    /// `file:entry[CONST=value,...]`.
    pub name: String,
    /// Creating it: naga's validation and reflection, wgpu's translation, and whatever the
    /// driver does at creation (most drivers compile here).
    pub create: Duration,
    /// Its first dispatch, an empty one made by [`super::GpuContext::prepare_pipelines`]:
    /// where drivers that compile lazily do so (lavapipe compiles each pipeline with LLVM
    /// here). `None` until prepared.
    pub first_dispatch: Option<Duration>,
}

impl PipelineTiming {
    /// Creation and first dispatch together.
    pub fn total(&self) -> Duration {
        self.create + self.first_dispatch.unwrap_or_default()
    }
}

/// wgpu's pipeline cache (the driver's compiled pipelines as a blob), kept in a file.
struct StoredCache {
    cache: wgpu::PipelineCache,
    path: PathBuf,
    /// Whether pipelines were created through it since it was last written.
    dirty: bool,
}

#[derive(Default)]
struct State {
    kernels: HashMap<Key, Arc<Kernel>>,
    /// Created but not yet dispatched (see [`super::GpuContext::prepare_pipelines`]).
    pending: Vec<Arc<Kernel>>,
    timings: Vec<PipelineTiming>,
}

/// Caches kernels by (file, entry point, specialisation constants), records how long each
/// took to create and to prepare, and, where the device has `PIPELINE_CACHE`, creates them
/// through wgpu's pipeline cache stored in a file, so that a second process reuses the
/// driver's compiled pipelines even where the driver keeps no cache of its own.
pub struct PipelineCache {
    device: wgpu::Device,
    deferred: super::scope::Deferred,
    state: Mutex<State>,
    stored: Mutex<Option<StoredCache>>,
}

impl PipelineCache {
    pub(crate) fn new(device: wgpu::Device, deferred: super::scope::Deferred) -> Self {
        Self {
            device,
            deferred,
            state: Mutex::new(State::default()),
            stored: Mutex::new(None),
        }
    }

    /// Creates pipelines through wgpu's pipeline cache kept in `path` (read now if it exists,
    /// written by [`PipelineCache::store`]). A file the driver does not accept (another driver
    /// version, a damaged file) is ignored and replaced. Without `PIPELINE_CACHE` this does
    /// nothing and returns `false`.
    pub fn use_file(&self, path: PathBuf) -> bool {
        if !self
            .device
            .features()
            .contains(wgpu::Features::PIPELINE_CACHE)
        {
            return false;
        }
        let data = std::fs::read(&path).ok();
        // SAFETY: the file is only ever written (atomically) from `get_data` of a device with
        // this cache key, and `fallback: true` makes wgpu check its own header (version,
        // backend, adapter key, size) and the driver its header (vendor, device, UUID),
        // starting empty when either does not match.
        let cache = unsafe {
            self.device
                .create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                    label: Some("lightglue-wgpu pipelines"),
                    data: data.as_deref(),
                    fallback: true,
                })
        };
        *self.lock_stored() = Some(StoredCache {
            cache,
            path,
            dirty: false,
        });
        true
    }

    /// Writes wgpu's pipeline cache to its file if pipelines were created since it was last
    /// written (atomically: a reader sees the old file or the new one).
    pub fn store(&self) -> Result<()> {
        let mut stored = self.lock_stored();
        let Some(s) = stored.as_mut().filter(|s| s.dirty) else {
            return Ok(());
        };
        if let Some(data) = s.cache.get_data() {
            crate::files::write_atomic(&s.path, &data)?;
        }
        s.dirty = false;
        Ok(())
    }

    /// The file of wgpu's pipeline cache, when one is in use.
    pub fn file(&self) -> Option<PathBuf> {
        self.lock_stored().as_ref().map(|s| s.path.clone())
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic elsewhere while holding the lock leaves the cache intact: read it anyway.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn lock_stored(&self) -> std::sync::MutexGuard<'_, Option<StoredCache>> {
        self.stored.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// How long each kernel took to create and, once prepared, to dispatch first, in the
    /// order they were created.
    pub fn timings(&self) -> Vec<PipelineTiming> {
        self.lock().timings.clone()
    }

    /// Kernels created since the last call, for their first dispatch.
    pub(crate) fn take_pending(&self) -> Vec<Arc<Kernel>> {
        std::mem::take(&mut self.lock().pending)
    }

    pub(crate) fn record_first_dispatch(&self, name: &str, took: Duration) {
        if let Some(t) = self.lock().timings.iter_mut().find(|t| t.name == name) {
            t.first_dispatch = Some(took);
        }
    }

    /// Number of distinct kernels compiled so far.
    pub fn len(&self) -> usize {
        self.lock().kernels.len()
    }

    /// Whether nothing has been compiled yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The kernel for `entry` in `src` with `consts` specialised, compiling it on first use.
    /// `P` is the Rust mirror of the shader's uniform block: its size must be the WGSL
    /// struct's, or this fails naming both.
    pub fn get<P: bytemuck::Pod>(
        &self,
        src: &ShaderSource,
        entry: &'static str,
        consts: &[(&str, u32)],
    ) -> Result<Arc<Kernel>> {
        let kernel = self.get_untyped(src, entry, consts)?;
        let size = std::mem::size_of::<P>();
        if size != kernel.params_size as usize {
            return Err(Error::Shader {
                file: src.file.into(),
                line: 0,
                column: 0,
                message: format!(
                    "{}: the uniform block is {} bytes in WGSL, but its Rust mirror `{}` is {size}",
                    kernel.name,
                    kernel.params_size,
                    std::any::type_name::<P>()
                ),
            });
        }
        Ok(kernel)
    }

    fn get_untyped(
        &self,
        src: &ShaderSource,
        entry: &'static str,
        consts: &[(&str, u32)],
    ) -> Result<Arc<Kernel>> {
        let key = Key {
            file: src.file,
            entry,
            consts: consts.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        };
        if let Some(k) = self.lock().kernels.get(&key) {
            return Ok(k.clone());
        }
        let start = Instant::now();
        let kernel = Arc::new(self.compile(src, entry, consts)?);
        let create = start.elapsed();
        log::debug!("pipeline {}: created in {create:.1?}", kernel.name);
        let mut state = self.lock();
        state.timings.push(PipelineTiming {
            name: kernel.name.clone(),
            create,
            first_dispatch: None,
        });
        state.pending.push(kernel.clone());
        state.kernels.insert(key, kernel.clone());
        Ok(kernel)
    }

    fn compile(
        &self,
        src: &ShaderSource,
        entry: &'static str,
        consts: &[(&str, u32)],
    ) -> Result<Kernel> {
        let text = specialize(src, consts)?;
        let name = if consts.is_empty() {
            format!("{}:{entry}", src.file)
        } else {
            let c: Vec<String> = consts.iter().map(|(n, v)| format!("{n}={v}")).collect();
            format!("{}:{entry}[{}]", src.file, c.join(","))
        };
        self.build_named(src.file, &name, &text, entry)
    }

    /// Compiles `entry` of WGSL `text` (attributed to `file` in errors) without caching it:
    /// for generated variants of a shader, such as the loop meter's.
    pub fn build(&self, file: &str, text: &str, entry: &str) -> Result<Kernel> {
        self.build_named(file, &format!("{file}:{entry} (generated)"), text, entry)
    }

    fn build_named(&self, file: &str, name: &str, text: &str, entry: &str) -> Result<Kernel> {
        let (module, info) = validate(file, text)?;
        let shader_error = |message: String| Error::Shader {
            file: file.into(),
            line: 0,
            column: 0,
            message,
        };
        let ep_index = module
            .entry_points
            .iter()
            .position(|e| e.name == entry)
            .ok_or_else(|| shader_error(format!("no entry point `{entry}`")))?;
        let ep = &module.entry_points[ep_index];
        let (bindings, params_size) =
            reflect_bindings(&module, info.get_entry_point(ep_index)).map_err(shader_error)?;
        let used = (&module, info.get_entry_point(ep_index));
        check_limits(
            &self.device.limits(),
            name,
            ep.workgroup_size,
            used,
            &bindings,
        )?;
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .map(|b| wgpu::BindGroupLayoutEntry {
                binding: b.index,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: match b.kind {
                    BindKind::Uniform => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: None,
                    },
                    BindKind::ReadOnly | BindKind::ReadWrite => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: b.kind == BindKind::ReadOnly,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                },
                count: None,
            })
            .collect();
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let layout = self
            .device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(name),
                entries: &entries,
            });
        let pipeline_layout = self
            .device
            .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(name),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
        let shader = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(text.to_string().into()),
            });
        // Cloned out of the lock: pipelines are created on several threads at once.
        let cache = self.lock_stored().as_ref().map(|s| s.cache.clone());
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: Some(&pipeline_layout),
                module: &shader,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: cache.as_ref(),
            });
        if let Some(s) = self.lock_stored().as_mut() {
            s.dirty = true;
        }
        if let Some(e) = super::scope::pop_now(scope, &self.deferred) {
            return Err(shader_error(format!("wgpu rejected {name}: {e}")));
        }
        Ok(Kernel {
            name: name.to_string(),
            pipeline,
            layout,
            workgroup_size: ep.workgroup_size,
            bindings,
            params_size,
        })
    }
}

/// Bindings of group 0 that the entry point uses, in binding order, and the size of its
/// uniform block.
/// `Err(Limits)` naming the kernel and the limit where the device cannot run it: its
/// workgroup's invocations and size, its workgroup memory, its storage buffers. Checked
/// before wgpu sees the pipeline, whose own error would not say which limit to raise.
fn check_limits(
    l: &wgpu::Limits,
    name: &str,
    [x, y, z]: [u32; 3],
    (module, info): (&naga::Module, &naga::valid::FunctionInfo),
    bindings: &[Binding],
) -> Result<()> {
    let limit = |what: String| Err(Error::Limits(format!("kernel `{name}` {what}")));
    let invocations = x * y * z;
    if invocations > l.max_compute_invocations_per_workgroup {
        return limit(format!(
            "runs {invocations} invocations per workgroup; this device allows {}",
            l.max_compute_invocations_per_workgroup
        ));
    }
    let most = [
        l.max_compute_workgroup_size_x,
        l.max_compute_workgroup_size_y,
        l.max_compute_workgroup_size_z,
    ];
    if x > most[0] || y > most[1] || z > most[2] {
        return limit(format!(
            "has workgroups of {x}×{y}×{z}; this device allows {}×{}×{}",
            most[0], most[1], most[2]
        ));
    }
    let mut layouter = naga::proc::Layouter::default();
    if layouter.update(module.to_ctx()).is_ok() {
        let shared: u32 = module
            .global_variables
            .iter()
            .filter(|(h, v)| v.space == naga::AddressSpace::WorkGroup && !info[*h].is_empty())
            .map(|(_, v)| layouter[v.ty].size)
            .sum();
        if shared > l.max_compute_workgroup_storage_size {
            return limit(format!(
                "needs {shared} bytes of workgroup memory; this device allows {}",
                l.max_compute_workgroup_storage_size
            ));
        }
    }
    let storage = bindings
        .iter()
        .filter(|b| b.kind != BindKind::Uniform)
        .count() as u32;
    if storage > l.max_storage_buffers_per_shader_stage {
        return limit(format!(
            "binds {storage} storage buffers; this device allows {} per shader stage",
            l.max_storage_buffers_per_shader_stage
        ));
    }
    Ok(())
}

fn reflect_bindings(
    module: &naga::Module,
    usage: &naga::valid::FunctionInfo,
) -> std::result::Result<(Vec<Binding>, u32), String> {
    let mut found: Vec<Binding> = Vec::new();
    let mut params_size = 0;
    for (handle, var) in module.global_variables.iter() {
        let Some(binding) = &var.binding else {
            continue;
        };
        if usage[handle].is_empty() {
            continue;
        }
        if binding.group != 0 {
            return Err(format!("binding group {} unsupported", binding.group));
        }
        let min_size = module.types[var.ty].inner.size(module.to_ctx()) as u64;
        let kind = match var.space {
            naga::AddressSpace::Uniform => {
                params_size = min_size as u32;
                BindKind::Uniform
            }
            naga::AddressSpace::Storage { access } => {
                if access.contains(naga::StorageAccess::STORE) {
                    BindKind::ReadWrite
                } else {
                    BindKind::ReadOnly
                }
            }
            other => return Err(format!("binding {} in {other:?}", binding.binding)),
        };
        found.push(Binding {
            index: binding.binding,
            name: var.name.clone().unwrap_or_default(),
            kind,
            writes: usage[handle].contains(naga::valid::GlobalUse::WRITE),
            min_size,
        });
    }
    found.sort_by_key(|b| b.index);
    if found.first().map(|b| (b.index, b.kind)) != Some((0, BindKind::Uniform)) {
        return Err(
            "binding 0 must be the uniform parameter block, used by every entry point".into(),
        );
    }
    Ok((found, params_size))
}
