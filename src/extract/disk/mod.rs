//! DISK ("DISK: Learning local features with policy gradient", Tyszkiewicz, Fua and Trulls,
//! NeurIPS 2020) on the GPU, as LightGlue's DISK wrapper runs kornia's implementation:
//!
//! 1. RGB in [0, 1], resized so the long side is [`DiskConfig::resize`] (kornia's
//!    antialiased bilinear resize), zero-padded right and bottom to a multiple of 16
//!    ([`preprocess`]);
//! 2. the U-Net ([`unet`]): 5×5 convolutions ([`conv`]) with InstanceNorm → PReLU before
//!    each but the first, avg-pool down, bilinear up ([`blocks`]); 128 descriptor channels
//!    and a heatmap of logits;
//! 3. the heatmap cropped to the image, strict 5×5 maxima above the threshold, the
//!    `max_keypoints` best in raster order, descriptors at those pixels L2-normalised
//!    ([`detect`]); keypoints mapped back to the original image with (k + 0.5)/scale − 0.5.
//!
//! Everything runs on the GPU; only the keypoints, scores and descriptors come back, or
//! they stay there for [`crate::Matcher::match_gpu_features`] ([`crate::Extractor::extract_gpu`]).
//! The descriptor channels are computed at the keypoints only: over the whole image they
//! would be four fifths of the network's arithmetic.

// The stages, public for the kernel tests, not a stable API.
#[doc(hidden)]
pub mod act;
#[doc(hidden)]
pub mod blocks;
#[doc(hidden)]
pub mod conv;
#[doc(hidden)]
pub mod detect;
#[doc(hidden)]
pub mod preprocess;
#[doc(hidden)]
pub mod unet;
#[doc(hidden)]
pub mod weights;

use std::path::Path;

use crate::error::{Error, Result};
use crate::extract::input::{self, Input};
use crate::extract::model::{Configured, Model, Plan, Written};
use crate::extract::slot::{Slot, WorkspaceBuffers};
use crate::extract::{ExtractorConfig, ExtractorKind};
use crate::gpu::{GpuContext, Recorder};

use conv::Sampled;
use detect::{Detect, DetectBuffers, Outputs, Selection, STATE_COUNT};
use preprocess::Preprocess;
use unet::{Head, UnetActs, UnetKernels, UnetWeights};
pub use weights::{DiskWeights, DESC_DIM};

/// The smallest image side DISK takes (after resizing): the U-Net halves it four times.
pub const MIN_SIDE: u32 = 16;

/// How [`Disk`] extracts. The defaults are LightGlue's DISK wrapper's with 2048 keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct DiskConfig {
    /// Keypoints kept at most (the strongest, ties at the cut in raster order); `None`
    /// keeps every maximum.
    pub max_keypoints: Option<usize>,
    /// Length of the long side after resizing; `None` keeps the image's size.
    pub resize: Option<u32>,
    /// Keypoints need a heatmap logit strictly above this.
    pub detection_threshold: f32,
    /// Side of the NMS window.
    pub nms_window: u32,
}

impl Default for DiskConfig {
    fn default() -> Self {
        Self {
            max_keypoints: Some(2048),
            resize: Some(1024),
            detection_threshold: 0.0,
            nms_window: 5,
        }
    }
}

/// The raw U-Net output of an image, cropped to the (resized) image: `[129][height][width]`,
/// descriptor channels 0..128 before normalisation, heatmap logits in channel 128.
#[derive(Clone, Debug)]
pub struct DenseMap {
    /// Width of the resized image.
    pub width: u32,
    /// Height of the resized image.
    pub height: u32,
    /// `[129][height][width]`.
    pub data: Vec<f32>,
}

/// The buffers of one image size and head.
pub(crate) struct Buffers {
    input: Input,
    acts: UnetActs,
    /// Made for the first extraction, anew when its selection changes.
    detect: Option<DetectSpace>,
}

impl WorkspaceBuffers for Buffers {
    fn input(&self) -> &Input {
        &self.input
    }

    fn bytes(&self) -> u64 {
        self.acts.bytes() + self.input.bytes()
    }
}

/// Detection scratch and outputs of one selection rule and image size.
struct DetectSpace {
    selection: Selection,
    bufs: DetectBuffers,
    index: wgpu::Buffer,
    keypoints: wgpu::Buffer,
    scores: wgpu::Buffer,
    descriptors: wgpu::Buffer,
}

/// DISK on a GPU: built once from weights, then extracts keypoints from images.
///
/// `Send + Sync`; calls are serialised (they share one workspace, kept for the last image
/// size).
pub struct Disk {
    gpu: GpuContext,
    weights: UnetWeights,
    unet: UnetKernels,
    preprocess: Preprocess,
    detect: Detect,
    workspace: Slot<Head, Buffers>,
}

impl Disk {
    /// Uploads the weights and compiles the kernels (see [`GpuContext::prepare_pipelines`]).
    pub fn new(gpu: &GpuContext, weights: &DiskWeights) -> Result<Self> {
        let disk = Self {
            gpu: gpu.clone(),
            weights: UnetWeights::new(gpu, weights)?,
            unet: UnetKernels::new(gpu)?,
            preprocess: Preprocess::new(gpu)?,
            detect: Detect::new(gpu)?,
            workspace: Slot::new("DISK"),
        };
        // Compiled now, not inside the first extraction (lavapipe compiles at first dispatch).
        gpu.prepare_pipelines()?;
        Ok(disk)
    }

    /// The DISK "depth" extractor on `gpu`, its weights from the cache (fetched first if needed).
    pub fn depth(gpu: &GpuContext) -> Result<Self> {
        Self::from_file(
            gpu,
            crate::weights::pretrained::Pretrained::DiskDepth.path()?,
        )
    }

    /// Loads `weights/disk_depth.safetensors` (or another file with kornia's names).
    pub fn from_file(gpu: &GpuContext, path: impl AsRef<Path>) -> Result<Self> {
        Self::new(gpu, &DiskWeights::from_file(path)?)
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// The raw 129-channel U-Net output of an image resized as `config` says, cropped to the
    /// resized image (tests and debugging; slow: every descriptor channel everywhere).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn dense_map(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &DiskConfig,
    ) -> Result<DenseMap> {
        let dst = self.check(rgb, width, height, config)?;
        let plan = Plan {
            dst,
            rule: Head::Dense,
            capacity: 0,
        };
        let mut guard = self.workspace.lock()?;
        let ws = self.workspace_for(&mut guard, rgb, (width, height), &plan)?;
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "disk dense");
        let acts = &ws.bufs.acts;
        ws.bufs
            .input
            .record(&mut rec, &self.preprocess, &acts.image);
        acts.record(&mut rec, &self.unet, &self.weights);
        rec.submit()?;
        let full = acts.out.download(&self.gpu)?;
        let g = acts.out.geom;
        let (w, h) = (dst.0 as usize, dst.1 as usize);
        let mut data = Vec::with_capacity(full.len());
        for plane in full.chunks_exact((g.w * g.h) as usize) {
            for y in 0..h {
                data.extend_from_slice(&plane[y * g.w as usize..][..w]);
            }
        }
        Ok(DenseMap {
            width: dst.0,
            height: dst.1,
            data,
        })
    }

    /// Checks the input; returns the resized size.
    fn check(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &DiskConfig,
    ) -> Result<(u32, u32)> {
        let dst = input::resized(rgb, width, height, config.resize, MIN_SIDE, "DISK")?;
        let what = format!("a {}×{} image", dst.0, dst.1);
        let padded = (dst.0.next_multiple_of(16), dst.1.next_multiple_of(16));
        let sel = Selection {
            w: dst.0,
            h: dst.1,
            window: config.nms_window,
            threshold: 0.0,
            max_k: 0,
        };
        self.gpu.check_loops(
            "disk.unet",
            &what,
            unet::loop_iterations(padded.0, padded.1),
        )?;
        self.gpu
            .check_loops("disk.detect", &what, sel.loop_iterations())?;
        Ok(dst)
    }
}

impl ExtractorConfig for DiskConfig {
    fn common_mut(&mut self) -> (&mut Option<usize>, &mut Option<u32>, &mut f32) {
        (
            &mut self.max_keypoints,
            &mut self.resize,
            &mut self.detection_threshold,
        )
    }
}

impl Configured for Disk {
    type Config = DiskConfig;
}

impl Model for Disk {
    type Rule = Head;
    type Buffers = Buffers;
    const LABEL: &'static str = "disk";

    fn kind(&self) -> ExtractorKind {
        ExtractorKind::Disk
    }

    fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    fn slot(&self) -> &Slot<Head, Buffers> {
        &self.workspace
    }

    fn plan(&self, rgb: &[u8], width: u32, height: u32, config: &DiskConfig) -> Result<Plan<Head>> {
        let dst = self.check(rgb, width, height, config)?;
        if config.nms_window == 0 {
            return Err(Error::InvalidInput("nms_window must be at least 1".into()));
        }
        if config.detection_threshold.is_nan() {
            return Err(Error::InvalidInput("detection_threshold is NaN".into()));
        }
        let capacity = match config.max_keypoints {
            Some(0) => 0,
            _ => selection(dst, config).keypoint_capacity(),
        };
        Ok(Plan {
            dst,
            rule: Head::Sparse { w: dst.0, h: dst.1 },
            capacity,
        })
    }

    fn buffers(&self, src: (u32, u32), plan: &Plan<Head>) -> Result<Buffers> {
        let (gpu, dst) = (&self.gpu, plan.dst);
        let padded = (dst.0.next_multiple_of(16), dst.1.next_multiple_of(16));
        Ok(Buffers {
            input: Input::new(gpu, "disk", src, dst)?,
            acts: UnetActs::new(gpu, padded.0, padded.1, plan.rule)?,
            detect: None,
        })
    }

    fn record<'b>(
        &self,
        rec: &mut Recorder,
        ws: &'b mut Buffers,
        plan: &Plan<Head>,
        config: &DiskConfig,
        scale: [f32; 2],
    ) -> Result<Written<'b>> {
        let (gpu, dst) = (&self.gpu, plan.dst);
        let sel = selection(dst, config);
        if ws.detect.as_ref().map(|d| d.selection) != Some(sel) {
            ws.detect = None;
            let cap = sel.keypoint_capacity() as u64;
            ws.detect = Some(DetectSpace {
                selection: sel,
                bufs: DetectBuffers::new(gpu, &sel)?,
                index: gpu.storage("disk.index", cap * 4)?,
                keypoints: gpu.storage("disk.keypoints", cap * 8)?,
                scores: gpu.storage("disk.scores", cap * 4)?,
                descriptors: gpu.storage("disk.descriptors", cap * DESC_DIM as u64 * 4)?,
            });
        }
        let ws: &'b Buffers = ws;
        let d = ws.detect.as_ref().expect("detection buffers");
        let out = Outputs {
            index: &d.index,
            scores: &d.scores,
            descriptors: &d.descriptors,
            keypoints: &d.keypoints,
            dim: DESC_DIM as u32,
        };
        rec.stage("disk.preprocess");
        ws.input.record(rec, &self.preprocess, &ws.acts.image);
        ws.acts.record(rec, &self.unet, &self.weights);
        rec.stage("disk.detect");
        self.detect.select(rec, &sel, &ws.acts.out, &d.bufs, &out);
        rec.stage("disk.describe");
        let at = Sampled {
            index: &d.index,
            w: dst.0,
            state: &d.bufs.state,
            desc: &d.descriptors,
            dim: DESC_DIM as u32,
            cap: plan.capacity,
        };
        let inputs = ws.acts.head_inputs();
        self.unet
            .describe
            .record(rec, self.weights.head(), &inputs, &at);
        rec.stage("disk.detect");
        self.detect
            .finish(rec, &sel, &ws.acts.out, &d.bufs, &out, scale);
        Ok(Written {
            keypoints: &d.keypoints,
            scores: &d.scores,
            descriptors: &d.descriptors,
            count: (&d.bufs.state, STATE_COUNT as u64 * 4),
        })
    }
}

/// The selection `config` asks for in an image resized to `dst`.
fn selection(dst: (u32, u32), config: &DiskConfig) -> Selection {
    Selection {
        w: dst.0,
        h: dst.1,
        window: config.nms_window,
        threshold: config.detection_threshold,
        max_k: config
            .max_keypoints
            .map_or(u32::MAX, |k| k.min(u32::MAX as usize) as u32),
    }
}
