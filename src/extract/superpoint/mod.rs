//! SuperPoint ("SuperPoint: Self-Supervised Interest Point Detection and Description",
//! DeTone, Malisiewicz and Rabinovich, CVPRW 2018) on the GPU, as LightGlue's `SuperPoint`
//! extractor runs Magic Leap's network: the image resized as the official Extractor does
//! (1024 on the long side by default), converted to gray (kornia's weights), the VGG
//! encoder and the two heads ([`network`]), the detection on the full-resolution scores
//! ([`detect`]) and the sampled descriptors ([`describe`]).

// The stages, public for the kernel tests, not a stable API.
#[doc(hidden)]
pub mod describe;
#[doc(hidden)]
pub mod detect;
#[doc(hidden)]
pub mod network;
pub mod weights;

use std::path::Path;

use crate::error::{Error, Result};
use crate::extract::aliked::dkd::{Detection, DkdBuffers, STATE_COUNT};
use crate::extract::aliked::layers::{Layers, Size};
use crate::extract::disk::act::{Act as ImagePlanes, Geometry};
use crate::extract::disk::preprocess::Preprocess;
use crate::extract::input::{self, Input};
use crate::extract::model::{Configured, Model, Plan, Written};
use crate::extract::slot::{Slot, WorkspaceBuffers};
use crate::extract::{ExtractorConfig, ExtractorKind};
use crate::gpu::{GpuContext, Recorder};
use crate::weights::pretrained::Pretrained;

use describe::{Describe, DescribeBuffers};
use detect::{Detect, DetectBuffers};
use network::{Activations, Network};
pub use weights::{SuperPointWeights, DESC_DIM};

/// How [`SuperPoint`] extracts: the official `SuperPoint.default_conf` and preprocessing.
#[derive(Clone, Debug, PartialEq)]
pub struct SuperPointConfig {
    /// Keypoints kept at most (the best by score); `None` keeps every detection (at most
    /// one per (r + 1)² pixels of the map, the most a radius-r NMS leaves where no two
    /// scores tie; beyond that the strongest).
    pub max_keypoints: Option<usize>,
    /// Length of the long side after resizing; `None` keeps the image's size.
    pub resize: Option<u32>,
    /// Keypoints need a score (a softmax probability) strictly above this (at least 0).
    pub detection_threshold: f32,
    /// Radius of simple_nms.
    pub nms_radius: u32,
    /// Keypoints this many pixels from an edge of the score map are dropped; at least
    /// `nms_radius` here (the official default is the same 4).
    pub remove_borders: u32,
}

impl Default for SuperPointConfig {
    fn default() -> Self {
        Self {
            max_keypoints: None,
            resize: Some(1024),
            detection_threshold: 0.0005,
            nms_radius: 4,
            remove_borders: 4,
        }
    }
}

impl ExtractorConfig for SuperPointConfig {
    fn common_mut(&mut self) -> (&mut Option<usize>, &mut Option<u32>, &mut f32) {
        (
            &mut self.max_keypoints,
            &mut self.resize,
            &mut self.detection_threshold,
        )
    }
}

/// The smallest image side SuperPoint takes (after resizing): two cells, so that some pixel
/// lies off the default border.
pub const MIN_SIDE: u32 = 16;

/// The buffers of one image size and detection rule.
pub(crate) struct Buffers {
    input: Input,
    image: ImagePlanes,
    acts: Activations,
    heat: wgpu::Buffer,
    dkd: DkdBuffers,
    descriptors: wgpu::Buffer,
}

impl WorkspaceBuffers for Buffers {
    fn input(&self) -> &Input {
        &self.input
    }

    fn bytes(&self) -> u64 {
        let sizes = [self.heat.size(), self.descriptors.size()];
        self.acts.bytes + self.input.bytes() + self.image.bytes() + sizes.iter().sum::<u64>()
    }
}

/// SuperPoint's dense results of one image (tests and debugging).
#[derive(Clone, Debug)]
pub struct Stages {
    /// The cells (w, h): the image size floored to 1/8.
    pub cells: (u32, u32),
    /// The encoder's output (conv4b after ReLU), `[128][ch][cw]`.
    pub encoder: Vec<f32>,
    /// The scores after the softmax and pixel shuffle, `[8·ch][8·cw]`, before the NMS.
    pub scores: Vec<f32>,
    /// The dense descriptors, L2-normalised, `[256][ch][cw]`.
    pub descriptors: Vec<f32>,
}

/// SuperPoint on a GPU: built once from its weights, then extracts keypoints from images.
///
/// `Send + Sync`; calls are serialised (they share one workspace, kept for the last image
/// size).
pub struct SuperPoint {
    gpu: GpuContext,
    preprocess: Preprocess,
    layers: Layers,
    network: Network,
    detect: Detect,
    describe: Describe,
    workspace: Slot<Detection, Buffers>,
}

impl SuperPoint {
    /// Uploads `weights` and compiles the kernels (see [`GpuContext::prepare_pipelines`]).
    pub fn new(gpu: &GpuContext, weights: &SuperPointWeights) -> Result<Self> {
        let sp = Self {
            gpu: gpu.clone(),
            preprocess: Preprocess::new(gpu)?,
            layers: Layers::new(gpu)?,
            network: Network::new(gpu, weights)?,
            detect: Detect::new(gpu)?,
            describe: Describe::new(gpu)?,
            workspace: Slot::new("SuperPoint"),
        };
        gpu.prepare_pipelines()?;
        Ok(sp)
    }

    /// Loads a converted `superpoint_v1.pth` (safetensors with the official names).
    pub fn from_file(gpu: &GpuContext, path: impl AsRef<Path>) -> Result<Self> {
        Self::new(gpu, &SuperPointWeights::from_file(path)?)
    }

    /// SuperPoint with its released weights, from the cache (fetched first if needed).
    pub fn pretrained(gpu: &GpuContext) -> Result<Self> {
        Self::from_file(gpu, Pretrained::SuperPoint.path()?)
    }

    /// The dense stages of an image resized as `config` says (tests and debugging).
    pub fn stages(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &SuperPointConfig,
    ) -> Result<Stages> {
        let plan = self.plan(rgb, width, height, config)?;
        let gpu = &self.gpu;
        let mut guard = self.workspace.lock()?;
        let ws = self.workspace_for(&mut guard, rgb, (width, height), &plan)?;
        let mut rec = Recorder::new(gpu, &mut ws.binds, "superpoint stages");
        let ws = &ws.bufs;
        // The detection too: it writes the scores (its NMS leaves them as they are).
        self.record_detections(&mut rec, ws, &plan.rule, config, [1.0, 1.0]);
        let cells = ws.acts.cells;
        self.describe
            .record_dense(&mut rec, cells, DESC_DIM as u32, &ws.acts.descriptors);
        rec.submit()?;
        let n = cells.pixels() as usize;
        Ok(Stages {
            cells: (cells.w, cells.h),
            encoder: gpu.read::<f32>(ws.acts.encoder(), 0, 128 * n)?,
            scores: gpu.read::<f32>(&ws.heat, 0, 64 * n)?,
            descriptors: gpu.read::<f32>(&ws.acts.descriptors, 0, DESC_DIM * n)?,
        })
    }

    /// The network, then the detections (keypoints scaled by `scale` to the input image).
    fn record_detections(
        &self,
        rec: &mut Recorder,
        ws: &Buffers,
        detection: &Detection,
        config: &SuperPointConfig,
        scale: [f32; 2],
    ) {
        rec.stage("superpoint.preprocess");
        ws.input.record(rec, &self.preprocess, &ws.image);
        ws.acts.record(rec, &self.layers, &self.network, &ws.image);
        rec.stage("superpoint.detect");
        let b = DetectBuffers {
            logits: &ws.acts.logits,
            heat: &ws.heat,
            dkd: &ws.dkd,
        };
        let cells = ws.acts.cells;
        self.detect
            .record(rec, cells, detection, config.remove_borders, &b, scale);
    }
}

impl Configured for SuperPoint {
    type Config = SuperPointConfig;
}

impl Model for SuperPoint {
    type Rule = Detection;
    type Buffers = Buffers;
    const LABEL: &'static str = "superpoint";

    fn kind(&self) -> ExtractorKind {
        ExtractorKind::SuperPoint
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
        config: &SuperPointConfig,
    ) -> Result<Plan<Detection>> {
        let th = config.detection_threshold;
        // Below 0 the official code would keep suppressed pixels (0) and, below −1, the
        // border (−1) as keypoints.
        if !(th.is_finite() && th >= 0.0) {
            return Err(Error::InvalidInput(format!(
                "SuperPoint's detection_threshold must be at least 0, is {th}"
            )));
        }
        if config.nms_radius == 0 {
            return Err(Error::InvalidInput("nms_radius must be at least 1".into()));
        }
        if config.remove_borders < config.nms_radius {
            return Err(Error::InvalidInput(format!(
                "remove_borders ({}) must be at least nms_radius ({}) here",
                config.remove_borders, config.nms_radius
            )));
        }
        if config.max_keypoints == Some(0) {
            return Err(Error::InvalidInput(
                "max_num_keypoints must be positive or None".into(),
            ));
        }
        let dst = input::resized(rgb, width, height, config.resize, MIN_SIDE, "SuperPoint")?;
        let map = (dst.0 / 8 * 8, dst.1 / 8 * 8);
        let spacing = config.nms_radius + 1;
        let every = map.0.div_ceil(spacing) as u64 * map.1.div_ceil(spacing) as u64;
        let limit = config.max_keypoints.map_or(every, |k| k as u64);
        let detection = Detection {
            w: map.0,
            h: map.1,
            radius: config.nms_radius,
            threshold: th,
            max_k: limit.min(u32::MAX as u64) as u32,
        };
        let groups = self.gpu.limits().max_compute_workgroups_per_dimension;
        if detection.keypoint_capacity() > groups {
            return Err(Error::TooLarge(format!(
                "SuperPoint would keep up to {} keypoints of a {}×{} image; this device \
                 describes at most {groups} at once (set max_keypoints)",
                detection.keypoint_capacity(),
                dst.0,
                dst.1
            )));
        }
        let what = format!("a {}×{} image", dst.0, dst.1);
        self.gpu
            .check_loops("superpoint.network", &what, self.network.loop_iterations())?;
        self.gpu
            .check_loops("superpoint.detect", &what, detection.loop_iterations())?;
        Ok(Plan {
            dst,
            rule: detection,
            capacity: detection.keypoint_capacity(),
        })
    }

    fn buffers(&self, src: (u32, u32), plan: &Plan<Detection>) -> Result<Buffers> {
        let (gpu, dst) = (&self.gpu, plan.dst);
        let acts = Activations::new(gpu, Size { w: dst.0, h: dst.1 })?;
        let heat = gpu.storage("superpoint.heat", 64 * acts.cells.pixels() * 4)?;
        let cap = plan.capacity as u64;
        Ok(Buffers {
            input: Input::new(gpu, "superpoint", src, dst)?,
            image: ImagePlanes::new(gpu, "superpoint.image", Geometry::new(dst.0, dst.1), 3)?,
            acts,
            heat,
            dkd: DkdBuffers::new(gpu, &plan.rule)?,
            descriptors: gpu.storage("superpoint.descriptors", cap * DESC_DIM as u64 * 4)?,
        })
    }

    fn record<'b>(
        &self,
        rec: &mut Recorder,
        ws: &'b mut Buffers,
        plan: &Plan<Detection>,
        config: &SuperPointConfig,
        scale: [f32; 2],
    ) -> Result<Written<'b>> {
        self.record_detections(rec, ws, &plan.rule, config, scale);
        rec.stage("superpoint.describe");
        let b = DescribeBuffers {
            dense: &ws.acts.descriptors,
            state: &ws.dkd.state,
            sorted: &ws.dkd.sorted,
            descriptors: &ws.descriptors,
        };
        self.describe
            .record(rec, ws.acts.cells, DESC_DIM as u32, plan.capacity, &b);
        Ok(Written {
            keypoints: &ws.dkd.keypoints,
            scores: &ws.dkd.scores,
            descriptors: &ws.descriptors,
            count: (&ws.dkd.state, STATE_COUNT as u64 * 4),
        })
    }
}
