//! Local-feature extractors on the GPU: an image in, keypoints, scores and descriptors out.
//! [`disk`] (`shaders/extract/disk/`), [`aliked`] (`shaders/extract/aliked/`) and
//! [`superpoint`] (`shaders/extract/superpoint/`), all behind one interface, [`Extractor`],
//! chosen by name with [`ExtractorKind`].
//!
//! ```no_run
//! use lightglue_wgpu::extract::{self, ExtractOptions, ExtractorKind};
//! use lightglue_wgpu::GpuContext;
//!
//! let gpu = GpuContext::new()?;
//! let kind: ExtractorKind = "aliked-n16".parse()?;
//! let extractor = extract::pretrained(&gpu, kind)?;
//! let options = ExtractOptions::default();
//! let f = extractor.extract(&image::open("a.jpg").unwrap(), &options)?;
//! println!("{} keypoints, {}-D descriptors", f.len(), f.descriptor_dim);
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```

pub mod aliked;
pub mod disk;
pub(crate) mod input;
pub(crate) mod model;
pub(crate) mod slot;
pub mod superpoint;
pub(crate) mod topk;

use std::collections::BTreeMap;
use std::future::Future;
use std::path::Path;
use std::pin::Pin;

use crate::error::{Error, Result};
use crate::features::{GpuFeatures, ImageFeatures, EXTRACTOR_KEY};
use crate::gpu::GpuContext;
use crate::tensors::TensorFile;
use crate::weights::pretrained::Pretrained;

pub use aliked::{Aliked, AlikedConfig, AlikedModel};
pub use disk::{Disk, DiskConfig};
pub use model::{Configured, ExtractWith};
pub use slot::WorkspaceStats;
pub use superpoint::{SuperPoint, SuperPointConfig};

/// The extractors this crate runs, by the names the command and the feature files use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ExtractorKind {
    /// DISK (kornia's `DISK`, the "depth" weights).
    #[default]
    Disk,
    /// One of the four released ALIKED models.
    Aliked(AlikedModel),
    /// SuperPoint (Magic Leap's `superpoint_v1.pth`, as LightGlue's `SuperPoint` runs it).
    SuperPoint,
}

impl ExtractorKind {
    /// Every extractor, in the order the help text lists them.
    pub const ALL: [Self; 6] = [
        Self::Disk,
        Self::Aliked(AlikedModel::N16),
        Self::Aliked(AlikedModel::N16Rot),
        Self::Aliked(AlikedModel::N32),
        Self::Aliked(AlikedModel::T16),
        Self::SuperPoint,
    ];

    /// `disk`, `aliked-n16`, `aliked-n16rot`, `aliked-n32`, `aliked-t16` or `superpoint`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Disk => "disk",
            Self::Aliked(m) => m.name(),
            Self::SuperPoint => "superpoint",
        }
    }

    /// The extractor's released weights.
    pub fn weights(self) -> Pretrained {
        match self {
            Self::Disk => Pretrained::DiskDepth,
            Self::Aliked(m) => m.weights(),
            Self::SuperPoint => Pretrained::SuperPoint,
        }
    }

    /// The matcher trained on this extractor's descriptors (`aliked_lightglue` for every
    /// ALIKED model, as the authors use it).
    pub fn matcher_weights(self) -> Pretrained {
        match self {
            Self::Disk => Pretrained::DiskLightGlue,
            Self::Aliked(_) => Pretrained::AlikedLightGlue,
            Self::SuperPoint => Pretrained::SuperPointLightGlue,
        }
    }

    /// Descriptor width.
    pub fn descriptor_dim(self) -> usize {
        match self {
            Self::Disk => disk::DESC_DIM,
            Self::Aliked(m) => m.descriptor_dim(),
            Self::SuperPoint => superpoint::DESC_DIM,
        }
    }

    /// The default detection threshold: a DISK heatmap logit strictly above 0, an ALIKED
    /// score strictly above 0.2, a SuperPoint probability strictly above 0.0005.
    pub fn default_threshold(self) -> f32 {
        match self {
            Self::Disk => DiskConfig::default().detection_threshold,
            Self::Aliked(_) => AlikedConfig::default().detection_threshold,
            Self::SuperPoint => SuperPointConfig::default().detection_threshold,
        }
    }
}

impl std::fmt::Display for ExtractorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ExtractorKind {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|k| k.name()).collect();
                Error::InvalidInput(format!(
                    "unknown extractor {s:?}; one of {}",
                    names.join(", ")
                ))
            })
    }
}

/// The extractor a parsed feature file records ([`EXTRACTOR_KEY`]); `None` when it records
/// none.
pub fn recorded_extractor(file: &TensorFile) -> Result<Option<ExtractorKind>> {
    file.metadata(EXTRACTOR_KEY)
        .map(|name| {
            name.parse()
                .map_err(|e| Error::InvalidInput(format!("{}: {e}", file.name())))
        })
        .transpose()
}

/// What every extractor takes: how many keypoints, at which size, above which score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExtractOptions {
    /// Keypoints kept at most (the strongest); `None` keeps what the extractor finds (DISK:
    /// every maximum; ALIKED: at most 20,000, the official `n_limit_max`; SuperPoint: every
    /// detection, see [`SuperPointConfig::max_keypoints`]).
    pub max_keypoints: Option<usize>,
    /// Length of the long side after resizing (kornia's antialiased bilinear resize, as the
    /// official `ImagePreprocessor`); `None` keeps the image's size.
    pub resize: Option<u32>,
    /// Keypoints need a score strictly above this; `None`: the extractor's default
    /// ([`ExtractorKind::default_threshold`]).
    pub detection_threshold: Option<f32>,
}

impl Default for ExtractOptions {
    fn default() -> Self {
        Self {
            max_keypoints: Some(2048),
            resize: Some(1024),
            detection_threshold: None,
        }
    }
}

/// An extractor's own settings, three of which [`ExtractOptions`] sets for every extractor.
pub trait ExtractorConfig: Default {
    /// Keypoints at most, the long side after resizing, and the detection threshold.
    fn common_mut(&mut self) -> (&mut Option<usize>, &mut Option<u32>, &mut f32);

    /// The settings for the common [`ExtractOptions`] (a `None` threshold keeps the
    /// extractor's default); the rest are the extractor's defaults.
    fn from_options(options: &ExtractOptions) -> Self {
        let mut config = Self::default();
        let (max_keypoints, resize, threshold) = config.common_mut();
        *max_keypoints = options.max_keypoints;
        *resize = options.resize;
        if let Some(t) = options.detection_threshold {
            *threshold = t;
        }
        config
    }
}

/// A boxed future of an extractor's async methods (`Send`: it can be awaited on any executor
/// thread).
pub type ExtractFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T>> + Send + 'a>>;

/// An image in, keypoints, scores and descriptors out, on the GPU: what DISK, ALIKED and
/// SuperPoint all are. The images are row-major RGB bytes (`image::DynamicImage` in the provided methods:
/// grayscale is expanded to RGB, alpha dropped); keypoints come back in the original image's
/// pixels (OpenCV's convention: pixel centres at integers), as the official `extract` returns
/// them.
///
/// Implement [`Extractor::kind`], [`Extractor::gpu`], [`Extractor::workspace`] and
/// [`Extractor::run_on_gpu`]; everything else follows from them. The crate's own extractors
/// get all of it, and [`ExtractWith`] (their own settings), from one internal trait: each
/// says only what it checks, which buffers it needs and what it records.
pub trait Extractor: Send + Sync {
    /// Which extractor this is.
    fn kind(&self) -> ExtractorKind;

    /// The GPU context it runs on (the matcher's, for [`crate::Matcher::match_gpu_features`]).
    fn gpu(&self) -> &GpuContext;

    /// Its workspace's GPU timing and size.
    fn workspace(&self) -> &dyn WorkspaceStats;

    /// Extracts and leaves the features on the GPU. `asynchronous`: the future waits for
    /// the GPU as the async calls do (natively a waiting thread, unless the context's caller
    /// polls); false for the blocking calls, which poll the device themselves.
    fn run_on_gpu<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        options: &'a ExtractOptions,
        asynchronous: bool,
    ) -> ExtractFuture<'a, GpuFeatures>;

    /// Turns GPU timing per stage on or off (timestamp queries; each extraction then waits
    /// for its timings). Without TIMESTAMP_QUERY nothing is measured.
    fn set_profiling(&self, on: bool) {
        self.workspace().set_profiling(on)
    }

    /// GPU milliseconds and pass counts per stage (`disk.conv.up2`, `aliked.dkd`, ...) since
    /// profiling was turned on for the current image size; empty when off.
    fn profile_ms(&self) -> BTreeMap<&'static str, (f64, u32)> {
        self.workspace().profile_ms()
    }

    /// Bytes of GPU memory the workspace (buffers of the last image size) holds.
    fn workspace_bytes(&self) -> u64 {
        self.workspace().bytes()
    }

    /// Extracts and leaves the features on the GPU; the future resolves once the keypoint
    /// count is known (the one value read back), without blocking the thread.
    fn extract_gpu_rgb8_async<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        options: &'a ExtractOptions,
    ) -> ExtractFuture<'a, GpuFeatures> {
        self.run_on_gpu(rgb, width, height, options, true)
    }

    /// [`Extractor::extract_gpu_rgb8_async`], blocking (without the async path's waiting
    /// thread).
    #[cfg(not(target_arch = "wasm32"))]
    fn extract_gpu_rgb8(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        options: &ExtractOptions,
    ) -> Result<GpuFeatures> {
        pollster::block_on(self.run_on_gpu(rgb, width, height, options, false))
    }

    /// Extracts and copies the features to the CPU.
    #[cfg(not(target_arch = "wasm32"))]
    fn extract_rgb8(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        options: &ExtractOptions,
    ) -> Result<ImageFeatures> {
        self.extract_gpu_rgb8(rgb, width, height, options)?
            .download(self.gpu())
    }

    /// [`Extractor::extract_rgb8`] of a decoded image.
    #[cfg(not(target_arch = "wasm32"))]
    fn extract(
        &self,
        image: &image::DynamicImage,
        options: &ExtractOptions,
    ) -> Result<ImageFeatures> {
        let rgb = image.to_rgb8();
        self.extract_rgb8(rgb.as_raw(), rgb.width(), rgb.height(), options)
    }

    /// [`Extractor::extract_gpu_rgb8`] of a decoded image.
    #[cfg(not(target_arch = "wasm32"))]
    fn extract_gpu(
        &self,
        image: &image::DynamicImage,
        options: &ExtractOptions,
    ) -> Result<GpuFeatures> {
        let rgb = image.to_rgb8();
        self.extract_gpu_rgb8(rgb.as_raw(), rgb.width(), rgb.height(), options)
    }

    /// Extracts without blocking the thread and copies the features to the CPU.
    fn extract_async<'a>(
        &'a self,
        image: &'a image::DynamicImage,
        options: &'a ExtractOptions,
    ) -> ExtractFuture<'a, ImageFeatures> {
        Box::pin(async move {
            let rgb = image.to_rgb8();
            let f = self
                .extract_gpu_rgb8_async(rgb.as_raw(), rgb.width(), rgb.height(), options)
                .await?;
            f.download_async(self.gpu()).await
        })
    }
}

/// The extractor `kind` on `gpu` with weights from `path` (a converted safetensors file of
/// that extractor).
pub fn from_file(
    gpu: &GpuContext,
    kind: ExtractorKind,
    path: impl AsRef<Path>,
) -> Result<Box<dyn Extractor>> {
    Ok(match kind {
        ExtractorKind::Disk => Box::new(Disk::from_file(gpu, path)?),
        ExtractorKind::Aliked(m) => Box::new(Aliked::from_file(gpu, m, path)?),
        ExtractorKind::SuperPoint => Box::new(SuperPoint::from_file(gpu, path)?),
    })
}

/// The extractor `kind` on `gpu` with weights from a parsed safetensors file (F32, or F16 as
/// the web page downloads them): where there is no file system.
pub fn from_tensors(
    gpu: &GpuContext,
    kind: ExtractorKind,
    file: &TensorFile,
) -> Result<Box<dyn Extractor>> {
    Ok(match kind {
        ExtractorKind::Disk => Box::new(Disk::new(gpu, &disk::DiskWeights::from_tensors(file)?)?),
        ExtractorKind::Aliked(m) => Box::new(Aliked::new(
            gpu,
            &aliked::AlikedWeights::from_tensors(m, file)?,
        )?),
        ExtractorKind::SuperPoint => Box::new(SuperPoint::new(
            gpu,
            &superpoint::SuperPointWeights::from_tensors(file)?,
        )?),
    })
}

/// The extractor `kind` on `gpu` with its released weights, from the cache (fetched first
/// if needed).
pub fn pretrained(gpu: &GpuContext, kind: ExtractorKind) -> Result<Box<dyn Extractor>> {
    from_file(gpu, kind, kind.weights().path()?)
}
