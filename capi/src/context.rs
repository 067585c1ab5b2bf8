//! The GPU context: a wgpu device on the default adapter, or on one picked by backend and
//! name.

use std::ffi::{c_char, CString};

use lightglue_wgpu::{ContextOptions, GpuContext};

use crate::args;
use crate::handles::{self, Handle};
use crate::status::{guard, Failure, LgStatus, Outcome};

/// A GPU device and queue (opaque). Made by `lg_context_new` or `lg_context_new_with`,
/// freed by `lg_context_free`. May be shared between threads. Extractors and matchers made
/// on it keep the device alive: the context may be freed before them.
pub struct LgContext {
    pub(crate) gpu: GpuContext,
    name: CString,
    driver: CString,
    backend: CString,
    device_type: CString,
}

impl Handle for LgContext {
    const KIND: &'static str = "LgContext";
}

/// What `lg_context_adapter` says of a context's adapter. The strings belong to the
/// context: valid until it is freed.
#[repr(C)]
pub struct LgAdapterInfo {
    /// The adapter's name, e.g. `"llvmpipe (LLVM 19.1.7, 256 bits)"`.
    pub name: *const c_char,
    /// The driver's name and version, e.g. `"llvmpipe Mesa 25.0.7 (LLVM 19.1.7)"`.
    pub driver: *const c_char,
    /// The backend: `"Vulkan"`, `"Metal"`, `"Dx12"`, ...
    pub backend: *const c_char,
    /// `"DiscreteGpu"`, `"IntegratedGpu"`, `"Cpu"` (a software rasteriser such as lavapipe),
    /// ...
    pub device_type: *const c_char,
    /// Whether the adapter is a CPU (lavapipe): the matcher's `LG_KERNELS_AUTO` then picks
    /// the per-point kernels.
    pub is_cpu: bool,
}

fn text(s: String) -> CString {
    CString::new(s.replace('\0', " ")).unwrap_or_default()
}

impl LgContext {
    fn new(gpu: GpuContext) -> Self {
        let a = gpu.adapter();
        Self {
            name: text(a.name.clone()),
            driver: text(a.driver.clone()),
            backend: text(format!("{:?}", a.backend)),
            device_type: text(format!("{:?}", a.device_type)),
            gpu,
        }
    }
}

/// Makes a context on the default adapter (as `lg_context_new_with(NULL, NULL, out)`:
/// `WGPU_BACKEND` and `WGPU_ADAPTER_NAME` are honoured when set).
///
/// On success `*out` is a new context the caller owns (free it with `lg_context_free`); on
/// failure it is NULL. `LG_NO_ADAPTER` when wgpu finds no adapter.
///
/// # Safety
/// `out` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_context_new(out: *mut *mut LgContext) -> LgStatus {
    lg_context_new_with(std::ptr::null(), std::ptr::null(), out)
}

/// Makes a context on an adapter of `backend` (`"vulkan"`, `"metal"`, `"dx12"`, `"gl"`, or
/// a comma-separated list; NULL or "": `WGPU_BACKEND`, else all) whose name contains
/// `adapter_name` (case-insensitive; NULL or "": `WGPU_ADAPTER_NAME`, else wgpu's choice).
///
/// On success `*out` is a new context the caller owns (free it with `lg_context_free`); on
/// failure it is NULL. `LG_INVALID_INPUT` for an unknown backend; `LG_NO_ADAPTER` when no
/// adapter matches (the message lists those there are).
///
/// # Safety
/// The strings are NULL or NUL-terminated; `out` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_context_new_with(
    backend: *const c_char,
    adapter_name: *const c_char,
    out: *mut *mut LgContext,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let backend = args::optional_string(backend, "backend")?;
        let adapter_name = args::optional_string(adapter_name, "adapter_name")?;
        let backends = backend.map(backends).transpose()?;
        let options = ContextOptions {
            backends,
            adapter_name: adapter_name.map(str::to_string),
            ..ContextOptions::default()
        };
        let gpu = pollster::block_on(GpuContext::new_async(options))?;
        *out = handles::publish(LgContext::new(gpu));
        Ok(())
    })
}

/// `"vulkan,metal"` as wgpu's backends; none of the names known is refused.
fn backends(list: &str) -> Outcome<wgpu::Backends> {
    let known = [
        "vulkan", "vk", "metal", "mtl", "dx12", "d3d12", "gl", "gles", "opengl",
    ];
    let names: Vec<&str> = list.split(',').map(str::trim).collect();
    if let Some(bad) = names
        .iter()
        .find(|n| !known.contains(&n.to_ascii_lowercase().as_str()))
    {
        return Err(Failure::invalid(format!(
            "backend {bad:?}: one of vulkan, metal, dx12, gl (or a comma-separated list)"
        )));
    }
    Ok(wgpu::Backends::from_comma_list(list))
}

/// Fills `*info` with the context's adapter: name, driver, backend, device type (strings
/// owned by the context, valid until it is freed).
///
/// # Safety
/// `info` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_context_adapter(
    context: *const LgContext,
    info: *mut LgAdapterInfo,
) -> LgStatus {
    guard(|| {
        let c = handles::get(context, "context")?;
        let value = LgAdapterInfo {
            name: c.name.as_ptr(),
            driver: c.driver.as_ptr(),
            backend: c.backend.as_ptr(),
            device_type: c.device_type.as_ptr(),
            is_cpu: c.gpu.adapter().is_cpu(),
        };
        handles::write_out(info, value, "info")
    })
}

/// Frees a context (NULL: nothing to do). Extractors and matchers made on it stay usable.
/// `LG_INVALID_INPUT` for a handle that is not a live context (freed twice, say).
///
/// # Safety
/// None beyond the call's contract: the handle is looked up before it is used.
#[no_mangle]
pub unsafe extern "C" fn lg_context_free(context: *mut LgContext) -> LgStatus {
    guard(|| handles::release(context, "context"))
}
