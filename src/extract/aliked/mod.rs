//! ALIKED ("ALIKED: A Lighter Keypoint and Descriptor Extraction Network via Deformable
//! Transformation", Zhao, Wu, Chen, Chen, Xu and Li, IEEE TIM 2023) on the GPU, as LightGlue's
//! `ALIKED` extractor runs the authors' code.

use std::path::Path;

use crate::error::{Error, Result};
use crate::extract::{ExtractFuture, ExtractOptions, Extractor, ExtractorKind};
use crate::features::GpuFeatures;
use crate::gpu::GpuContext;
use crate::weights::pretrained::Pretrained;

/// The four released ALIKED models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AlikedModel {
    /// `aliked-t16`: the tiny one, 64-D descriptors (the released LightGlue takes 128-D
    /// ALIKED descriptors, so it cannot match these).
    T16,
    /// `aliked-n16`: the default.
    N16,
    /// `aliked-n16rot`: n16 trained with rotations.
    N16Rot,
    /// `aliked-n32`: 32 sampling positions per descriptor.
    N32,
}

/// Channel widths and descriptor head of a model: the official `ALIKED.cfgs` row
/// `[c1, c2, c3, c4, dim, K, M]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Widths {
    /// Channels of blocks 1–4.
    pub c: [u32; 4],
    /// Descriptor width (and of the aggregated feature map).
    pub dim: u32,
    /// Side of the descriptor head's offset convolution (K).
    pub k: u32,
    /// Sampling positions per keypoint (M).
    pub m: u32,
}

impl AlikedModel {
    /// Every model.
    pub const ALL: [Self; 4] = [Self::T16, Self::N16, Self::N16Rot, Self::N32];

    /// The official name.
    pub fn name(self) -> &'static str {
        match self {
            Self::T16 => "aliked-t16",
            Self::N16 => "aliked-n16",
            Self::N16Rot => "aliked-n16rot",
            Self::N32 => "aliked-n32",
        }
    }

    /// Its widths.
    pub fn widths(self) -> Widths {
        let (c, dim, m) = match self {
            Self::T16 => ([8, 16, 32, 64], 64, 16),
            Self::N16 | Self::N16Rot => ([16, 32, 64, 128], 128, 16),
            Self::N32 => ([16, 32, 64, 128], 128, 32),
        };
        Widths { c, dim, k: 3, m }
    }

    /// Descriptor width.
    pub fn descriptor_dim(self) -> usize {
        self.widths().dim as usize
    }

    /// Its released checkpoint.
    pub fn weights(self) -> Pretrained {
        match self {
            Self::T16 => Pretrained::AlikedT16,
            Self::N16 => Pretrained::AlikedN16,
            Self::N16Rot => Pretrained::AlikedN16Rot,
            Self::N32 => Pretrained::AlikedN32,
        }
    }
}

/// How [`Aliked`] extracts: the official `ALIKED.default_conf` and preprocessing.
#[derive(Clone, Debug, PartialEq)]
pub struct AlikedConfig {
    /// Keypoints kept at most (the best by score); `None`: the official 20,000.
    pub max_keypoints: Option<usize>,
    /// Length of the long side after resizing; `None` keeps the image's size.
    pub resize: Option<u32>,
    /// Keypoints need a score strictly above this (when none does, above the score map's
    /// mean, as the official DKD falls back); must be positive (the official top-k mode,
    /// threshold ≤ 0, is not offered).
    pub detection_threshold: f32,
    /// Radius of the NMS and of the soft-argmax window.
    pub nms_radius: u32,
}

impl Default for AlikedConfig {
    fn default() -> Self {
        Self {
            max_keypoints: None,
            resize: Some(1024),
            detection_threshold: 0.2,
            nms_radius: 2,
        }
    }
}

impl AlikedConfig {
    /// The official limit on keypoints in threshold mode (`ALIKED.n_limit_max`).
    pub const N_LIMIT_MAX: usize = 20_000;

    /// ALIKED's settings for the common [`ExtractOptions`] (the NMS radius stays 2).
    pub fn from_options(options: &ExtractOptions) -> Self {
        let default = Self::default();
        Self {
            max_keypoints: options.max_keypoints,
            resize: options.resize,
            detection_threshold: options
                .detection_threshold
                .unwrap_or(default.detection_threshold),
            ..default
        }
    }
}

/// ALIKED on a GPU: built once from one model's weights, then extracts keypoints from images.
pub struct Aliked {
    gpu: GpuContext,
    model: AlikedModel,
}

impl Aliked {
    /// Loads `model`'s converted checkpoint (safetensors with the official parameter names).
    pub fn from_file(gpu: &GpuContext, model: AlikedModel, path: impl AsRef<Path>) -> Result<Self> {
        let _ = path.as_ref();
        Ok(Self {
            gpu: gpu.clone(),
            model,
        })
    }

    /// `model` with its released weights, from the cache (fetched first if needed).
    pub fn pretrained(gpu: &GpuContext, model: AlikedModel) -> Result<Self> {
        Self::from_file(gpu, model, model.weights().path()?)
    }

    /// The model.
    pub fn model(&self) -> AlikedModel {
        self.model
    }

    /// Extracts as `config` says and leaves the features on the GPU.
    pub async fn extract_on_gpu(
        &self,
        _rgb: &[u8],
        _width: u32,
        _height: u32,
        _config: &AlikedConfig,
    ) -> Result<GpuFeatures> {
        Err(Error::InvalidInput("ALIKED: not built yet".into()))
    }
}

impl Extractor for Aliked {
    fn kind(&self) -> ExtractorKind {
        ExtractorKind::Aliked(self.model)
    }

    fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    fn extract_gpu_rgb8_async<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        options: &'a ExtractOptions,
    ) -> ExtractFuture<'a, GpuFeatures> {
        Box::pin(async move {
            let config = AlikedConfig::from_options(options);
            self.extract_on_gpu(rgb, width, height, &config).await
        })
    }
}
