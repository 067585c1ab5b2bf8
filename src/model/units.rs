//! The paper's units on the GPU: each holds its weights and records its kernels.

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use crate::error::Result;
use crate::gpu::{GpuContext, Recorder};
use crate::kernels::assignment::{Assignment, AssignmentBuffers, AssignmentChunk};
use crate::kernels::compact::{Compact, CompactBuffers};
use crate::kernels::confidence::{Confidence, ConfidenceBuffers, Thresholds};
use crate::kernels::cross_attention::{CrossAttention, CrossChunk};
use crate::kernels::filter::{Filter, FilterSide};
use crate::kernels::linear::{Linear, LinearKernel, Product};
use crate::kernels::mlp::LayerNormGelu;
use crate::kernels::rotary::Rotary;
use crate::kernels::self_attention::SelfAttention;
use crate::kernels::MatView;
use crate::tensors::Tensor;
use crate::weights::{
    AssignmentWeights, CrossWeights, FfnWeights, SelfWeights, DIM, HEADS, HEAD_DIM,
};

use super::workspace::{ImageBuffers, Workspace};

const D: u32 = DIM as u32;

/// Every kernel the model uses, compiled once per matcher (and cached per device).
pub(crate) struct Kernels {
    pub linear: LinearKernel,
    pub rotary: Rotary,
    pub self_attention: SelfAttention,
    pub cross_attention: CrossAttention,
    pub layernorm_gelu: LayerNormGelu,
    pub assignment: Assignment,
    pub filter: Filter,
    pub confidence: Confidence,
    pub compact: Compact,
}

impl Kernels {
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            linear: LinearKernel::new(gpu)?,
            rotary: Rotary::new(gpu)?,
            self_attention: SelfAttention::new(gpu)?,
            cross_attention: CrossAttention::new(gpu)?,
            layernorm_gelu: LayerNormGelu::new(gpu)?,
            assignment: Assignment::new(gpu)?,
            filter: Filter::new(gpu)?,
            confidence: Confidence::new(gpu)?,
            compact: Compact::new(gpu)?,
        })
    }
}

/// A kernel whose loops grow with the points of a call, and the iterations its worst
/// invocation takes (what a driver's loop budget must cover).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct LoopDemand {
    pub kernel: &'static str,
    pub what: String,
    pub iterations: u64,
}

/// The loop demands of a forward over `n` points per image, with self-attention `tiles`.
/// The column passes loop over a similarity chunk's rows, which [`chunk_row_cap`] bounds.
pub(crate) fn loop_demands(tiles: (u32, u32), n: [u32; 2]) -> Vec<LoopDemand> {
    let demand = |kernel, what: String, iterations| LoopDemand {
        kernel,
        what,
        iterations,
    };
    let mut v = Vec::new();
    for (i, &count) in n.iter().enumerate() {
        v.push(demand(
            "self_attention",
            format!("{count} points of image {i}"),
            crate::kernels::self_attention::loop_iterations(tiles.0, tiles.1, count),
        ));
        v.push(demand(
            "compact.scan",
            format!("pruning {count} points of image {i}"),
            Compact::scan_loop_iterations(count),
        ));
    }
    let cols = format!("rows of {} columns (image 1's points)", n[1]);
    v.push(demand(
        "cross_attention.rows",
        cols.clone(),
        CrossAttention::rows_loop_iterations(n[1]),
    ));
    v.push(demand(
        "assignment.row_lse_pass",
        cols,
        Assignment::row_loop_iterations(n[1]),
    ));
    v
}

/// The most rows a similarity chunk may have so that the column passes stay within a loop
/// budget (`u32::MAX` without one).
pub(crate) fn chunk_row_cap(budget: Option<u32>) -> u32 {
    let Some(b) = budget else { return u32::MAX };
    let fits = |f: fn(u32) -> u64| {
        let (mut lo, mut hi) = (1u32, b);
        while lo < hi {
            let mid = lo + (hi - lo).div_ceil(2);
            if f(mid) <= b as u64 {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        lo
    };
    fits(CrossAttention::cols_loop_iterations).min(fits(Assignment::col_loop_iterations))
}

fn linear(gpu: &GpuContext, label: &str, w: &(Tensor, Tensor)) -> Result<Linear> {
    Linear::new(gpu, label, &w.0, Some(&w.1), 1.0)
}

/// The update MLP of eq. 1: x += Linear(LayerNorm→GELU(Linear([x | m]))).
pub(crate) struct Ffn {
    /// The first layer split by input columns: x-half (with bias) and message half.
    fc0_x: Linear,
    fc0_m: Linear,
    gamma: wgpu::Buffer,
    beta: wgpu::Buffer,
    fc1: Linear,
}

impl Ffn {
    fn new(gpu: &GpuContext, label: &str, w: &FfnWeights) -> Result<Self> {
        Ok(Self {
            fc0_x: Linear::from_columns(
                gpu,
                &format!("{label}.ffn.0.x"),
                &w.fc0.0,
                0,
                DIM,
                Some(&w.fc0.1),
                1.0,
            )?,
            fc0_m: Linear::from_columns(
                gpu,
                &format!("{label}.ffn.0.m"),
                &w.fc0.0,
                DIM,
                DIM,
                None,
                1.0,
            )?,
            gamma: gpu.upload(&format!("{label}.ffn.1.weight"), &w.norm.0.data)?,
            beta: gpu.upload(&format!("{label}.ffn.1.bias"), &w.norm.1.data)?,
            fc1: linear(gpu, &format!("{label}.ffn.3"), &w.fc1)?,
        })
    }

    fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        x: &wgpu::Buffer,
        msg: &wgpu::Buffer,
        hidden: &wgpu::Buffer,
        n: u32,
    ) {
        rec.stage("ffn");
        let h = MatView::full(hidden, 2 * D);
        self.fc0_x
            .record(&k.linear, rec, MatView::full(x, D), h, n, false);
        self.fc0_m
            .record(&k.linear, rec, MatView::full(msg, D), h, n, true);
        k.layernorm_gelu
            .record(rec, &self.gamma, &self.beta, hidden, n);
        self.fc1
            .record(&k.linear, rec, h, MatView::full(x, D), n, true);
    }
}

/// Self-attention unit (eq. 2-3): rotary attention within each image.
pub(crate) struct SelfAttentionUnit {
    wqkv: Linear,
    out_proj: Linear,
    ffn: Ffn,
}

impl SelfAttentionUnit {
    pub fn new(gpu: &GpuContext, layer: usize, w: &SelfWeights) -> Result<Self> {
        let l = format!("self_attn.{layer}");
        Ok(Self {
            wqkv: linear(gpu, &format!("{l}.Wqkv"), &w.wqkv)?,
            out_proj: linear(gpu, &format!("{l}.out_proj"), &w.out_proj)?,
            ffn: Ffn::new(gpu, &l, &w.ffn)?,
        })
    }

    /// Updates one image's live states in place.
    pub fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        img: &ImageBuffers,
        n: u32,
    ) {
        let s = &ws.scratch;
        let (x, enc, _) = img.live();
        rec.stage("projections");
        self.wqkv.record(
            &k.linear,
            rec,
            MatView::full(x, D),
            MatView::full(&s.qkv, 3 * D),
            n,
            false,
        );
        rec.stage("self_attention");
        k.rotary.split(rec, &s.qkv, enc, &s.q, &s.k, &s.v, n);
        k.self_attention.record(rec, &s.q, &s.k, &s.v, &s.attn, n);
        rec.stage("projections");
        self.out_proj.record(
            &k.linear,
            rec,
            MatView::full(&s.attn, D),
            MatView::full(&s.msg, D),
            n,
            false,
        );
        self.ffn.record(k, rec, x, &s.msg, &s.hidden, n);
    }
}

/// Bidirectional cross-attention unit (eq. 5): one similarity, softmax along both axes.
pub(crate) struct CrossAttentionUnit {
    to_qk: Linear,
    to_v: Linear,
    to_out: Linear,
    ffn: Ffn,
}

impl CrossAttentionUnit {
    pub fn new(gpu: &GpuContext, layer: usize, w: &CrossWeights) -> Result<Self> {
        let l = format!("cross_attn.{layer}");
        Ok(Self {
            to_qk: linear(gpu, &format!("{l}.to_qk"), &w.to_qk)?,
            to_v: linear(gpu, &format!("{l}.to_v"), &w.to_v)?,
            to_out: linear(gpu, &format!("{l}.to_out"), &w.to_out)?,
            ffn: Ffn::new(gpu, &l, &w.ffn)?,
        })
    }

    /// Updates both images' live states.
    pub fn record(&self, k: &Kernels, rec: &mut Recorder, ws: &Workspace, n: [u32; 2]) {
        let s = &ws.scratch;
        rec.stage("projections");
        for (img, &count) in ws.img.iter().zip(&n) {
            let x = MatView::full(img.live().0, D);
            self.to_qk
                .record(&k.linear, rec, x, MatView::full(&img.qk, D), count, false);
            self.to_v
                .record(&k.linear, rec, x, MatView::full(&img.v, D), count, false);
        }
        let [a, b] = &ws.img;
        rec.stage("cross_attention");
        let rows = ws.chunk_rows(HEADS as u64, n[1]);
        let hd = HEAD_DIM as u32;
        for i0 in (0..n[0]).step_by(rows as usize) {
            let r = rows.min(n[0] - i0);
            let c = CrossChunk {
                rows: r,
                n: n[1],
                i0,
                first: (i0 == 0) as u32,
                last: (i0 + r == n[0]) as u32,
                _pad: [0; 3],
            };
            // S[h] = (qk0 qk1ᵀ)/8 for this chunk's rows, per head.
            k.linear.record(
                rec,
                &Product {
                    x: MatView::window(&a.qk, D, i0 * D, hd),
                    w: MatView::window(&b.qk, D, 0, hd),
                    y: MatView::window(&s.sim, n[1], 0, n[1]),
                    rows: r,
                    out: n[1],
                    heads: HEADS as u32,
                    shift: (hd, hd, r * n[1]),
                    scale: 1.0 / (HEAD_DIM as f32).sqrt(),
                    bias: None,
                    accumulate: false,
                },
            );
            k.cross_attention.rows(rec, &c, &s.sim, &b.v, &a.cmsg);
            k.cross_attention
                .cols(rec, &c, &s.sim, &a.v, &b.cmsg, &s.col_stats, &s.col_acc);
        }
        for (img, &count) in ws.img.iter().zip(&n) {
            rec.stage("projections");
            self.to_out.record(
                &k.linear,
                rec,
                MatView::full(&img.cmsg, D),
                MatView::full(&s.msg, D),
                count,
                false,
            );
            self.ffn
                .record(k, rec, img.live().0, &s.msg, &s.hidden, count);
        }
    }
}

/// Assignment head (eq. 6-8) and match filter of one layer.
pub(crate) struct AssignmentHead {
    final_proj: Linear,
    matchability: Linear,
}

impl AssignmentHead {
    pub fn new(gpu: &GpuContext, layer: usize, w: &AssignmentWeights) -> Result<Self> {
        let l = format!("log_assignment.{layer}");
        // m = final_proj(x) / 256^¼: the power of two folds exactly into the weights.
        let scale = 1.0 / (DIM as f32).powf(0.25);
        Ok(Self {
            final_proj: Linear::new(
                gpu,
                &format!("{l}.final_proj"),
                &w.final_proj.0,
                Some(&w.final_proj.1),
                scale,
            )?,
            matchability: linear(gpu, &format!("{l}.matchability"), &w.matchability)?,
        })
    }

    /// Row/column statistics and argmaxes of P over the live points; with `scores`, also
    /// writes the full log-assignment (the caller checked that one chunk holds S).
    pub fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        n: [u32; 2],
        scores: Option<&wgpu::Buffer>,
    ) {
        for (img, &count) in ws.img.iter().zip(&n) {
            let x = MatView::full(img.live().0, D);
            self.final_proj.record(
                &k.linear,
                rec,
                x,
                MatView::full(&img.mproj, D),
                count,
                false,
            );
            self.matchability.record(
                &k.linear,
                rec,
                x,
                MatView::full(&img.logits, 1),
                count,
                false,
            );
        }
        let [a, b] = &ws.img;
        let bufs = AssignmentBuffers {
            sim: &ws.scratch.sim,
            z: [&a.logits, &b.logits],
            row_lse: &a.lse,
            col_lse: &b.lse,
            col_sum: &b.sum,
            row_best: (&a.best, &a.arg),
            col_best: (&b.best, &b.arg),
        };
        let rows = ws.chunk_rows(1, n[1]);
        let chunks: Vec<AssignmentChunk> = (0..n[0])
            .step_by(rows as usize)
            .map(|i0| {
                let r = rows.min(n[0] - i0);
                AssignmentChunk {
                    rows: r,
                    n: n[1],
                    i0,
                    m: n[0],
                    first: (i0 == 0) as u32,
                    last: (i0 + r == n[0]) as u32,
                    _pad: [0; 2],
                }
            })
            .collect();
        let sim = |rec: &mut Recorder, c: &AssignmentChunk| {
            k.linear.record(
                rec,
                &Product {
                    x: MatView::window(&a.mproj, D, c.i0 * D, D),
                    w: MatView::full(&b.mproj, D),
                    y: MatView::full(&ws.scratch.sim, n[1]),
                    rows: c.rows,
                    out: n[1],
                    heads: 1,
                    shift: (0, 0, 0),
                    scale: 1.0,
                    bias: None,
                    accumulate: false,
                },
            )
        };
        for c in &chunks {
            sim(rec, c);
            k.assignment.lse(rec, c, &bufs);
        }
        for c in &chunks {
            // With one chunk, S is still in place from pass 1.
            if chunks.len() > 1 {
                sim(rec, c);
            }
            k.assignment.best(rec, c, &bufs);
            if let Some(out) = scores {
                k.assignment.scores(rec, c, &bufs, out);
            }
        }
    }

    /// Mutual check and threshold, scattered to original indices (after [`Self::record`]).
    pub fn filter(k: &Kernels, rec: &mut Recorder, ws: &Workspace, n: [u32; 2], threshold: f32) {
        let [a, b] = &ws.img;
        for side in 0..2 {
            let (me, other) = if side == 0 { (a, b) } else { (b, a) };
            let s = FilterSide {
                n: n[side],
                arg_self: &me.arg,
                arg_other: &other.arg,
                ind: (me.live().2, other.live().2),
                out: (&me.matches, &me.scores),
            };
            k.filter.record(rec, side, &s, &a.best, threshold);
        }
    }
}

/// Token confidence classifier of one layer (eq. 9), with the layer's matchability for the
/// pruning rule (eq. 13).
pub(crate) struct TokenConfidence {
    w_conf: wgpu::Buffer,
    w_match: wgpu::Buffer,
    biases: wgpu::Buffer,
}

impl TokenConfidence {
    /// `conf` is `None` after the last layer's head only if the caller asks for the
    /// matchability alone (pruning without early exit).
    pub fn new(
        gpu: &GpuContext,
        layer: usize,
        conf: Option<&(Tensor, Tensor)>,
        m: &AssignmentWeights,
    ) -> Result<Self> {
        let zeros = (
            Tensor::new(vec![1, DIM], vec![0.0; DIM]),
            Tensor::new(vec![1], vec![0.0]),
        );
        let c = conf.unwrap_or(&zeros);
        Ok(Self {
            w_conf: gpu.upload(&format!("token_confidence.{layer}.weight"), &c.0.data)?,
            w_match: gpu.upload(
                &format!("log_assignment.{layer}.matchability.weight"),
                &m.matchability.0.data,
            )?,
            biases: gpu.upload(
                &format!("confidence.{layer}.biases"),
                &[c.1.data[0], m.matchability.1.data[0]],
            )?,
        })
    }

    /// Writes confidence, matchability and the keep mask of one image's live points, and
    /// adds its counts to image `img`'s entry of the layer's counts.
    pub fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        img: usize,
        t: Thresholds,
    ) {
        let b = &ws.img[img];
        rec.stage("confidence");
        let bufs = ConfidenceBuffers {
            x: b.live().0,
            weights: (&self.w_conf, &self.w_match, &self.biases),
            out: (&b.conf, &b.matchability, &b.keep),
            counts: &ws.scratch.counts,
        };
        k.confidence.record(
            rec,
            &Thresholds {
                image: img as u32,
                ..t
            },
            &bufs,
        );
    }
}

/// Records the compaction of image `img`'s `n` live points into its spare buffers; the
/// caller flips `cur` afterwards.
pub(crate) fn record_prune(k: &Kernels, rec: &mut Recorder, img: &ImageBuffers, n: u32) {
    rec.stage("compaction");
    let bufs = CompactBuffers {
        keep: &img.keep,
        pos: &img.pos,
        from: img.live(),
        to: img.spare(),
        prune: &img.prune,
    };
    k.compact.record(rec, n, &bufs);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_demands_follow_the_points() {
        let d = loop_demands((1, 8), [1000, 3000]);
        let get = |k: &str| {
            d.iter()
                .filter(|x| x.kernel == k)
                .map(|x| x.iterations)
                .max()
        };
        assert_eq!(get("self_attention"), Some(19 * 375 + 5));
        assert_eq!(get("cross_attention.rows"), Some(6004));
        assert_eq!(get("assignment.row_lse_pass"), Some(6002));
        assert_eq!(get("compact.scan"), Some(2 * 12 + 11));
    }

    #[test]
    fn chunk_rows_stay_within_the_budget() {
        assert_eq!(chunk_row_cap(None), u32::MAX);
        let cap = chunk_row_cap(Some(65_535));
        assert_eq!(cap, 32_765);
        assert!(CrossAttention::cols_loop_iterations(cap) <= 65_535);
        assert!(Assignment::col_loop_iterations(cap) <= 65_535);
        assert!(CrossAttention::cols_loop_iterations(cap + 1) > 65_535);
    }
}
