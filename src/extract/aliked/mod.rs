//! ALIKED ("ALIKED: A Lighter Keypoint and Descriptor Extraction Network via Deformable
//! Transformation", Zhao, Wu, Chen, Chen, Xu and Li, IEEE TIM 2023) on the GPU, as LightGlue's
//! `ALIKED` extractor runs the authors' code.

// The stages, public for the kernel tests, not a stable API.
#[doc(hidden)]
pub mod dkd;
#[doc(hidden)]
pub mod layers;
#[doc(hidden)]
pub mod network;
#[doc(hidden)]
pub mod sddh;
pub mod weights;

use std::path::Path;

use crate::error::{Error, Result};
use crate::extract::disk::act::{Act as ImagePlanes, Geometry};
use crate::extract::disk::preprocess::Preprocess;
use crate::extract::input::{self, Input};
use crate::extract::model::{Configured, Model, Plan, Written};
use crate::extract::slot::{Slot, WorkspaceBuffers};
use crate::extract::{ExtractorConfig, ExtractorKind};
use crate::gpu::{GpuContext, Recorder};
use crate::weights::pretrained::Pretrained;

use dkd::{Detection, Dkd, DkdBuffers, MapLayout, STATE_COUNT};
use layers::{Layers, Padding, Size};
use network::{Activations, Network, SCALE};
use sddh::{FeatureLevels, Keypoints, Sddh, SddhBuffers};
pub use weights::AlikedWeights;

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
}

impl ExtractorConfig for AlikedConfig {
    fn common_mut(&mut self) -> (&mut Option<usize>, &mut Option<u32>, &mut f32) {
        (
            &mut self.max_keypoints,
            &mut self.resize,
            &mut self.detection_threshold,
        )
    }
}

/// The smallest image side ALIKED takes (after resizing).
pub const MIN_SIDE: u32 = 16;

/// The buffers of one image size and detection rule.
pub(crate) struct Buffers {
    input: Input,
    image: ImagePlanes,
    acts: Activations,
    dkd: DkdBuffers,
    sddh: SddhBuffers,
    descriptors: wgpu::Buffer,
}

impl WorkspaceBuffers for Buffers {
    fn input(&self) -> &Input {
        &self.input
    }

    fn bytes(&self) -> u64 {
        self.acts.bytes + self.input.bytes()
    }
}

/// ALIKED on a GPU: built once from one model's weights, then extracts keypoints from images.
///
/// `Send + Sync`; calls are serialised (they share one workspace, kept for the last image
/// size).
pub struct Aliked {
    gpu: GpuContext,
    model: AlikedModel,
    preprocess: Preprocess,
    layers: Layers,
    network: Network,
    dkd: Dkd,
    sddh: Sddh,
    workspace: Slot<Detection, Buffers>,
}

/// ALIKED's intermediate results of one image (tests and debugging): what the official
/// `extract_dense_map` computes, in the padded domain unless noted.
#[derive(Clone, Debug)]
pub struct Stages {
    /// The padded size (w, h).
    pub padded: (u32, u32),
    /// Block outputs, `[c_i][h / s_i][w / s_i]` for s = 1, 2, 8, 32.
    pub blocks: Vec<Vec<f32>>,
    /// The aggregated levels after conv_i and SELU, `[C/4][h / s_i][w / s_i]`.
    pub levels: Vec<Vec<f32>>,
    /// The score map (sigmoid), cropped to the (resized) image, `[h][w]`.
    pub score_map: Vec<f32>,
}

impl Aliked {
    /// Uploads `weights` and compiles the kernels (see [`GpuContext::prepare_pipelines`]).
    pub fn new(gpu: &GpuContext, weights: &AlikedWeights) -> Result<Self> {
        let aliked = Self {
            gpu: gpu.clone(),
            model: weights.model,
            preprocess: Preprocess::new(gpu)?,
            layers: Layers::new(gpu)?,
            network: Network::new(gpu, weights)?,
            dkd: Dkd::new(gpu)?,
            sddh: Sddh::new(gpu, &weights.sddh, weights.model.widths().m)?,
            workspace: Slot::new("ALIKED"),
        };
        gpu.prepare_pipelines()?;
        Ok(aliked)
    }

    /// Loads `model`'s converted checkpoint (safetensors with the official parameter names).
    pub fn from_file(gpu: &GpuContext, model: AlikedModel, path: impl AsRef<Path>) -> Result<Self> {
        Self::new(gpu, &AlikedWeights::from_file(model, path)?)
    }

    /// `model` with its released weights, from the cache (fetched first if needed).
    pub fn pretrained(gpu: &GpuContext, model: AlikedModel) -> Result<Self> {
        Self::from_file(gpu, model, model.weights().path()?)
    }

    /// The model.
    pub fn model(&self) -> AlikedModel {
        self.model
    }

    /// The dense stages of an image resized as `config` says (tests and debugging).
    pub fn stages(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &AlikedConfig,
    ) -> Result<Stages> {
        let plan = self.plan(rgb, width, height, config)?;
        let dst = plan.dst;
        let gpu = &self.gpu;
        let mut guard = self.workspace.lock()?;
        let ws = self.workspace_for(&mut guard, rgb, (width, height), &plan)?;
        let mut rec = Recorder::new(gpu, &mut ws.binds, "aliked stages");
        let ws = &ws.bufs;
        self.record_network(&mut rec, ws);
        rec.submit()?;
        let size = ws.acts.size;
        let c = self.network.channels;
        let q = self.network.quarter as u64;
        let mut blocks = Vec::new();
        let mut levels = Vec::new();
        for i in 0..4 {
            let px = size.scaled_down(SCALE[i]).pixels();
            blocks.push(gpu.read::<f32>(ws.acts.block(i), 0, (c[i] as u64 * px) as usize)?);
            let level = match i {
                0 => &ws.acts.x1,
                _ => ws.acts.level(i + 1),
            };
            // [h][w][C/4] on the GPU, [C/4][h][w] here.
            let hwc = gpu.read::<f32>(level, 0, (q * px) as usize)?;
            let (q, px) = (q as usize, px as usize);
            levels.push((0..q * px).map(|i| hwc[(i % px) * q + i / px]).collect());
        }
        let full = gpu.read::<f32>(&ws.acts.score, 0, size.pixels() as usize)?;
        let (layout, _) = map_layout(size, dst);
        let mut score_map = Vec::with_capacity((dst.0 * dst.1) as usize);
        for y in 0..dst.1 {
            let at = (layout.offset + y * layout.stride) as usize;
            score_map.extend_from_slice(&full[at..at + dst.0 as usize]);
        }
        Ok(Stages {
            padded: (size.w, size.h),
            blocks,
            levels,
            score_map,
        })
    }

    fn record_network(&self, rec: &mut Recorder, ws: &Buffers) {
        rec.stage("aliked.preprocess");
        ws.input.record(rec, &self.preprocess, &ws.image);
        let dst = ws.input.resampling.dst;
        let (_, pad) = map_layout(ws.acts.size, dst);
        let padding = Padding {
            image: Size { w: dst.0, h: dst.1 },
            padded: ws.acts.size,
            before: pad,
        };
        self.layers.pad(rec, &ws.image, padding, &ws.acts.input);
        ws.acts.record(rec, &self.layers, &self.network);
    }
}

impl Configured for Aliked {
    type Config = AlikedConfig;
}

impl Model for Aliked {
    type Rule = Detection;
    type Buffers = Buffers;
    const LABEL: &'static str = "aliked";

    fn kind(&self) -> ExtractorKind {
        ExtractorKind::Aliked(self.model)
    }

    fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    fn slot(&self) -> &Slot<Detection, Buffers> {
        &self.workspace
    }

    fn plan(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &AlikedConfig,
    ) -> Result<Plan<Detection>> {
        if config.detection_threshold.is_nan() || config.detection_threshold <= 0.0 {
            return Err(Error::InvalidInput(format!(
                "ALIKED's detection_threshold must be positive (the official top-k mode is not offered), is {}",
                config.detection_threshold
            )));
        }
        if config.nms_radius == 0 {
            return Err(Error::InvalidInput("nms_radius must be at least 1".into()));
        }
        let dst = input::resized(rgb, width, height, config.resize, MIN_SIDE, "ALIKED")?;
        let limit = config.max_keypoints.unwrap_or(AlikedConfig::N_LIMIT_MAX);
        let detection = Detection {
            w: dst.0,
            h: dst.1,
            radius: config.nms_radius,
            threshold: config.detection_threshold,
            max_k: limit.min(u32::MAX as usize) as u32,
        };
        let what = format!("a {}×{} image", dst.0, dst.1);
        self.gpu.check_loops(
            "aliked.network",
            &what,
            network_loop_iterations(&self.network),
        )?;
        self.gpu
            .check_loops("aliked.dkd", &what, detection.loop_iterations())?;
        self.gpu
            .check_loops("aliked.sddh", &what, self.sddh.loop_iterations())?;
        Ok(Plan {
            dst,
            rule: detection,
            capacity: detection.keypoint_capacity(),
        })
    }

    fn buffers(&self, src: (u32, u32), plan: &Plan<Detection>) -> Result<Buffers> {
        let (gpu, dst) = (&self.gpu, plan.dst);
        let padded = Size {
            w: dst.0.next_multiple_of(32),
            h: dst.1.next_multiple_of(32),
        };
        let dim = self.model.descriptor_dim() as u64;
        Ok(Buffers {
            input: Input::new(gpu, "aliked", src, dst)?,
            image: ImagePlanes::new(gpu, "aliked.image", Geometry::new(dst.0, dst.1), 3)?,
            acts: Activations::new(gpu, &self.network, padded)?,
            dkd: DkdBuffers::new(gpu, &plan.rule)?,
            sddh: self.sddh.buffers(gpu, plan.capacity)?,
            descriptors: gpu.storage("aliked.descriptors", plan.capacity as u64 * dim * 4)?,
        })
    }

    fn record<'b>(
        &self,
        rec: &mut Recorder,
        ws: &'b mut Buffers,
        plan: &Plan<Detection>,
        _: &AlikedConfig,
        scale: [f32; 2],
    ) -> Result<Written<'b>> {
        let (dst, detection) = (plan.dst, &plan.rule);
        self.record_network(rec, ws);
        rec.stage("aliked.dkd");
        let (layout, pad) = map_layout(ws.acts.size, dst);
        self.dkd
            .record(rec, detection, &ws.acts.score, layout, &ws.dkd, scale);
        rec.stage("aliked.sddh");
        let f = FeatureLevels {
            x1: &ws.acts.x1,
            packed: &ws.acts.packed,
            levels: ws.acts.levels(self.network.quarter),
            padded: ws.acts.size,
            pad,
            image: Size { w: dst.0, h: dst.1 },
            quarter: self.network.quarter,
        };
        let kp = Keypoints {
            state: &ws.dkd.state,
            normalized: &ws.dkd.normalized,
            cap: plan.capacity,
            descriptors: &ws.descriptors,
        };
        self.sddh.record(rec, &f, &kp, &ws.sddh);
        Ok(Written {
            keypoints: &ws.dkd.keypoints,
            scores: &ws.dkd.scores,
            descriptors: &ws.descriptors,
            count: (&ws.dkd.state, STATE_COUNT as u64 * 4),
        })
    }
}

/// Where the image lies in the padded plane (InputPadder centres it: the odd pixel goes
/// right / bottom), and the padding before it.
fn map_layout(padded: Size, image: (u32, u32)) -> (MapLayout, (u32, u32)) {
    let pad = ((padded.w - image.0) / 2, (padded.h - image.1) / 2);
    let layout = MapLayout {
        stride: padded.w,
        offset: pad.1 * padded.w + pad.0,
    };
    (layout, pad)
}

/// Loop iterations of the network's worst invocation: a 1×1 over the deformable block 4's
/// columns (9·C input planes), or a 3×3's input channels × 3 rows.
fn network_loop_iterations(net: &Network) -> u64 {
    let c4 = net.channels[3] as u64;
    (9 * c4 + 1).max(4 * c4 + 1)
}
