//! LightGlue ("LightGlue: Local Feature Matching at Light Speed", Lindenberger, Sarlin and
//! Pollefeys, ICCV 2023) as WGSL compute shaders on wgpu.
//!
//! - [`GpuContext`]: the device, this crate's own or the caller's (`GpuContext::from_device`).
//! - `gpu`, `kernels` (hidden from the docs, not a stable API): dispatch plumbing that knows
//!   nothing of LightGlue, and the host side of each shader in `shaders/`.
//! - `cpu` (feature `cpu-reference`): CPU references of the kernels, the oracles of the
//!   kernel tests.
//! - [`Weights`]: the matcher's weights, checked tensor by tensor.
//! - [`Matcher`]: weights in, matches out ([`model`] holds the paper's units and rules).
//! - [`Disk`]: the DISK extractor (image in, keypoints and descriptors out, on the GPU).
//! - [`files`]: files written atomically (a reader never sees a part).
//! - [`pretrained`]: the authors' released weights, cached, downloaded and converted.
//! - [`pipeline`]: images → DISK features → matches for many pairs, a feature store and
//!   the feature files; [`image_io`]: images read upright by their EXIF orientation;
//!   [`viz`]: the match picture; `report`: the pair report's JSON schema (feature
//!   `serde`); `colmap` (feature `colmap`): COLMAP databases; `hloc` (feature `hdf5`):
//!   hloc's `features.h5` and `matches.h5`.
//!
//! ```no_run
//! use lightglue_wgpu::{Disk, DiskConfig, GpuContext, Matcher, MatcherConfig, Weights};
//!
//! let gpu = GpuContext::new()?;
//! // The released weights, from the cache or downloaded once (cargo feature `download`).
//! let disk = Disk::depth(&gpu)?;
//! let matcher = Matcher::new(&gpu, &Weights::disk()?, MatcherConfig::default())?;
//! let config = DiskConfig::default();
//! let k0 = disk.extract(&image::open("a.jpg").unwrap(), &config)?;
//! let k1 = disk.extract(&image::open("b.jpg").unwrap(), &config)?;
//! let m = matcher.match_features(&k0.features(), &k1.features())?;
//! println!("{} matches", m.matches.len());
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```

#![warn(missing_docs)]

#[cfg(feature = "colmap")]
pub mod colmap;
mod convert;
#[cfg(feature = "cpu-reference")]
pub mod cpu;
pub mod disk;
mod error;
pub mod files;
#[doc(hidden)]
pub mod gpu;
#[cfg(feature = "hdf5")]
pub mod hloc;
pub mod image_io;
#[doc(hidden)]
pub mod kernels;
pub mod model;
pub mod pipeline;
pub mod pretrained;
mod pth;
#[cfg(feature = "serde")]
pub mod report;
mod tensors;
pub mod viz;
mod weights;

pub use disk::{Disk, DiskConfig, DiskWeights};
pub use error::{Error, Result};
pub use gpu::{AdapterSummary, ContextOptions, GpuContext};
pub use model::{
    FeatureSet, Features, GpuFeatures, KernelChoice, Matcher, MatcherConfig, Matches, Precision,
    Trace,
};
pub use tensors::{DType, Tensor, TensorFile};
pub use weights::{
    AssignmentWeights, CrossWeights, FfnWeights, SelfWeights, Variant, Weights, DIM, HEADS,
    HEAD_DIM,
};
