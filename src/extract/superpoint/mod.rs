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
use crate::extract::slot::{Scratch, Slot, WorkspaceStats};
use crate::extract::{ExtractFuture, ExtractOptions, Extractor, ExtractorConfig, ExtractorKind};
use crate::features::{GpuFeatures, ImageFeatures};
use crate::gpu::{GpuContext, Readback, Recorder, RecorderState};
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

#[derive(Clone, Copy, Debug, PartialEq)]
struct SizeKey {
    src: (u32, u32),
    dst: (u32, u32),
    detection: Detection,
}

struct Workspace {
    key: SizeKey,
    bufs: Buffers,
    binds: RecorderState,
}

/// The buffers of one image size and detection rule.
struct Buffers {
    input: Input,
    image: ImagePlanes,
    acts: Activations,
    heat: wgpu::Buffer,
    dkd: DkdBuffers,
    descriptors: wgpu::Buffer,
}

impl Scratch for Workspace {
    fn binds(&mut self) -> &mut RecorderState {
        &mut self.binds
    }

    fn binds_ref(&self) -> &RecorderState {
        &self.binds
    }

    fn bytes(&self) -> u64 {
        let b = &self.bufs;
        b.acts.bytes + b.input.bytes() + b.image.bytes() + b.heat.size() + b.descriptors.size()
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
    workspace: Slot<Workspace>,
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

    /// Extracts keypoints from an image (grayscale is expanded to RGB, alpha dropped).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn extract_with(
        &self,
        image: &image::DynamicImage,
        config: &SuperPointConfig,
    ) -> Result<ImageFeatures> {
        let rgb = image.to_rgb8();
        pollster::block_on(self.extract_on_gpu(
            rgb.as_raw(),
            rgb.width(),
            rgb.height(),
            config,
            false,
        ))?
        .download(&self.gpu)
    }

    /// Extracts as `config` says from row-major RGB bytes and leaves the features on the
    /// GPU; the future waits for the keypoint count without blocking the thread (with
    /// `asynchronous`; else it blocks).
    pub async fn extract_on_gpu(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &SuperPointConfig,
        asynchronous: bool,
    ) -> Result<GpuFeatures> {
        let (dst, detection) = self.check(rgb, width, height, config)?;
        let gpu = &self.gpu;
        let cap = detection.keypoint_capacity() as u64;
        let keypoints = gpu.storage("superpoint.keypoints", cap * 8)?;
        let scores = gpu.storage("superpoint.scores", cap * 4)?;
        let descriptors = gpu.storage("superpoint.descriptors", cap * DESC_DIM as u64 * 4)?;
        let count_rb = Readback::new(gpu, "superpoint.count", 4);
        {
            let mut guard = self.workspace.lock()?;
            let ws = self.workspace_for(&mut guard, rgb, (width, height), dst, detection)?;
            let mut rec = Recorder::new(gpu, &mut ws.binds, "superpoint");
            let ws = &ws.bufs;
            let scale = [
                (dst.0 as f64 / width as f64) as f32,
                (dst.1 as f64 / height as f64) as f32,
            ];
            self.record_detections(&mut rec, ws, &detection, config, scale);
            let cells = ws.acts.cells;
            rec.stage("superpoint.describe");
            let b = DescribeBuffers {
                dense: &ws.acts.descriptors,
                state: &ws.dkd.state,
                sorted: &ws.dkd.sorted,
                descriptors: &ws.descriptors,
            };
            self.describe
                .record(&mut rec, cells, DESC_DIM as u32, cap as u32, &b);
            rec.copy(&ws.dkd.keypoints, 0, &keypoints, 0, keypoints.size());
            rec.copy(&ws.dkd.scores, 0, &scores, 0, scores.size());
            rec.copy(&ws.descriptors, 0, &descriptors, 0, descriptors.size());
            rec.copy(
                &ws.dkd.state,
                STATE_COUNT as u64 * 4,
                count_rb.staging(),
                0,
                4,
            );
            rec.submit()?;
        }
        let count = match asynchronous {
            true => count_rb.wait_async::<u32>(gpu).await?,
            false => count_rb.wait::<u32>(gpu)?,
        }[0] as usize;
        Ok(GpuFeatures {
            keypoints,
            scores: Some(scores),
            descriptors,
            descriptor_dim: DESC_DIM,
            count,
            image_size: [width as f32, height as f32],
        })
    }

    /// The dense stages of an image resized as `config` says (tests and debugging).
    pub fn stages(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &SuperPointConfig,
    ) -> Result<Stages> {
        let (dst, detection) = self.check(rgb, width, height, config)?;
        let gpu = &self.gpu;
        let mut guard = self.workspace.lock()?;
        let ws = self.workspace_for(&mut guard, rgb, (width, height), dst, detection)?;
        let mut rec = Recorder::new(gpu, &mut ws.binds, "superpoint stages");
        let ws = &ws.bufs;
        // The detection too: it writes the scores (its NMS leaves them as they are).
        self.record_detections(&mut rec, ws, &detection, config, [1.0, 1.0]);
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

    /// Checks the input; returns the resized size and the detection rules.
    fn check(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &SuperPointConfig,
    ) -> Result<((u32, u32), Detection)> {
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
        Ok((dst, detection))
    }

    /// The workspace for this size and rule (made anew when either changes), with `rgb`
    /// uploaded.
    fn workspace_for<'w>(
        &self,
        slot: &'w mut Option<Workspace>,
        rgb: &[u8],
        src: (u32, u32),
        dst: (u32, u32),
        detection: Detection,
    ) -> Result<&'w mut Workspace> {
        let key = SizeKey {
            src,
            dst,
            detection,
        };
        if slot.as_ref().map(|w| w.key) != Some(key) {
            *slot = None;
            let gpu = &self.gpu;
            let cap = detection.keypoint_capacity();
            let acts = Activations::new(gpu, Size { w: dst.0, h: dst.1 })?;
            let heat = gpu.storage("superpoint.heat", 64 * acts.cells.pixels() * 4)?;
            let bufs = Buffers {
                input: Input::new(gpu, "superpoint", src, dst)?,
                image: ImagePlanes::new(gpu, "superpoint.image", Geometry::new(dst.0, dst.1), 3)?,
                acts,
                heat,
                dkd: DkdBuffers::new(gpu, &detection)?,
                descriptors: gpu
                    .storage("superpoint.descriptors", cap as u64 * DESC_DIM as u64 * 4)?,
            };
            *slot = Some(Workspace {
                key,
                bufs,
                binds: RecorderState::default(),
            });
        }
        let ws = slot.as_mut().expect("workspace");
        self.workspace.profile(&self.gpu, ws);
        ws.bufs.input.upload(&self.gpu, rgb);
        Ok(ws)
    }
}

impl Extractor for SuperPoint {
    fn kind(&self) -> ExtractorKind {
        ExtractorKind::SuperPoint
    }

    fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    fn workspace(&self) -> &dyn WorkspaceStats {
        &self.workspace
    }

    fn run_on_gpu<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        options: &'a ExtractOptions,
        asynchronous: bool,
    ) -> ExtractFuture<'a, GpuFeatures> {
        Box::pin(async move {
            let config = SuperPointConfig::from_options(options);
            self.extract_on_gpu(rgb, width, height, &config, asynchronous)
                .await
        })
    }
}
