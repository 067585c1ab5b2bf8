//! A clock that also runs in a browser: `std::time::Instant` panics on wasm32-unknown-unknown.

#[cfg(not(target_arch = "wasm32"))]
pub(crate) use std::time::Instant;
#[cfg(target_arch = "wasm32")]
pub(crate) use web_time::Instant;
