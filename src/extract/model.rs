//! What every extractor does alike around its own network: check the input, keep a
//! workspace for the image's size, give the result buffers of its own, read back the one
//! count, block or not. An extractor implements [`Model`] (its settings, checks, buffers and
//! what it records); [`Extractor`] and [`ExtractWith`] follow from it.

use crate::error::Result;
use crate::extract::slot::{Key, Slot, Workspace, WorkspaceBuffers, WorkspaceStats};
use crate::extract::{ExtractFuture, ExtractOptions, Extractor, ExtractorConfig, ExtractorKind};
use crate::features::{GpuFeatures, ImageFeatures};
use crate::gpu::{GpuContext, Readback, Recorder};

/// What the checks of one image and config decided.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Plan<R> {
    /// The image's size after resizing.
    pub dst: (u32, u32),
    /// The extractor's rule for it (part of the workspace's [`Key`]).
    pub rule: R,
    /// Keypoints the result buffers hold at most; 0: the config asks for none, nothing runs.
    pub capacity: u32,
}

/// The workspace's buffers the recorded passes leave the features in.
pub(crate) struct Written<'a> {
    /// `[capacity][2]` f32 keypoints in the input image's pixels.
    pub keypoints: &'a wgpu::Buffer,
    /// `[capacity]` f32 scores.
    pub scores: &'a wgpu::Buffer,
    /// `[capacity][D]` f32 descriptors.
    pub descriptors: &'a wgpu::Buffer,
    /// The u32 keypoint count: its buffer and byte offset.
    pub count: (&'a wgpu::Buffer, u64),
}

/// An extractor's own part.
pub(crate) trait Model: Configured + Send + Sync {
    /// What its buffers are made for besides the sizes.
    type Rule: Copy + PartialEq + Send + Sync;
    /// Its buffers of one size and rule.
    type Buffers: WorkspaceBuffers;
    /// The prefix of its buffers' labels ("disk").
    const LABEL: &'static str;

    /// Which extractor it is.
    fn kind(&self) -> ExtractorKind;
    /// The GPU context it runs on.
    fn gpu(&self) -> &GpuContext;
    /// Its workspace.
    fn slot(&self) -> &Slot<Self::Rule, Self::Buffers>;
    /// Checks the image and `config` (sizes, values, the driver's loop limit).
    fn plan(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &Self::Config,
    ) -> Result<Plan<Self::Rule>>;
    /// New buffers for an image of size `src` planned as `plan`.
    fn buffers(&self, src: (u32, u32), plan: &Plan<Self::Rule>) -> Result<Self::Buffers>;
    /// Records the extraction of the uploaded image; `scale` maps the input image's pixels
    /// to the resized image's, as the official wrappers compute it.
    fn record<'b>(
        &self,
        rec: &mut Recorder,
        bufs: &'b mut Self::Buffers,
        plan: &Plan<Self::Rule>,
        config: &Self::Config,
        scale: [f32; 2],
    ) -> Result<Written<'b>>;

    /// The locked slot's workspace for `plan` of an image of size `src`, with `rgb` uploaded.
    fn workspace_for<'w>(
        &self,
        slot: &'w mut Option<Workspace<Self::Rule, Self::Buffers>>,
        rgb: &[u8],
        src: (u32, u32),
        plan: &Plan<Self::Rule>,
    ) -> Result<&'w mut Workspace<Self::Rule, Self::Buffers>> {
        let key = Key {
            src,
            dst: plan.dst,
            rule: plan.rule,
        };
        let build = || self.buffers(src, plan);
        self.slot().get(slot, Model::gpu(self), key, rgb, build)
    }
}

/// An extractor's own settings type.
pub trait Configured {
    /// [`crate::extract::DiskConfig`], [`crate::extract::AlikedConfig`] or
    /// [`crate::extract::SuperPointConfig`].
    type Config: ExtractorConfig + Send + Sync;
}

/// An extractor driven by its own settings ([`Configured::Config`]) rather than the common
/// [`ExtractOptions`].
pub trait ExtractWith: Extractor + Configured {
    /// Extracts as `config` says from row-major RGB bytes and leaves the features on the
    /// GPU; the future waits for the keypoint count without blocking the thread (with
    /// `asynchronous`; else it blocks).
    fn extract_gpu_with<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        config: &'a Self::Config,
        asynchronous: bool,
    ) -> ExtractFuture<'a, GpuFeatures>;

    /// [`ExtractWith::extract_gpu_with`], blocking, the features copied to the CPU.
    #[cfg(not(target_arch = "wasm32"))]
    fn extract_rgb8_with(
        &self,
        rgb: &[u8],
        width: u32,
        height: u32,
        config: &Self::Config,
    ) -> Result<ImageFeatures> {
        pollster::block_on(self.extract_gpu_with(rgb, width, height, config, false))?
            .download(self.gpu())
    }

    /// [`ExtractWith::extract_rgb8_with`] of a decoded image (grayscale is expanded to RGB,
    /// alpha dropped).
    #[cfg(not(target_arch = "wasm32"))]
    fn extract_with(
        &self,
        image: &image::DynamicImage,
        config: &Self::Config,
    ) -> Result<ImageFeatures> {
        let rgb = image.to_rgb8();
        self.extract_rgb8_with(rgb.as_raw(), rgb.width(), rgb.height(), config)
    }
}

impl<T: Model> ExtractWith for T {
    fn extract_gpu_with<'a>(
        &'a self,
        rgb: &'a [u8],
        width: u32,
        height: u32,
        config: &'a Self::Config,
        asynchronous: bool,
    ) -> ExtractFuture<'a, GpuFeatures> {
        Box::pin(run(self, rgb, width, height, config, asynchronous))
    }
}

impl<T: Model> Extractor for T {
    fn kind(&self) -> ExtractorKind {
        Model::kind(self)
    }

    fn gpu(&self) -> &GpuContext {
        Model::gpu(self)
    }

    fn workspace(&self) -> &dyn WorkspaceStats {
        self.slot()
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
            let config = T::Config::from_options(options);
            run(self, rgb, width, height, &config, asynchronous).await
        })
    }
}

/// One extraction: the checks, the workspace, the passes, the result copied to buffers of
/// its own (the workspace's are bound to cached bind groups and overwritten by the next
/// image), the count read back.
async fn run<T: Model>(
    model: &T,
    rgb: &[u8],
    width: u32,
    height: u32,
    config: &T::Config,
    asynchronous: bool,
) -> Result<GpuFeatures> {
    let plan = model.plan(rgb, width, height, config)?;
    let gpu = Model::gpu(model);
    let dim = Model::kind(model).descriptor_dim();
    let cap = plan.capacity.max(1) as u64;
    let label = |what: &str| format!("{}.{what}", T::LABEL);
    let keypoints = gpu.storage(&label("keypoints"), cap * 8)?;
    let scores = gpu.storage(&label("scores"), cap * 4)?;
    let descriptors = gpu.storage(&label("descriptors"), cap * dim as u64 * 4)?;
    let mut features = GpuFeatures {
        keypoints,
        scores: None,
        descriptors,
        descriptor_dim: dim,
        count: 0,
        image_size: [width as f32, height as f32],
    };
    if plan.capacity == 0 {
        features.scores = Some(scores);
        return Ok(features);
    }
    let count_rb = Readback::new(gpu, &label("count"), 4);
    // The workspace is held while recording only: the results have buffers of their own.
    {
        let mut guard = model.slot().lock()?;
        let ws = model.workspace_for(&mut guard, rgb, (width, height), &plan)?;
        let mut rec = Recorder::new(gpu, &mut ws.binds, T::LABEL);
        // Python floats, then a float32 tensor, as the wrappers compute it.
        let scale = [
            (plan.dst.0 as f64 / width as f64) as f32,
            (plan.dst.1 as f64 / height as f64) as f32,
        ];
        let w = model.record(&mut rec, &mut ws.bufs, &plan, config, scale)?;
        let f = &features;
        rec.copy(w.keypoints, 0, &f.keypoints, 0, f.keypoints.size());
        rec.copy(w.scores, 0, &scores, 0, scores.size());
        rec.copy(w.descriptors, 0, &f.descriptors, 0, f.descriptors.size());
        rec.copy(w.count.0, w.count.1, count_rb.staging(), 0, 4);
        rec.submit()?;
    }
    features.count = match asynchronous {
        true => count_rb.wait_async::<u32>(gpu).await?,
        false => count_rb.wait::<u32>(gpu)?,
    }[0] as usize;
    features.scores = Some(scores);
    Ok(features)
}
