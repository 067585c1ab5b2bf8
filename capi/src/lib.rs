//! The C ABI of lightglue-wgpu: LightGlue matching and the GPU extractors (DISK, ALIKED) for
//! C and C++ programs, as `liblightglue.so` / `liblightglue.a` with one header,
//! `include/lightglue.h` (generated from this crate by cbindgen, kept in the tree; its
//! comments are the reference), and a header-only C++17 wrapper, `include/lightglue.hpp`.
//!
//! The boundary, once for every call:
//! - [`status`]: every call returns an [`LgStatus`]; what went wrong is the thread's
//!   [`lg_last_error`]. No panic crosses the boundary (it becomes `LG_INTERNAL`).
//! - [`handles`]: opaque handles are registered while alive, so a null, freed, foreign or
//!   wrong-kind handle is refused with a status instead of being dereferenced; a handle
//!   freed while another thread uses it stays alive until that call returns.
//! - [`args`]: pointers, counts and strings from C checked before they are read.
//!
//! What the calls do is the library's: [`context`] (the GPU), [`extractor`] (images to
//! features), [`features`] (the caller's arrays read in place), [`matcher`] (one pair, a
//! batch, one against many) and [`mod@matches`] (the result read in place).

pub mod args;
pub mod context;
pub mod extractor;
pub mod features;
pub mod handles;
pub mod matcher;
pub mod matches;
pub mod status;

pub use context::{LgAdapterInfo, LgContext};
pub use extractor::{LgExtractOptions, LgExtractor};
pub use features::{LgFeatureView, LgFeatures};
pub use matcher::{LgMatcher, LgMatcherOptions};
pub use matches::{LgMatches, LgMatchesView};
pub use status::{lg_last_error, LgStatus};

/// The library's version, `"0.1.0"`: a static string, never freed.
#[no_mangle]
pub extern "C" fn lg_version() -> *const std::ffi::c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

/// Handles made and not yet freed, of every kind: 0 once a program has freed all it made
/// (a leak check; the library's own memory is returned as its handles are freed).
#[no_mangle]
pub extern "C" fn lg_live_handles() -> usize {
    handles::count()
}
