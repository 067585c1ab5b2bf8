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
//! they stay there for [`crate::Matcher::match_gpu_features`] ([`Disk::extract_gpu`]).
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
use crate::extract::slot::{Scratch, Slot, WorkspaceStats};
use crate::extract::{ExtractFuture, ExtractOptions, Extractor, ExtractorConfig, ExtractorKind};
use crate::features::{GpuFeatures, ImageFeatures};
use crate::gpu::{GpuContext, Readback, Recorder, RecorderState};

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

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct SizeKey {
    src: (u32, u32),
    dst: (u32, u32),
    head: Head,
}

struct Workspace {
    key: SizeKey,
    input: Input,
    acts: UnetActs,
    detect: Option<DetectSpace>,
    binds: RecorderState,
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
    workspace: Slot<Workspace>,
}

impl Scratch for Workspace {
    fn binds(&mut self) -> &mut RecorderState {
        &mut self.binds
    }

    fn binds_ref(&self) -> &RecorderState {
        &self.binds
    }

    fn bytes(&self) -> u64 {
        self.acts.bytes() + self.input.bytes()
    }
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

    /// Extracts keypoints from an image (grayscale is expanded to RGB, alpha dropped).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn extract(
        &self,
        image: &image::DynamicImage,
        config: &DiskConfig,
    ) -> Result<ImageFeatures> {
        let rgb = image.to_rgb8();
        self.extract_rgb8(rgb.as_raw(), rgb.width(), rgb.height(), config)
    }

    /// Extracts keypoints from row-major RGB bytes.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn extract_rgb8(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &DiskConfig,
    ) -> Result<ImageFeatures> {
        self.extract_gpu_rgb8(rgb, width, height, config)?
            .download(&self.gpu)
    }

    /// Extracts keypoints and leaves them on the GPU (for the matcher).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn extract_gpu(
        &self,
        image: &image::DynamicImage,
        config: &DiskConfig,
    ) -> Result<GpuFeatures> {
        let rgb = image.to_rgb8();
        self.extract_gpu_rgb8(rgb.as_raw(), rgb.width(), rgb.height(), config)
    }

    /// [`Disk::extract_gpu`] from row-major RGB bytes.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn extract_gpu_rgb8(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &DiskConfig,
    ) -> Result<GpuFeatures> {
        pollster::block_on(self.extract_on_gpu(rgb, width, height, config, false))
    }

    /// [`Disk::extract_gpu`] without blocking the thread: the future waits for the GPU (the
    /// one count it reads back) as `Matcher::match_features_async` does.
    pub async fn extract_gpu_async(
        &self,
        image: &image::DynamicImage,
        config: &DiskConfig,
    ) -> Result<GpuFeatures> {
        let rgb = image.to_rgb8();
        self.extract_on_gpu(rgb.as_raw(), rgb.width(), rgb.height(), config, true)
            .await
    }

    async fn extract_on_gpu(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &DiskConfig,
        asynchronous: bool,
    ) -> Result<GpuFeatures> {
        let dst = self.check(rgb, width, height, config)?;
        let window = config.nms_window;
        if window == 0 {
            return Err(Error::InvalidInput("nms_window must be at least 1".into()));
        }
        if config.detection_threshold.is_nan() {
            return Err(Error::InvalidInput("detection_threshold is NaN".into()));
        }
        let sel = Selection {
            w: dst.0,
            h: dst.1,
            window,
            threshold: config.detection_threshold,
            max_k: config
                .max_keypoints
                .map_or(u32::MAX, |k| k.min(u32::MAX as usize) as u32),
        };
        let cap = sel.keypoint_capacity() as u64;
        let gpu = &self.gpu;
        // The result gets buffers of its own (the workspace's are bound to cached bind groups
        // and overwritten by the next image).
        let keypoints = gpu.storage("disk.keypoints", cap * 8)?;
        let scores = gpu.storage("disk.scores", cap * 4)?;
        let descriptors = gpu.storage("disk.descriptors", cap * DESC_DIM as u64 * 4)?;
        let image_size = [width, height];
        if config.max_keypoints == Some(0) {
            return Ok(GpuFeatures {
                keypoints,
                scores: Some(scores),
                descriptors,
                descriptor_dim: DESC_DIM,
                count: 0,
                image_size: image_size.map(|v| v as f32),
            });
        }
        let head = Head::Sparse { w: dst.0, h: dst.1 };
        let count_rb = Readback::new(gpu, "disk.count", 4);
        // The workspace is held while recording only: the results have buffers of their own.
        {
            let mut guard = self.workspace.lock()?;
            let ws = self.workspace_for(&mut guard, rgb, (width, height), dst, head)?;
            if ws.detect.as_ref().map(|d| d.selection) != Some(sel) {
                ws.detect = None;
                ws.detect = Some(DetectSpace {
                    selection: sel,
                    bufs: DetectBuffers::new(gpu, &sel)?,
                    index: gpu.storage("disk.index", cap * 4)?,
                    keypoints: gpu.storage("disk.keypoints", cap * 8)?,
                    scores: gpu.storage("disk.scores", cap * 4)?,
                    descriptors: gpu.storage("disk.descriptors", cap * DESC_DIM as u64 * 4)?,
                });
            }
            let d = ws.detect.as_ref().expect("detection buffers");
            let out = Outputs {
                index: &d.index,
                scores: &d.scores,
                descriptors: &d.descriptors,
                keypoints: &d.keypoints,
                dim: DESC_DIM as u32,
            };
            // Scale as the wrapper computes it: Python floats, then a float32 tensor.
            let scale = [
                (dst.0 as f64 / width as f64) as f32,
                (dst.1 as f64 / height as f64) as f32,
            ];
            let mut rec = Recorder::new(gpu, &mut ws.binds, "disk");
            rec.stage("disk.preprocess");
            ws.input.record(&mut rec, &self.preprocess, &ws.acts.image);
            ws.acts.record(&mut rec, &self.unet, &self.weights);
            rec.stage("disk.detect");
            self.detect
                .select(&mut rec, &sel, &ws.acts.out, &d.bufs, &out);
            rec.stage("disk.describe");
            let at = Sampled {
                index: &d.index,
                w: dst.0,
                state: &d.bufs.state,
                desc: &d.descriptors,
                dim: DESC_DIM as u32,
                cap: cap as u32,
            };
            let head = self.weights.head();
            let inputs = ws.acts.head_inputs();
            self.unet.describe.record(&mut rec, head, &inputs, &at);
            rec.stage("disk.detect");
            self.detect
                .finish(&mut rec, &sel, &ws.acts.out, &d.bufs, &out, scale);
            rec.copy(&d.keypoints, 0, &keypoints, 0, keypoints.size());
            rec.copy(&d.scores, 0, &scores, 0, scores.size());
            rec.copy(&d.descriptors, 0, &descriptors, 0, descriptors.size());
            let at = STATE_COUNT as u64 * 4;
            rec.copy(&d.bufs.state, at, count_rb.staging(), 0, 4);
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
            image_size: image_size.map(|v| v as f32),
        })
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
        let mut guard = self.workspace.lock()?;
        let ws = self.workspace_for(&mut guard, rgb, (width, height), dst, Head::Dense)?;
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "disk dense");
        ws.input.record(&mut rec, &self.preprocess, &ws.acts.image);
        ws.acts.record(&mut rec, &self.unet, &self.weights);
        rec.submit()?;
        let full = ws.acts.out.download(&self.gpu)?;
        let g = ws.acts.out.geom;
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

    /// The workspace for this size (made anew when the size changes), with `rgb` uploaded.
    fn workspace_for<'w>(
        &self,
        slot: &'w mut Option<Workspace>,
        rgb: &[u8],
        src: (u32, u32),
        dst: (u32, u32),
        head: Head,
    ) -> Result<&'w mut Workspace> {
        let key = SizeKey { src, dst, head };
        if slot.as_ref().map(|w| w.key) != Some(key) {
            *slot = None;
            let gpu = &self.gpu;
            let padded = (dst.0.next_multiple_of(16), dst.1.next_multiple_of(16));
            *slot = Some(Workspace {
                key,
                input: Input::new(gpu, "disk", src, dst)?,
                acts: UnetActs::new(gpu, padded.0, padded.1, head)?,
                detect: None,
                binds: RecorderState::default(),
            });
        }
        let ws = slot.as_mut().expect("workspace");
        self.workspace.profile(&self.gpu, ws);
        ws.input.upload(&self.gpu, rgb);
        Ok(ws)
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

impl Extractor for Disk {
    fn kind(&self) -> ExtractorKind {
        ExtractorKind::Disk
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
            let config = DiskConfig::from_options(options);
            self.extract_on_gpu(rgb, width, height, &config, asynchronous)
                .await
        })
    }
}
