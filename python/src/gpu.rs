//! One GPU context per process, shared by every matcher and extractor (so that features
//! and matches live on one device), made on first use.

use std::sync::Mutex;

use lightglue_wgpu::{GpuContext, KernelChoice, Matcher, Result};

static GPU: Mutex<Option<GpuContext>> = Mutex::new(None);

/// The process's GPU context; a failure is not kept, so that a later call (after a driver
/// is installed) tries again.
pub fn gpu() -> Result<GpuContext> {
    let mut slot = GPU.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(g) = slot.as_ref() {
        return Ok(g.clone());
    }
    let g = GpuContext::new()?;
    *slot = Some(g.clone());
    Ok(g)
}

/// What `lightglue_wgpu.device()` reports: the adapter, and the kernel set a matcher with
/// `kernels="auto"` runs on it.
pub struct DeviceInfo {
    /// (key, value) pairs in the order they are shown.
    pub fields: Vec<(&'static str, String)>,
}

/// The adapter's description and the kernel set `auto` resolves to.
pub fn describe() -> Result<DeviceInfo> {
    let g = gpu()?;
    let a = g.adapter();
    let kernels = Matcher::resolve_kernels(&g, KernelChoice::Auto)?;
    Ok(DeviceInfo {
        fields: vec![
            ("name", a.name.clone()),
            ("backend", format!("{:?}", a.backend)),
            ("device_type", format!("{:?}", a.device_type)),
            ("driver", a.driver.clone()),
            ("kernels", kernels.name().to_string()),
        ],
    })
}
