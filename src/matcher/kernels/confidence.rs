//! `shaders/matcher/confidence.wgsl`: token confidence, matchability, the keep mask and the counts
//! the host reads back.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Bind, Counts, Grid, GridRule, Recorder};

use super::pairs::Pairs;

/// Mirrors `Params` in `shaders/matcher/confidence.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Thresholds {
    /// Points of this image.
    pub n: u32,
    /// 1: low-confidence points are kept (early exit on), as `get_pruning_mask`.
    pub use_confidence: u32,
    /// λ_ℓ.
    pub lambda: f32,
    /// Points are kept when σ(matchability) > this (1 − width_confidence).
    pub keep_above: f32,
    /// Which image's [`ImageCounts`] to add to.
    pub image: u32,
    /// [`ConfidenceLive::record_live`]: the slot of the live counts.
    pub slot: u32,
    /// Padding.
    pub _pad: [u32; 2],
}

/// One image's counts of a layer (`ImageCounts` in `shaders/matcher/confidence.wgsl`); a
/// batch has one per pair and image, pair p's image i at entry 2·p + i.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct ImageCounts {
    /// Points whose confidence is below λ_ℓ (the exit test counts them).
    pub unconfident: u32,
    /// Points the pruning keeps.
    pub kept: u32,
}

/// What the host reads back after each layer: both images' counts.
pub type LayerCounts = [ImageCounts; 2];

/// Buffers of one image for the confidence kernel.
pub struct ConfidenceBuffers<'a> {
    /// States `[n, 256]`.
    pub x: &'a wgpu::Buffer,
    /// Classifier weights as [`pack_weights`] lays them out.
    pub weights: &'a wgpu::Buffer,
    /// Outputs: confidence, matchability (both σ), keep mask.
    pub out: (&'a wgpu::Buffer, &'a wgpu::Buffer, &'a wgpu::Buffer),
    /// The layer's [`LayerCounts`], added to atomically.
    pub counts: &'a wgpu::Buffer,
}

/// The classifier weights as the kernel reads them: `[w_c | w_m | b_c, b_m, 0, 0]`.
pub fn pack_weights(w_conf: &[f32], w_match: &[f32], biases: [f32; 2]) -> Vec<f32> {
    assert!(
        w_conf.len() == 256 && w_match.len() == 256,
        "256-wide classifiers"
    );
    [w_conf, w_match, &[biases[0], biases[1], 0.0, 0.0]].concat()
}

impl<'a> ConfidenceBuffers<'a> {
    fn binds(&self) -> [Bind<'a>; 6] {
        [
            read("x", self.x),
            read("weights", self.weights),
            write("conf", self.out.0),
            write("matchability", self.out.1),
            write("keep", self.out.2),
            write("counts", self.counts),
        ]
    }
}

kernels! {
    /// The confidence kernel over points the host counts (the per-point set).
    pub struct Confidence from "matcher/confidence" with Thresholds {
        kernel: "main",
    }
}

kernels! {
    /// The confidence kernel over the live points counted on the GPU (the tiled set).
    pub struct ConfidenceLive from "matcher/confidence" with Thresholds {
        live: "main_live",
    }
}

impl Confidence {
    /// Records one image.
    pub fn record(&self, rec: &mut Recorder, t: &Thresholds, b: &ConfidenceBuffers) {
        let binds = b.binds();
        rec.dispatch(&self.kernel, t, &binds, self.kernel.groups([t.n, 1, 1]));
    }
}

impl ConfidenceLive {
    /// The grid of [`Self::record_live`] for `image`.
    pub const fn grid(image: u32) -> GridRule {
        GridRule::of(image, [0, 1, 1], 0, 64)
    }

    /// [`Confidence::record`] over the live points of `t.image` in `live`, in every pair of
    /// `pairs`, each counted on its own (`t.n` and `t.slot` are not read: the slot is
    /// `live`'s).
    pub fn record_live(
        &self,
        rec: &mut Recorder,
        t: &Thresholds,
        b: &ConfidenceBuffers,
        (live, pairs): (&Counts, &Pairs),
    ) {
        let mut binds = b.binds().to_vec();
        binds.push(read("live", live.buffer));
        binds.push(read("pairs", pairs.buffer));
        let t = Thresholds {
            slot: live.slot,
            ..*t
        };
        let grid = if pairs.alone {
            live.grid(Self::grid(t.image))
        } else {
            let most = pairs.most[t.image as usize];
            Grid::Groups(self.live.groups([most, 1, pairs.count]))
        };
        rec.dispatch_on(&self.live, &t, &binds, grid);
    }
}
