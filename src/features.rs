//! Local features of an image, what the extractors give and the matcher takes: on the CPU
//! ([`ImageFeatures`], and [`Features`], the matcher's view of keypoints and descriptors
//! in arrays of the caller's) or in GPU buffers ([`GpuFeatures`]).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Readback};
use crate::tensors::TensorFile;

/// Local features of one image, on the CPU.
#[derive(Clone, Copy, Debug)]
pub struct Features<'a> {
    /// Keypoints in pixels, (x, y), as the extractor returns them. Points outside the image
    /// are matched as the official code does: they are not clamped.
    pub keypoints: &'a [[f32; 2]],
    /// Descriptors, row-major `[N, D]`.
    pub descriptors: &'a [f32],
    /// Image size (width, height) in pixels; keypoints are normalised by it.
    pub image_size: [f32; 2],
    /// (scale, orientation) per keypoint, for models with a 4-D positional encoding
    /// (SIFT, DoG-HardNet); `None` otherwise.
    pub scale_orientation: Option<&'a [[f32; 2]]>,
}

impl<'a> Features<'a> {
    /// Keypoints, descriptors and image size.
    pub fn new(keypoints: &'a [[f32; 2]], descriptors: &'a [f32], image_size: [f32; 2]) -> Self {
        Self {
            keypoints,
            descriptors,
            image_size,
            scale_orientation: None,
        }
    }

    /// [`Features::new`] from `glam` points (the same memory, no copy).
    pub fn from_points(
        keypoints: &'a [glam::Vec2],
        descriptors: &'a [f32],
        image_size: glam::Vec2,
    ) -> Self {
        Self::new(
            bytemuck::cast_slice(keypoints),
            descriptors,
            image_size.to_array(),
        )
    }

    /// The keypoints as `glam` points (the same memory, no copy).
    pub fn points(&self) -> &'a [glam::Vec2] {
        bytemuck::cast_slice(self.keypoints)
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Checks shapes and values against a model taking `dim`-wide descriptors and `pos_dims`
    /// positional inputs. `name` is "image0" or "image1" in messages.
    pub(crate) fn validate(&self, name: &str, dim: usize, pos_dims: usize) -> Result<()> {
        let n = self.keypoints.len();
        if self.descriptors.len() != n * dim {
            let got = if n > 0 && self.descriptors.len().is_multiple_of(n) {
                format!(
                    "{} values ({n} × {})",
                    self.descriptors.len(),
                    self.descriptors.len() / n
                )
            } else {
                format!("{} values", self.descriptors.len())
            };
            return Err(Error::InvalidInput(format!(
                "{name}: {n} keypoints need {n} × {dim} descriptor values, got {got}"
            )));
        }
        let [w, h] = self.image_size;
        if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
            return Err(Error::InvalidInput(format!(
                "{name}: image size must be positive and finite, got {w} × {h}"
            )));
        }
        if let Some(i) = self
            .keypoints
            .iter()
            .position(|k| !k.iter().all(|v| v.is_finite()))
        {
            return Err(Error::InvalidInput(format!(
                "{name}: keypoints[{i}] = {:?} is not finite",
                self.keypoints[i]
            )));
        }
        if let Some(i) = self.descriptors.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "{name}: descriptors[{}][{}] = {} is not finite",
                i / dim,
                i % dim,
                self.descriptors[i]
            )));
        }
        match (pos_dims, self.scale_orientation) {
            (2, None) => {}
            (2, Some(_)) => {
                return Err(Error::InvalidInput(format!(
                    "{name}: this model's positional encoding takes (x, y) only; drop scale_orientation"
                )))
            }
            (_, None) => {
                return Err(Error::InvalidInput(format!(
                    "{name}: this model needs (scale, orientation) per keypoint"
                )))
            }
            (_, Some(so)) => {
                if so.len() != n {
                    return Err(Error::InvalidInput(format!(
                        "{name}: {n} keypoints but {} (scale, orientation) pairs",
                        so.len()
                    )));
                }
                if let Some(i) = so.iter().position(|k| !k.iter().all(|v| v.is_finite())) {
                    return Err(Error::InvalidInput(format!("{name}: scale_orientation[{i}] is not finite")));
                }
            }
        }
        Ok(())
    }

    /// Rows of the positional input: (x, y) or (x, y, scale, orientation).
    pub(crate) fn positional_rows(&self, pos_dims: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.len() * pos_dims);
        for (i, k) in self.keypoints.iter().enumerate() {
            out.extend_from_slice(k);
            if let Some(so) = self.scale_orientation.filter(|_| pos_dims == 4) {
                out.extend_from_slice(&so[i]);
            }
        }
        out
    }
}

/// Keypoints, descriptors and scores of one image, on the CPU: what an extractor returns,
/// the feature files hold, and [`ImageFeatures::features`] lends the matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageFeatures {
    /// (x, y) in pixels of the image as matched (OpenCV's convention: pixel centres at
    /// integers).
    pub keypoints: Vec<[f32; 2]>,
    /// Detection score of each keypoint (DISK: the heatmap logit).
    pub scores: Vec<f32>,
    /// Row-major `[N, descriptor_dim]`.
    pub descriptors: Vec<f32>,
    /// D.
    pub descriptor_dim: usize,
    /// (width, height) in pixels.
    pub image_size: [u32; 2],
    /// Each keypoint's (scale, orientation in radians), for the matchers whose positional
    /// encoding takes them (sift, doghardnet: `add_scale_ori`); `None` for the extractors
    /// here, whose matchers take (x, y) only.
    pub scale_orientation: Option<Vec<[f32; 2]>>,
}

/// `metadata["format"]` of the feature files written here.
pub const FEATURE_FORMAT: &str = "lightglue-wgpu features";

/// `metadata["extractor"]` of a feature file: the name of the extractor that made it
/// ([`crate::ExtractorKind::name`]), written by [`ImageFeatures::write_with`] (the pipeline's
/// feature stores, `lightglue pairs --features`) and read by
/// [`crate::extract::recorded_extractor`]. Files
/// without it (written before it was recorded, or by [`ImageFeatures::write`]) say nothing
/// of their extractor.
pub const EXTRACTOR_KEY: &str = "extractor";

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl ImageFeatures {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// The matcher's view.
    pub fn features(&self) -> Features<'_> {
        Features {
            scale_orientation: self.scale_orientation.as_deref(),
            ..Features::new(
                &self.keypoints,
                &self.descriptors,
                [self.image_size[0] as f32, self.image_size[1] as f32],
            )
        }
    }

    /// The feature file's bytes (safetensors, little-endian f32), its metadata the format
    /// only.
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        self.to_safetensors_with(&BTreeMap::new())
    }

    /// [`ImageFeatures::to_safetensors`] with `metadata` besides the format (as
    /// [`EXTRACTOR_KEY`] and the other settings of
    /// [`crate::pipeline::PipelineConfig::feature_settings`]); a `format` entry there is
    /// ignored.
    pub fn to_safetensors_with(&self, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>> {
        let n = self.len();
        let k: Vec<f32> = self.keypoints.iter().flatten().copied().collect();
        let size = [self.image_size[0] as f32, self.image_size[1] as f32];
        let bufs = [
            ("keypoints", vec![n, 2], f32_bytes(&k)),
            (
                "descriptors",
                vec![n, self.descriptor_dim],
                f32_bytes(&self.descriptors),
            ),
            ("image_size", vec![2], f32_bytes(&size)),
            ("scores", vec![n], f32_bytes(&self.scores)),
        ];
        let so: Option<Vec<f32>> = self
            .scale_orientation
            .as_ref()
            .map(|so| so.iter().flatten().copied().collect());
        let so = so.map(|v| ("scale_orientation", vec![n, 2], f32_bytes(&v)));
        let bad = |e: safetensors::SafeTensorError| Error::SafeTensors {
            path: "<features>".into(),
            message: e.to_string(),
        };
        let mut views = Vec::new();
        for (name, shape, bytes) in bufs.iter().chain(&so) {
            views.push((
                *name,
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                    .map_err(bad)?,
            ));
        }
        let mut meta: HashMap<String, String> = metadata
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        meta.insert("format".to_string(), FEATURE_FORMAT.to_string());
        safetensors::serialize(views, Some(meta)).map_err(bad)
    }

    /// Writes the feature file, under a temporary name renamed into place (a failure or a
    /// kill never leaves a partial file).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        crate::files::write_atomic(path.as_ref(), &self.to_safetensors()?)
    }

    /// [`ImageFeatures::write`] with `metadata` besides the format
    /// ([`ImageFeatures::to_safetensors_with`]).
    pub fn write_with(
        &self,
        path: impl AsRef<Path>,
        metadata: &BTreeMap<String, String>,
    ) -> Result<()> {
        crate::files::write_atomic(path.as_ref(), &self.to_safetensors_with(metadata)?)
    }

    /// Reads a feature file (`scores` may be absent: zeros then).
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_tensors(&TensorFile::open(path)?)
    }

    /// The features held by a parsed feature file: `keypoints` `[N, 2]`, `descriptors`
    /// `[N, D]`, `image_size` `[2]` (whole pixels) and, if present, `scores` `[N]` and
    /// `scale_orientation` `[N, 2]`.
    pub fn from_tensors(f: &TensorFile) -> Result<Self> {
        let bad = |what: String| Error::InvalidInput(format!("{}: {what}", f.name()));
        let k = f.f32("keypoints")?;
        let d = f.f32("descriptors")?;
        let s = f.f32("image_size")?;
        if k.shape.len() != 2 || k.shape[1] != 2 {
            return Err(bad(format!("keypoints must be [N, 2], are {:?}", k.shape)));
        }
        if d.shape.len() != 2 || d.shape[0] != k.shape[0] {
            return Err(bad(format!(
                "descriptors must be [{}, D], are {:?}",
                k.shape[0], d.shape
            )));
        }
        if s.data.len() != 2 {
            return Err(bad(format!("image_size must be [2], is {:?}", s.shape)));
        }
        let n = k.shape[0];
        let scores = if f.contains("scores") {
            let s = f.f32("scores")?;
            if s.data.len() != n {
                return Err(bad(format!("{n} keypoints but scores is {:?}", s.shape)));
            }
            s.data
        } else {
            vec![0.0; n]
        };
        let scale_orientation = if f.contains("scale_orientation") {
            let so = f.f32("scale_orientation")?;
            if so.shape != [n, 2] {
                return Err(bad(format!(
                    "{n} keypoints but scale_orientation is {:?}",
                    so.shape
                )));
            }
            Some(so.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
        } else {
            None
        };
        let [w, h] = [s.data[0], s.data[1]];
        if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0) {
            return Err(bad(format!("image_size {w} × {h} is not a pixel size")));
        }
        Ok(Self {
            keypoints: k.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            scores,
            descriptor_dim: d.shape[1],
            descriptors: d.data,
            image_size: [w as u32, h as u32],
            scale_orientation,
        })
    }
}

/// Local features of one image in GPU buffers on the matcher's device: an extractor's output
/// kept there ([`crate::Extractor::extract_gpu`]), or buffers of the caller's own (a
/// `wgpu::Buffer` is a shared handle: clone it in). `count` rows of each buffer are valid;
/// [`crate::Matcher::match_gpu_features`] needs them `COPY_SRC`. The extractors' buffers are
/// `STORAGE | COPY_SRC | COPY_DST` and their own (a later extraction does not overwrite them),
/// so a render pass can bind the keypoints as a read-only storage buffer and draw from them.
#[derive(Clone, Debug)]
pub struct GpuFeatures {
    /// `[count, pos_dims]` f32: (x, y) pixels, plus (scale, orientation) for 4-D models.
    pub keypoints: wgpu::Buffer,
    /// `[count, descriptor_dim]` f32 descriptors.
    pub descriptors: wgpu::Buffer,
    /// `[count]` f32 detection scores (DISK: the heatmap logits), where there are any.
    pub scores: Option<wgpu::Buffer>,
    /// D.
    pub descriptor_dim: usize,
    /// Number of keypoints.
    pub count: usize,
    /// Image size (width, height) in pixels.
    pub image_size: [f32; 2],
}

impl GpuFeatures {
    /// [`GpuFeatures::download`] without blocking the thread: one submission copies the
    /// three buffers, the future waits for it.
    pub async fn download_async(&self, gpu: &GpuContext) -> Result<ImageFeatures> {
        let rb = self.copy_out(gpu);
        let mut parts = Vec::with_capacity(3);
        for r in &rb {
            parts.push(r.wait_async::<f32>(gpu).await?);
        }
        Ok(self.assemble(parts))
    }

    /// Copies (x, y) keypoints, descriptors and scores (zeros without) to the CPU, in one
    /// submission.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn download(&self, gpu: &GpuContext) -> Result<ImageFeatures> {
        let rb = self.copy_out(gpu);
        let parts = rb
            .iter()
            .map(|r| r.wait::<f32>(gpu))
            .collect::<Result<Vec<_>>>()?;
        Ok(self.assemble(parts))
    }

    /// Submits the copies of keypoints, descriptors and scores into staging buffers.
    fn copy_out(&self, gpu: &GpuContext) -> [Readback; 3] {
        let n = self.count as u64;
        let lens = [2 * n * 4, n * self.descriptor_dim as u64 * 4, n * 4];
        let rb = [
            Readback::new(gpu, "features.keypoints", lens[0]),
            Readback::new(gpu, "features.descriptors", lens[1]),
            Readback::new(gpu, "features.scores", lens[2]),
        ];
        let mut enc = gpu
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("features download"),
            });
        if n > 0 {
            enc.copy_buffer_to_buffer(&self.keypoints, 0, rb[0].staging(), 0, lens[0]);
            enc.copy_buffer_to_buffer(&self.descriptors, 0, rb[1].staging(), 0, lens[1]);
            if let Some(s) = &self.scores {
                enc.copy_buffer_to_buffer(s, 0, rb[2].staging(), 0, lens[2]);
            }
        }
        gpu.queue().submit([enc.finish()]);
        rb
    }

    /// The features from the staging buffers' contents.
    fn assemble(&self, parts: Vec<Vec<f32>>) -> ImageFeatures {
        let n = self.count;
        let dim = self.descriptor_dim;
        let scores = match &self.scores {
            Some(_) => parts[2][..n].to_vec(),
            None => vec![0.0; n],
        };
        ImageFeatures {
            keypoints: parts[0][..2 * n]
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect(),
            scores,
            descriptors: parts[1][..n * dim].to_vec(),
            descriptor_dim: dim,
            image_size: self.image_size.map(|v| v as u32),
            scale_orientation: None,
        }
    }
}
