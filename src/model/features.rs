//! What goes into and comes out of the matcher.

use crate::error::{Error, Result};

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

/// Local features of one image already on the GPU (from an extractor on the same device).
#[derive(Clone, Copy, Debug)]
pub struct GpuFeatures<'a> {
    /// `[count, pos_dims]` f32: (x, y) pixels, plus (scale, orientation) for 4-D models.
    pub keypoints: &'a wgpu::Buffer,
    /// `[count, D]` f32 descriptors.
    pub descriptors: &'a wgpu::Buffer,
    /// Number of points.
    pub count: usize,
    /// Image size (width, height) in pixels.
    pub image_size: [f32; 2],
}

/// The matcher's result, over the original point indices (batch size 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Matches {
    /// Matched pairs (i in image 0, j in image 1), by increasing i.
    pub matches: Vec<[u32; 2]>,
    /// Score of each pair (exp of its log-assignment).
    pub scores: Vec<f32>,
    /// For each point of image 0, its match in image 1 or −1 (official `matches0`).
    pub matches0: Vec<i32>,
    /// For each point of image 1, its match in image 0 or −1 (official `matches1`).
    pub matches1: Vec<i32>,
    /// Official `matching_scores0`: exp(max_j P_ij) for mutual nearest neighbours (also below
    /// the threshold), else 0.
    pub scores0: Vec<f32>,
    /// Official `matching_scores1`.
    pub scores1: Vec<f32>,
    /// Number of layers run (official `stop`): the assignment head of layer `stop_layer − 1`
    /// produced the matches.
    pub stop_layer: usize,
    /// For each point of image 0, the number of layers it took part in before it was pruned
    /// (official `prune0`; all `n_layers` when pruning is off, as official).
    pub prune0: Vec<u32>,
    /// Same for image 1 (official `prune1`).
    pub prune1: Vec<u32>,
}

impl Matches {
    /// The result for inputs with no points on one side.
    pub(crate) fn empty(m: usize, n: usize) -> Self {
        Self {
            matches: Vec::new(),
            scores: Vec::new(),
            matches0: vec![-1; m],
            matches1: vec![-1; n],
            scores0: vec![0.0; m],
            scores1: vec![0.0; n],
            stop_layer: 0,
            prune0: vec![0; m],
            prune1: vec![0; n],
        }
    }

    /// Fills `matches` and `scores` from `matches0`/`scores0`.
    pub(crate) fn collect_pairs(&mut self) {
        self.matches.clear();
        self.scores.clear();
        for (i, &j) in self.matches0.iter().enumerate() {
            if j >= 0 {
                self.matches.push([i as u32, j as u32]);
                self.scores.push(self.scores0[i]);
            }
        }
    }
}

/// Intermediate tensors of a forward pass, for debugging and parity tests.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// States after `input_proj`, per image `[n, 256]`.
    pub input: [Vec<f32>; 2],
    /// Positional encodings per image `[n, 32, 2]` as (cos, sin) per frequency.
    pub encoding: [Vec<f32>; 2],
    /// One entry per layer run.
    pub layers: Vec<LayerTrace>,
    /// The final `[M'+1, N'+1]` log-assignment over the surviving points, when asked for.
    pub log_assignment: Option<Vec<f32>>,
}

/// What one layer left behind.
#[derive(Clone, Debug, Default)]
pub struct LayerTrace {
    /// Live states `[n', 256]` of each image after the layer.
    pub states: [Vec<f32>; 2],
    /// Original index of each live point.
    pub index: [Vec<u32>; 2],
    /// Token confidence σ(·) of each live point (empty after the last layer).
    pub confidence: [Vec<f32>; 2],
    /// σ(matchability) of each live point (empty after the last layer).
    pub matchability: [Vec<f32>; 2],
}

/// Features of one image read from a safetensors file holding `keypoints` (f32 `[N, 2]`,
/// pixels x, y), `descriptors` (f32 `[N, D]`) and `image_size` (f32 `[2]`, width, height).
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureSet {
    /// Keypoints in pixels.
    pub keypoints: Vec<[f32; 2]>,
    /// Descriptors, row-major `[N, D]`.
    pub descriptors: Vec<f32>,
    /// D.
    pub descriptor_dim: usize,
    /// (width, height).
    pub image_size: [f32; 2],
}

impl FeatureSet {
    /// Reads a feature file.
    pub fn open(path: impl AsRef<std::path::Path>) -> Result<Self> {
        Self::from_tensors(&crate::TensorFile::open(path)?)
    }

    /// Checks and extracts the three tensors.
    pub fn from_tensors(f: &crate::TensorFile) -> Result<Self> {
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
        Ok(Self {
            keypoints: k.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            descriptor_dim: d.shape[1],
            descriptors: d.data,
            image_size: [s.data[0], s.data[1]],
        })
    }

    /// A view for the matcher.
    pub fn features(&self) -> Features<'_> {
        Features::new(&self.keypoints, &self.descriptors, self.image_size)
    }
}
