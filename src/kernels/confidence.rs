//! `shaders/confidence.wgsl`: token confidence, matchability, the keep mask and the counts
//! the host reads back.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

/// Mirrors `Params` in `shaders/confidence.wgsl`.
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
    /// Padding.
    pub _pad: [u32; 3],
}

/// One image's counts of a layer (`ImageCounts` in `shaders/confidence.wgsl`).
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
    /// Classifier weights: confidence `[256]`, matchability `[256]`, biases `[2]`.
    pub weights: (&'a wgpu::Buffer, &'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Outputs: confidence, matchability (both σ), keep mask.
    pub out: (&'a wgpu::Buffer, &'a wgpu::Buffer, &'a wgpu::Buffer),
    /// The layer's [`LayerCounts`], added to atomically.
    pub counts: &'a wgpu::Buffer,
}

kernels! {
    /// The confidence kernel.
    pub struct Confidence from "confidence" with Thresholds {
        kernel: "main",
    }
}

impl Confidence {
    /// Records one image.
    pub fn record(&self, rec: &mut Recorder, t: &Thresholds, b: &ConfidenceBuffers) {
        let binds = [
            read("x", b.x),
            read("w_conf", b.weights.0),
            read("w_match", b.weights.1),
            read("biases", b.weights.2),
            write("conf", b.out.0),
            write("matchability", b.out.1),
            write("keep", b.out.2),
            write("counts", b.counts),
        ];
        rec.dispatch(&self.kernel, t, &binds, self.kernel.groups([t.n, 1, 1]));
    }
}
