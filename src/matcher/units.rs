//! The units every kernel set shares: the input encoding, the token confidence (eq. 9) and
//! matchability (eq. 7), the pruning's compaction (eq. 13) and the match filter. Each holds
//! its weights and records its kernels; the attention layers and the assignment's
//! similarity are the engines' (`super::engine`).

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use crate::error::Result;
use crate::gpu::{GpuContext, Recorder};
use crate::matcher::buffers::ImageBuffers;
use crate::matcher::kernels::compact::{Compact, CompactBuffers};
use crate::matcher::kernels::confidence::pack_weights;
use crate::matcher::kernels::filter::{Filter, FilterSide};
use crate::matcher::kernels::linear::{Linear, LinearKernel};
use crate::matcher::kernels::match_list::MatchList;
use crate::matcher::kernels::pairs::Pairs;
use crate::matcher::kernels::rotary::{Encode, Rotary};
use crate::matcher::kernels::MatView;
use crate::tensors::Tensor;
use crate::weights::{AssignmentWeights, FfnWeights, Variant, Weights, DIM};

const D: u32 = DIM as u32;

/// A linear layer from its `(weight, bias)` pair.
pub(crate) fn linear(gpu: &GpuContext, label: &str, w: &(Tensor, Tensor)) -> Result<Linear> {
    Linear::new(gpu, label, &w.0, Some(&w.1), 1.0)
}

/// The assignment head's projection of `layer`, m = final_proj(x) / 256^¼ (eq. 6): the power
/// of two folds exactly into the weights.
pub(crate) fn final_proj(gpu: &GpuContext, layer: usize, w: &AssignmentWeights) -> Result<Linear> {
    let scale = 1.0 / (DIM as f32).powf(0.25);
    let (weight, bias) = &w.final_proj;
    let label = format!("log_assignment.{layer}.final_proj");
    Linear::new(gpu, &label, weight, Some(bias), scale)
}

/// The update MLP's LayerNorm γ and β.
pub(crate) struct Norm {
    pub gamma: wgpu::Buffer,
    pub beta: wgpu::Buffer,
}

impl Norm {
    pub fn new(gpu: &GpuContext, label: &str, w: &FfnWeights) -> Result<Self> {
        Ok(Self {
            gamma: gpu.upload(&format!("{label}.ffn.1.weight"), &w.norm.0.data)?,
            beta: gpu.upload(&format!("{label}.ffn.1.bias"), &w.norm.1.data)?,
        })
    }
}

/// The kernels of the shared units (compiled once per device: the pipeline cache hands the
/// engines the same ones).
pub(crate) struct Shared {
    pub linear: LinearKernel,
    pub rotary: Rotary,
    pub compact: Compact,
    pub filter: Filter,
    pub match_list: MatchList,
}

impl Shared {
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            linear: LinearKernel::new(gpu)?,
            rotary: Rotary::new(gpu)?,
            compact: Compact::new(gpu)?,
            filter: Filter::new(gpu)?,
            match_list: MatchList::new(gpu)?,
        })
    }

    /// Records the compaction of an image's `n` live points into its spare buffers
    /// (pruning), or (`prune` false) their move there whole, so that a layer recorded ahead
    /// leaves the states of the layer before it intact; then the spare set is live.
    pub fn record_move(&self, rec: &mut Recorder, img: &mut ImageBuffers, n: u32, prune: bool) {
        rec.stage("compaction");
        let b = compaction(img);
        if prune {
            self.compact.record(rec, n, &b);
        } else {
            self.compact.carry(rec, n, &b);
        }
        img.flip();
    }

    /// Moves both sides of a batch (`rows` rows each) to the rows of the next layer, each pair
    /// as `pairs` says (pruned, whole, or dropped); then the spare sets are live.
    pub fn record_moves(
        &self,
        rec: &mut Recorder,
        img: &mut [ImageBuffers; 2],
        rows: [u32; 2],
        pairs: &Pairs,
    ) {
        rec.stage("compaction");
        for (i, img) in img.iter_mut().enumerate() {
            self.compact
                .record_pairs(rec, (rows[i], i as u32), pairs, &compaction(img));
            img.flip();
        }
    }

    /// Mutual check and threshold in each pair of `pairs`, scattered to original indices
    /// (after the head).
    pub fn record_filter(
        &self,
        rec: &mut Recorder,
        img: &[ImageBuffers; 2],
        pairs: &Pairs,
        threshold: f32,
    ) {
        let [a, b] = img;
        for side in 0..2 {
            let (me, other) = if side == 0 { (a, b) } else { (b, a) };
            let s = FilterSide {
                pairs: *pairs,
                arg_self: &me.arg,
                arg_other: &other.arg,
                ind: (me.live().2, other.live().2),
                out: (&me.matches, &me.scores),
            };
            self.filter.record(rec, side, &s, &a.best, threshold);
        }
    }
}

/// An image's compaction: from its live buffers into its spare ones.
fn compaction(img: &ImageBuffers) -> CompactBuffers<'_> {
    CompactBuffers {
        keep: &img.keep,
        pos: &img.pos,
        from: img.live(),
        to: img.spare(),
        prune: &img.prune,
    }
}

/// The inputs as the layers take them: the descriptors (projected to 256 for models with
/// other widths) and the keypoints' rotary encodings (eq. 4).
pub(crate) struct InputEncoding {
    input_proj: Option<Linear>,
    posenc: wgpu::Buffer,
    variant: Variant,
}

impl InputEncoding {
    pub fn new(gpu: &GpuContext, weights: &Weights) -> Result<Self> {
        Ok(Self {
            input_proj: match &weights.input_proj {
                Some(w) => Some(linear(gpu, "input_proj", w)?),
                None => None,
            },
            posenc: gpu.upload("posenc.Wr", &weights.posenc.data)?,
            variant: weights.variant,
        })
    }

    /// Records one side's states and encodings from the keypoints and descriptors of its
    /// `rows` rows: `images` are where each image starts, its points and its size in pixels
    /// (one image alone: row 0 and `rows` points).
    pub fn record(
        &self,
        k: &Shared,
        rec: &mut Recorder,
        (img, rows): (&ImageBuffers, u32),
        images: &[EncodedImage],
    ) {
        let (x, enc, _) = img.live();
        match &self.input_proj {
            Some(p) => {
                let d = self.variant.input_dim as u32;
                let (desc, x) = (MatView::full(&img.desc, d), MatView::full(x, D));
                p.record(&k.linear, rec, desc, x, rows, false)
            }
            None => rec.copy(&img.desc, 0, x, 0, rows as u64 * DIM as u64 * 4),
        }
        for e in images {
            let p = Encode {
                kpts: &img.kpts,
                wr: &self.posenc,
                enc,
                pos_dims: self.variant.pos_dims as u32,
                first: e.first,
            };
            k.rotary.encode(rec, &p, e.n, e.size);
        }
    }
}

/// An image of a side whose keypoints [`InputEncoding::record`] encodes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EncodedImage {
    /// Its first row.
    pub first: u32,
    /// Its points.
    pub n: u32,
    /// Its size in pixels (W, H).
    pub size: [f32; 2],
}

/// One layer's token confidence classifier (eq. 9) and the matchability of its assignment
/// head (eq. 7), for the exit and pruning rules and for the head.
pub(crate) struct LayerHead {
    matchability: Linear,
    /// Confidence and matchability weights packed for the confidence kernel; absent after
    /// the last layer, which never exits or prunes.
    pub confidence: Option<wgpu::Buffer>,
}

impl LayerHead {
    pub fn new(gpu: &GpuContext, layer: usize, weights: &Weights) -> Result<Self> {
        let m = &weights.assignment[layer];
        let label = format!("log_assignment.{layer}.matchability");
        let confidence = if layer + 1 < weights.variant.n_layers {
            // `None` only for a checkpoint whose last confidence is absent: the matchability
            // alone then serves the pruning rule.
            let zeros = (
                Tensor::new(vec![1, DIM], vec![0.0; DIM]),
                Tensor::new(vec![1], vec![0.0]),
            );
            let c = weights.confidence.get(layer).unwrap_or(&zeros);
            let packed = pack_weights(
                &c.0.data,
                &m.matchability.0.data,
                [c.1.data[0], m.matchability.1.data[0]],
            );
            let name = format!("token_confidence.{layer}+{label}");
            Some(gpu.upload(&name, &packed)?)
        } else {
            None
        };
        Ok(Self {
            matchability: linear(gpu, &label, &m.matchability)?,
            confidence,
        })
    }

    /// Records the matchability logits z of both images' live points (eq. 7).
    pub fn record_matchability(
        &self,
        k: &Shared,
        rec: &mut Recorder,
        img: &[ImageBuffers; 2],
        n: [u32; 2],
    ) {
        for i in 0..2 {
            let x = MatView::full(img[i].live().0, D);
            let z = MatView::full(&img[i].logits, 1);
            self.matchability.record(&k.linear, rec, x, z, n[i], false);
        }
    }
}
