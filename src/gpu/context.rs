//! The device we run on: our own, or one the caller already owns.

use std::sync::Arc;

use crate::error::{Error, Result};

use super::pipeline::PipelineCache;
use super::prepare::PrepareHook;

/// Features we use when the adapter has them; none is required.
const OPTIONAL_FEATURES: wgpu::Features = wgpu::Features::SHADER_F16
    .union(wgpu::Features::SUBGROUP)
    .union(wgpu::Features::TIMESTAMP_QUERY)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES)
    .union(wgpu::Features::PIPELINE_CACHE);

/// Environment variable naming the folder of wgpu's pipeline cache files (see
/// [`ContextOptions::pipeline_cache_dir`]); an empty value turns the file off.
pub const PIPELINE_CACHE_ENV: &str = "LIGHTGLUE_PIPELINE_CACHE_DIR";

/// What we know of the adapter behind a device.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    /// Adapter name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Backend, e.g. `Vulkan`.
    pub backend: wgpu::Backend,
    /// Discrete, integrated, CPU, ...
    pub device_type: wgpu::DeviceType,
    /// Driver name and version as reported.
    pub driver: String,
    /// The smallest subgroup the adapter may run (0 when unknown: a caller's device).
    pub subgroup_min_size: u32,
}

impl AdapterSummary {
    fn from_info(info: &wgpu::AdapterInfo) -> Self {
        Self {
            name: info.name.clone(),
            backend: info.backend,
            device_type: info.device_type,
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
            subgroup_min_size: info.subgroup_min_size,
        }
    }

    /// A software rasteriser such as lavapipe; kernels pick their CPU-friendly variants there.
    pub fn is_cpu(&self) -> bool {
        self.device_type == wgpu::DeviceType::Cpu
    }
}

/// Options for [`GpuContext::new`].
#[derive(Clone, Debug, Default)]
pub struct ContextOptions {
    /// Backends to consider; `None` honours `WGPU_BACKEND` (default: all).
    pub backends: Option<wgpu::Backends>,
    /// Substring of the adapter name; `None` honours `WGPU_ADAPTER_NAME`.
    pub adapter_name: Option<String>,
    /// Folder of wgpu's pipeline cache file (one file per adapter, where the device has
    /// `PIPELINE_CACHE`: Vulkan), so a second process reuses the driver's compiled
    /// pipelines. `None` honours `LIGHTGLUE_PIPELINE_CACHE_DIR`, else the platform cache
    /// (`~/.cache/lightglue-wgpu/pipelines` on Linux), beside the weights. An empty path
    /// turns the file off.
    pub pipeline_cache_dir: Option<std::path::PathBuf>,
}

impl ContextOptions {
    fn resolved_pipeline_cache_dir(&self) -> Option<std::path::PathBuf> {
        if let Some(d) = &self.pipeline_cache_dir {
            return (!d.as_os_str().is_empty()).then(|| d.clone());
        }
        match std::env::var_os(PIPELINE_CACHE_ENV) {
            Some(d) if d.is_empty() => None,
            Some(d) => Some(d.into()),
            None => dirs::cache_dir().map(|d| d.join("lightglue-wgpu").join("pipelines")),
        }
    }
}

/// A wgpu device and queue with what the kernels need to know about them.
///
/// Cheap to clone: clones share the device, the queue and the pipeline cache, so a kernel is
/// compiled once per device however many matchers use it.
#[derive(Clone)]
pub struct GpuContext {
    inner: Arc<Inner>,
}

struct Inner {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: AdapterSummary,
    limits: wgpu::Limits,
    features: wgpu::Features,
    pipelines: PipelineCache,
    /// Why the device was lost, once it was (set by the lost callback of devices we create).
    lost: Arc<std::sync::Mutex<Option<String>>>,
    /// The driver's loop budget, once probed (see `loop_budget.rs`).
    loop_budget: std::sync::OnceLock<Option<u32>>,
    /// Subgroup probes done: (lanes, whether shuffles work), see `subgroups.rs`.
    subgroups: std::sync::Mutex<Vec<(u32, bool)>>,
    /// Told as pipelines are prepared (see `prepare.rs`).
    prepare_hook: std::sync::Mutex<Option<PrepareHook>>,
    /// The caller polls the device (see [`GpuContext::set_caller_polls`]).
    caller_polls: std::sync::atomic::AtomicBool,
    /// An error of a scope popped in the background (a browser's), until reported.
    deferred: super::scope::Deferred,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.inner.adapter)
            .field("features", &self.inner.features)
            .finish_non_exhaustive()
    }
}

impl GpuContext {
    /// Creates an instance, adapter and device of our own, blocking until ready.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn new() -> Result<Self> {
        pollster::block_on(Self::new_async(ContextOptions::default()))
    }

    /// Creates an instance, adapter and device of our own.
    ///
    /// Honours `WGPU_BACKEND` (e.g. `vulkan`) and `WGPU_ADAPTER_NAME` (a case-insensitive
    /// substring of the adapter name) as wgpu's own tools do, unless `opts` overrides them.
    pub async fn new_async(opts: ContextOptions) -> Result<Self> {
        let backends = opts
            .backends
            .or_else(wgpu::Backends::from_env)
            .unwrap_or(wgpu::Backends::all());
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
        });
        let wanted = opts
            .adapter_name
            .clone()
            .or_else(|| std::env::var("WGPU_ADAPTER_NAME").ok())
            .map(|s| s.to_lowercase());
        let adapter = match wanted {
            Some(name) => {
                let adapters = instance.enumerate_adapters(backends).await;
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                adapters
                    .into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&name))
                    .ok_or_else(|| {
                        Error::NoAdapter(format!(
                            "none of the adapters {names:?} has {name:?} in its name"
                        ))
                    })?
            }
            None => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::from_env()
                        .unwrap_or(wgpu::PowerPreference::HighPerformance),
                    ..Default::default()
                })
                .await
                .map_err(|e| Error::NoAdapter(format!("backends {backends:?}: {e}")))?,
        };
        let features = adapter.features() & OPTIONAL_FEATURES;
        // The model's buffers need more than wgpu's conservative defaults (a 2048-point
        // attention tile alone is larger than the default 256 MiB buffer on big inputs), so
        // ask for everything the adapter offers.
        let limits = adapter.limits();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("lightglue-wgpu"),
                required_features: features,
                required_limits: limits,
                ..Default::default()
            })
            .await
            .map_err(Error::RequestDevice)?;
        let info = adapter.get_info();
        let ctx = Self::from_device(device, queue, Some(&info));
        if let (Some(dir), Some(key)) = (
            opts.resolved_pipeline_cache_dir(),
            wgpu::util::pipeline_cache_key(&info),
        ) {
            ctx.pipelines().use_file(dir.join(key));
        }
        let lost = ctx.inner.lost.clone();
        ctx.inner
            .device
            .set_device_lost_callback(move |reason, message| {
                *lost.lock().expect("lost flag") = Some(format!("{reason:?}: {message}"));
            });
        // Errors of our own work are caught by error scopes; anything else is logged rather
        // than panicking inside a caller's program.
        ctx.inner
            .device
            .on_uncaptured_error(std::sync::Arc::new(|e: wgpu::Error| {
                log::error!("wgpu: {e}")
            }));
        Ok(ctx)
    }

    /// Wraps a device and queue that the caller already owns (for example the one its
    /// renderer uses). `adapter` is optional and only used to pick kernel variants and for
    /// reporting; without it the device is assumed to be a GPU.
    pub fn from_device(
        device: wgpu::Device,
        queue: wgpu::Queue,
        adapter: Option<&wgpu::AdapterInfo>,
    ) -> Self {
        let adapter = adapter
            .map(AdapterSummary::from_info)
            .unwrap_or(AdapterSummary {
                name: "caller-provided device".into(),
                backend: wgpu::Backend::Noop,
                device_type: wgpu::DeviceType::Other,
                driver: String::new(),
                subgroup_min_size: 0,
            });
        let limits = device.limits();
        let features = device.features();
        let deferred = super::scope::Deferred::default();
        let pipelines = PipelineCache::new(device.clone(), deferred.clone());
        Self {
            inner: Arc::new(Inner {
                device,
                queue,
                adapter,
                limits,
                features,
                pipelines,
                lost: Default::default(),
                loop_budget: Default::default(),
                subgroups: Default::default(),
                prepare_hook: Default::default(),
                caller_polls: Default::default(),
                deferred,
            }),
        }
    }

    /// The features this crate uses where the adapter has them (f16 storage, subgroups,
    /// timestamps, the pipeline cache; none is required): ask for these, intersected with
    /// `adapter.features()`, when creating a device to hand to [`GpuContext::from_device`].
    pub fn optional_features() -> wgpu::Features {
        OPTIONAL_FEATURES
    }

    /// The wgpu device.
    pub fn device(&self) -> &wgpu::Device {
        &self.inner.device
    }

    /// The wgpu queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.inner.queue
    }

    /// The adapter behind the device.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.inner.adapter
    }

    /// The device's limits (what was granted, not what the adapter could do).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.inner.limits
    }

    /// The device's enabled features.
    pub fn features(&self) -> wgpu::Features {
        self.inner.features
    }

    /// Whether the device can record GPU timestamps between passes.
    pub fn has_timestamps(&self) -> bool {
        self.inner
            .features
            .contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// `Err(DeviceLost)` once the device is gone (known for devices this crate created; a
    /// caller's device shows it through errors of the next submission instead).
    /// In a browser, also the validation error of an earlier call, once (see `scope.rs`).
    pub fn check_lost(&self) -> Result<()> {
        if let Some(why) = self.inner.lost.lock().expect("lost flag").as_ref() {
            return Err(Error::DeviceLost(why.clone()));
        }
        match super::scope::take(&self.inner.deferred) {
            Some(e) => Err(Error::Gpu {
                context: "an earlier GPU call".into(),
                source: e.into(),
            }),
            None => Ok(()),
        }
    }

    pub(super) fn deferred(&self) -> &super::scope::Deferred {
        &self.inner.deferred
    }

    pub(super) fn loop_budget_cell(&self) -> &std::sync::OnceLock<Option<u32>> {
        &self.inner.loop_budget
    }

    pub(super) fn subgroups_cell(&self) -> &std::sync::Mutex<Vec<(u32, bool)>> {
        &self.inner.subgroups
    }

    /// The per-device pipeline cache.
    pub fn pipelines(&self) -> &PipelineCache {
        &self.inner.pipelines
    }

    /// Sets (or, with `None`, removes) the hook told as pipelines are prepared, for a
    /// progress line while a cold driver compiles (see [`GpuContext::prepare_pipelines`]).
    /// Clones of this context share it.
    pub fn set_prepare_hook(&self, hook: Option<PrepareHook>) {
        *self
            .inner
            .prepare_hook
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = hook;
    }

    /// Says that the caller drives the device: a render loop that calls `device.poll` (or
    /// polls our futures, which poll the device without blocking) every frame. The async
    /// calls of the matcher and the extractors then start no thread of their own to wait for
    /// the GPU: their futures complete when polled after the GPU is done, and wake their
    /// waker from the buffer-map callback that the caller's `device.poll` runs. Off by
    /// default, so that an async executor that never polls the device still makes progress.
    /// Clones of this context share it.
    pub fn set_caller_polls(&self, on: bool) {
        use std::sync::atomic::Ordering;
        self.inner.caller_polls.store(on, Ordering::Relaxed);
    }

    /// Whether the caller drives the device ([`GpuContext::set_caller_polls`]).
    pub fn caller_polls(&self) -> bool {
        use std::sync::atomic::Ordering;
        self.inner.caller_polls.load(Ordering::Relaxed)
    }

    pub(super) fn prepare_hook(&self) -> Option<PrepareHook> {
        self.inner
            .prepare_hook
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}
