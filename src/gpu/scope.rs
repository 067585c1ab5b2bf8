//! Error scopes closed where the caller cannot wait. Natively a scope's pop resolves at once
//! (wgpu validates each call as it is made), so it is read there. In a browser it resolves on
//! the page's event loop, which a synchronous call cannot wait for: the pop is awaited there
//! and its error kept, and the next check of the context ([`super::GpuContext::check_lost`],
//! at every submission and readback) returns it.

use std::sync::{Arc, Mutex};

/// The first error of a scope popped in the background, until it is reported.
pub(crate) type Deferred = Arc<Mutex<Option<String>>>;

/// The error `scope` caught, where it is known now; in a browser, `None` now and the error
/// later through `deferred`.
pub(crate) fn pop_now(scope: wgpu::ErrorScopeGuard, deferred: &Deferred) -> Option<wgpu::Error> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        let _ = deferred;
        pollster::block_on(scope.pop())
    }
    #[cfg(target_arch = "wasm32")]
    {
        let slot = deferred.clone();
        let popped = scope.pop();
        wasm_bindgen_futures::spawn_local(async move {
            if let Some(e) = popped.await {
                let mut s = slot.lock().unwrap_or_else(|p| p.into_inner());
                s.get_or_insert(e.to_string());
            }
        });
        None
    }
}

/// The kept error, taken (reported once).
pub(crate) fn take(deferred: &Deferred) -> Option<String> {
    deferred.lock().unwrap_or_else(|p| p.into_inner()).take()
}
