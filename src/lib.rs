//! LightGlue ("LightGlue: Local Feature Matching at Light Speed", Lindenberger, Sarlin and
//! Pollefeys, ICCV 2023) as WGSL compute shaders on wgpu.
//!
//! The crate's parts, each a folder of `src/` (and of `shaders/` where it has kernels):
//!
//! - `gpu` (hidden from the docs, not a stable API): GPU plumbing that knows nothing of
//!   LightGlue; [`GpuContext`] is the device, this crate's own or the caller's
//!   (`GpuContext::from_device`).
//! - [`tensors`] and [`weights`]: checkpoints read (`.pth`, safetensors) and converted,
//!   the matcher's [`Weights`] checked tensor by tensor, and [`weights::pretrained`], the
//!   authors' released weights, cached, downloaded and converted.
//! - [`matcher`]: [`Matcher`], weights in, matches out: its settings, the adaptive rules
//!   ([`matcher::decisions`]), the Fig. 3 loop and the two kernel sets behind one engine
//!   interface.
//! - [`extract`]: local-feature extractors on the GPU behind one [`Extractor`] interface:
//!   [`Disk`] and [`Aliked`] (the four released models), chosen by [`ExtractorKind`].
//! - [`features`]: what extractors give and the matcher takes ([`ImageFeatures`] and the
//!   matcher's view [`Features`]; [`GpuFeatures`] on the GPU).
//! - [`io`]: images read upright by their EXIF orientation, the match picture, the pair
//!   report's JSON schema (feature `serde`), COLMAP databases (feature `colmap`), hloc's
//!   `features.h5` and `matches.h5` (feature `hdf5`); [`files`]: atomic writes.
//! - [`pipeline`]: images → features → matches for many pairs, with a feature store.
//! - `cpu` (feature `cpu-reference`): f64 references of the kernels, the oracles of the
//!   kernel tests.
//!
//! ```no_run
//! use lightglue_wgpu::{Disk, DiskConfig, ExtractWith, GpuContext, Matcher, MatcherConfig, Weights};
//!
//! let gpu = GpuContext::new()?;
//! // The released weights, from the cache or downloaded once (cargo feature `download`).
//! let disk = Disk::depth(&gpu)?;
//! let matcher = Matcher::new(&gpu, &Weights::disk()?, MatcherConfig::default())?;
//! let config = DiskConfig::default();
//! let k0 = disk.extract_with(&image::open("a.jpg").unwrap(), &config)?;
//! let k1 = disk.extract_with(&image::open("b.jpg").unwrap(), &config)?;
//! let m = matcher.match_features(&k0.features(), &k1.features())?;
//! println!("{} matches", m.matches.len());
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```

#![warn(missing_docs)]
// In a browser the blocking calls are not built (a page cannot wait): what only they use is
// unused there.
#![cfg_attr(target_arch = "wasm32", allow(dead_code, unused_imports))]

#[cfg(feature = "cpu-reference")]
pub mod cpu;
mod error;
pub mod extract;
pub mod features;
pub mod files;
#[doc(hidden)]
pub mod gpu;
pub mod io;
pub mod matcher;
#[cfg(not(target_arch = "wasm32"))]
pub mod pipeline;
pub mod tensors;
pub mod weights;

pub use error::{Error, Result};
pub use extract::aliked::{Aliked, AlikedConfig, AlikedModel};
pub use extract::disk::{Disk, DiskConfig, DiskWeights};
pub use extract::{ExtractOptions, ExtractWith, Extractor, ExtractorKind};
pub use features::{Features, GpuFeatures, ImageFeatures};
pub use gpu::{AdapterSummary, ContextOptions, GpuContext, Pending};
pub use matcher::{
    GpuMatchInfo, GpuMatches, KernelChoice, Matcher, MatcherConfig, Matches, Precision, Trace,
};
pub use tensors::{DType, Tensor, TensorFile};
pub use weights::{
    AssignmentWeights, CrossWeights, FfnWeights, SelfWeights, Variant, Weights, DIM, HEADS,
    HEAD_DIM,
};
