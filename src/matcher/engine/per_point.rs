//! The per-point set (`shaders/matcher/per_point/`): an invocation per point, one image at a
//! time, register tiles without workgroup memory; cross-attention and the assignment form
//! the similarity in chunks of image-0 rows. What software Vulkan (lavapipe) runs fastest,
//! and the set that can write the full log-assignment.

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Recorder};
use crate::matcher::buffers::ImageBuffers;
use crate::matcher::config::{KernelChoice, Precision};
use crate::matcher::kernels::compact::Compact;
use crate::matcher::kernels::confidence::{Confidence, ConfidenceBuffers, Thresholds};
use crate::matcher::kernels::linear::{Linear, LinearKernel, Product};
use crate::matcher::kernels::mlp::LayerNormGelu;
use crate::matcher::kernels::per_point::assignment::{
    Assignment, AssignmentBuffers, AssignmentChunk,
};
use crate::matcher::kernels::per_point::cross_attention::{CrossAttention, CrossChunk};
use crate::matcher::kernels::per_point::self_attention::{self, SelfAttention};
use crate::matcher::kernels::rotary::RotarySplit;
use crate::matcher::kernels::MatView;
use crate::matcher::units::{linear, Norm};
use crate::weights::{FfnWeights, Weights, DIM, HEADS, HEAD_DIM};

use super::{most_points, Engine, Head, LoopDemand, Recount, Scratch};
use crate::matcher::buffers::Shape;
use crate::matcher::kernels::pairs::Pairs;

const D: u32 = DIM as u32;

/// The per-point kernels and every layer's weights in their layout.
pub(crate) struct PerPoint {
    linear: LinearKernel,
    rotary: RotarySplit,
    layernorm_gelu: LayerNormGelu,
    confidence: Confidence,
    self_attention: SelfAttention,
    cross_attention: CrossAttention,
    assignment: Assignment,
    layers: Vec<Layer>,
}

/// One layer: self-attention (eq. 2-3), cross-attention (eq. 5), the head's projection.
struct Layer {
    wqkv: Linear,
    out_proj: Linear,
    self_ffn: Ffn,
    to_qk: Linear,
    to_v: Linear,
    to_out: Linear,
    cross_ffn: Ffn,
    /// The assignment head's m = final_proj(x) / 256^¼ (eq. 6).
    final_proj: Linear,
}

/// The update MLP of eq. 1, x += Linear(LayerNorm→GELU(Linear([x | m]))), its first layer
/// split by input columns: two products instead of a concatenation.
struct Ffn {
    fc0_x: Linear,
    fc0_m: Linear,
    norm: Norm,
    fc1: Linear,
}

impl Ffn {
    fn new(gpu: &GpuContext, label: &str, w: &FfnWeights) -> Result<Self> {
        let half = |name: &str, start, bias| {
            let name = format!("{label}.ffn.0.{name}");
            Linear::from_columns(gpu, &name, &w.fc0.0, start, DIM, bias, 1.0)
        };
        Ok(Self {
            fc0_x: half("x", 0, Some(&w.fc0.1))?,
            fc0_m: half("m", DIM, None)?,
            norm: Norm::new(gpu, label, w)?,
            fc1: linear(gpu, &format!("{label}.ffn.3"), &w.fc1)?,
        })
    }
}

/// Buffers of one image only this set uses.
pub(crate) struct ImageScratch {
    /// The assignment head's projected states.
    mproj: wgpu::Buffer,
    /// Cross-attention: shared query/key, value and incoming message.
    qk: wgpu::Buffer,
    v: wgpu::Buffer,
    cmsg: wgpu::Buffer,
    /// Column sums of the assignment (image 1's).
    sum: wgpu::Buffer,
}

/// Scratch of the per-point set, shared by both images and sized for the larger.
pub(crate) struct PerPointScratch {
    img: [ImageScratch; 2],
    qkv: wgpu::Buffer,
    q: wgpu::Buffer,
    k: wgpu::Buffer,
    v: wgpu::Buffer,
    attn: wgpu::Buffer,
    msg: wgpu::Buffer,
    hidden: wgpu::Buffer,
    sim: wgpu::Buffer,
    sim_bytes: u64,
    /// Most rows per similarity chunk (the driver's loop budget bounds the column passes).
    row_cap: u32,
    col_stats: wgpu::Buffer,
    col_acc: wgpu::Buffer,
}

impl PerPointScratch {
    /// Rows of image 0 per similarity chunk, for `heads` similarity matrices over `n` columns.
    fn chunk_rows(&self, heads: u64, n: u32) -> u32 {
        let rows = (self.sim_bytes / (4 * heads * n.max(1) as u64)).max(1);
        rows.min(self.row_cap as u64) as u32
    }
}

impl Scratch for PerPointScratch {
    fn buffers(&self) -> Vec<&wgpu::Buffer> {
        let mut v = vec![
            &self.qkv,
            &self.q,
            &self.k,
            &self.v,
            &self.attn,
            &self.msg,
            &self.hidden,
            &self.sim,
            &self.col_stats,
            &self.col_acc,
        ];
        for i in &self.img {
            v.extend([&i.mproj, &i.qk, &i.v, &i.cmsg, &i.sum]);
        }
        v
    }
}

impl Engine for PerPoint {
    type Scratch = PerPointScratch;

    fn new(gpu: &GpuContext, weights: &Weights, precision: Precision) -> Result<Self> {
        if precision != Precision::F32 {
            return Err(Error::InvalidInput(
                "precision f16 needs the tiled kernels (the gpu kernels: kernels = tiled, or auto on a GPU); the per-point kernels are f32 only"
                    .into(),
            ));
        }
        let mut layers = Vec::new();
        for i in 0..weights.variant.n_layers {
            let (s, c) = (&weights.self_attn[i], &weights.cross_attn[i]);
            let (sl, cl) = (format!("self_attn.{i}"), format!("cross_attn.{i}"));
            layers.push(Layer {
                wqkv: linear(gpu, &format!("{sl}.Wqkv"), &s.wqkv)?,
                out_proj: linear(gpu, &format!("{sl}.out_proj"), &s.out_proj)?,
                self_ffn: Ffn::new(gpu, &sl, &s.ffn)?,
                to_qk: linear(gpu, &format!("{cl}.to_qk"), &c.to_qk)?,
                to_v: linear(gpu, &format!("{cl}.to_v"), &c.to_v)?,
                to_out: linear(gpu, &format!("{cl}.to_out"), &c.to_out)?,
                cross_ffn: Ffn::new(gpu, &cl, &c.ffn)?,
                final_proj: crate::matcher::units::final_proj(gpu, i, &weights.assignment[i])?,
            });
        }
        Ok(Self {
            linear: LinearKernel::new(gpu)?,
            rotary: RotarySplit::new(gpu)?,
            layernorm_gelu: LayerNormGelu::new(gpu)?,
            confidence: Confidence::new(gpu)?,
            self_attention: SelfAttention::new(gpu)?,
            cross_attention: CrossAttention::new(gpu)?,
            assignment: Assignment::new(gpu)?,
            layers,
        })
    }

    fn set(&self) -> KernelChoice {
        KernelChoice::PerPoint
    }

    fn precision(&self) -> Precision {
        Precision::F32
    }

    fn records_ahead(&self) -> bool {
        false
    }

    fn batches(&self) -> bool {
        false
    }

    fn scratch(&self, gpu: &GpuContext, shape: &Shape, sim_budget: u64) -> Result<PerPointScratch> {
        let cap = shape.cap;
        let (c0, c1) = (cap[0] as u64, cap[1] as u64);
        let cmax = c0.max(c1);
        let d = DIM as u64;
        let f = |name: &str, floats: u64| gpu.storage(name, floats * 4);
        let image = |i: usize, cap: u64| -> Result<ImageScratch> {
            let f = |name: &str, floats| f(&format!("image{i}.{name}"), floats);
            Ok(ImageScratch {
                mproj: f("mproj", cap * d)?,
                qk: f("qk", cap * d)?,
                v: f("v", cap * d)?,
                cmsg: f("cmsg", cap * d)?,
                sum: f("sum", cap)?,
            })
        };
        let binding = gpu.limits().max_storage_buffer_binding_size;
        let sim_bytes = (16 * c0 * c1).min(sim_budget).min(binding).max(16 * c1);
        Ok(PerPointScratch {
            img: [image(0, c0)?, image(1, c1)?],
            qkv: f("qkv", cmax * 3 * d)?,
            q: f("q", cmax * d)?,
            k: f("k", cmax * d)?,
            v: f("v", cmax * d)?,
            attn: f("attn", cmax * d)?,
            msg: f("msg", cmax * d)?,
            hidden: f("hidden", cmax * 2 * d)?,
            sim: f("sim", sim_bytes / 4)?,
            sim_bytes,
            row_cap: chunk_row_cap(gpu.loop_budget()?),
            col_stats: f("col_stats", 4 * c1 * 2)?,
            col_acc: f("col_acc", 4 * c1 * 64)?,
        })
    }

    fn largest_scratch(&self, shape: &Shape, sim_budget: u64) -> u64 {
        let (c0, c1) = (shape.cap[0] as u64, shape.cap[1] as u64);
        let sim = (16 * c0 * c1).min(sim_budget).max(16 * c1);
        (c0.max(c1) * 3 * DIM as u64 * 4)
            .max(sim)
            .max(4 * c1 * 64 * 4)
    }

    /// The largest buffers, `[n, 768]` for the self-attention projections of a size class,
    /// must fit one storage binding.
    fn max_points(&self, gpu: &GpuContext) -> usize {
        most_points(gpu, 3 * DIM as u64 * 4, |_, _| true)
    }

    fn loop_demands(&self, n: [u32; 2]) -> Vec<LoopDemand> {
        loop_demands(self.self_attention.tiles(), n)
    }

    /// The host knows the points exactly; the layer's counters only start from zero.
    fn recount(&self, rec: &mut Recorder, _: &mut PerPointScratch, how: Recount) {
        if let Recount::Moved { counts, .. } = how {
            rec.clear(counts);
        }
    }

    fn undo_recount(&self, _: &mut PerPointScratch) {}

    fn record_layer(
        &self,
        rec: &mut Recorder,
        layer: usize,
        (img, s): (&[ImageBuffers; 2], &PerPointScratch),
        n: [u32; 2],
        _: &Pairs,
    ) {
        let l = &self.layers[layer];
        for i in 0..2 {
            self.self_attention_image(rec, l, &img[i], s, n[i]);
        }
        self.cross_attention(rec, l, img, s, n);
    }

    fn record_confidence(
        &self,
        rec: &mut Recorder,
        _: &PerPointScratch,
        (t, b): (&Thresholds, &ConfidenceBuffers),
        _: [u32; 2],
        _: &Pairs,
    ) {
        self.confidence.record(rec, t, b);
    }

    fn record_head(&self, rec: &mut Recorder, h: Head<PerPointScratch>) {
        let (s, n) = (h.scratch, h.n);
        let final_proj = &self.layers[h.layer].final_proj;
        for i in 0..2 {
            let x = MatView::full(h.img[i].live().0, D);
            let m = MatView::full(&s.img[i].mproj, D);
            final_proj.record(&self.linear, rec, x, m, n[i], false);
        }
        let [a, b] = h.img;
        let bufs = AssignmentBuffers {
            sim: &s.sim,
            z: [&a.logits, &b.logits],
            row_lse: &a.lse,
            col_lse: &b.lse,
            col_sum: &s.img[1].sum,
            row_best: (&a.best, &a.arg),
            col_best: (&b.best, &b.arg),
        };
        let rows = s.chunk_rows(1, n[1]);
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
            self.linear.record(
                rec,
                &Product {
                    x: MatView::window(&s.img[0].mproj, D, c.i0 * D, D),
                    w: MatView::full(&s.img[1].mproj, D),
                    y: MatView::full(&s.sim, n[1]),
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
            self.assignment.lse(rec, c, &bufs);
        }
        for c in &chunks {
            // With one chunk, S is still in place from pass 1.
            if chunks.len() > 1 {
                sim(rec, c);
            }
            self.assignment.best(rec, c, &bufs);
            if let Some(out) = h.log_assignment {
                self.assignment.scores(rec, c, &bufs, out);
            }
        }
    }

    fn check_log_assignment(&self, s: &PerPointScratch, n: [u32; 2]) -> Result<()> {
        if s.chunk_rows(1, n[1]) < n[0] {
            return Err(Error::TooLarge(format!(
                "the full log-assignment of {} × {} points does not fit one similarity chunk ({} bytes)",
                n[0], n[1], s.sim_bytes
            )));
        }
        Ok(())
    }
}

impl PerPoint {
    /// Self-attention of one image (eq. 2-3) and its update, in place.
    fn self_attention_image(
        &self,
        rec: &mut Recorder,
        l: &Layer,
        img: &ImageBuffers,
        s: &PerPointScratch,
        n: u32,
    ) {
        let (x, enc, _) = img.live();
        rec.stage("projections");
        let qkv = MatView::full(&s.qkv, 3 * D);
        l.wqkv
            .record(&self.linear, rec, MatView::full(x, D), qkv, n, false);
        rec.stage("self_attention");
        self.rotary.split(rec, (&s.qkv, enc), [&s.q, &s.k, &s.v], n);
        self.self_attention
            .record(rec, &s.q, &s.k, &s.v, &s.attn, n);
        rec.stage("projections");
        let (attn, msg) = (MatView::full(&s.attn, D), MatView::full(&s.msg, D));
        l.out_proj.record(&self.linear, rec, attn, msg, n, false);
        self.ffn(rec, &l.self_ffn, x, s, n);
    }

    /// Bidirectional cross-attention (eq. 5): one similarity per chunk of image-0 rows,
    /// softmax along both axes; then each image's update.
    fn cross_attention(
        &self,
        rec: &mut Recorder,
        l: &Layer,
        img: &[ImageBuffers; 2],
        s: &PerPointScratch,
        n: [u32; 2],
    ) {
        rec.stage("projections");
        for i in 0..2 {
            let x = MatView::full(img[i].live().0, D);
            let (qk, v) = (&s.img[i].qk, &s.img[i].v);
            l.to_qk
                .record(&self.linear, rec, x, MatView::full(qk, D), n[i], false);
            l.to_v
                .record(&self.linear, rec, x, MatView::full(v, D), n[i], false);
        }
        let [a, b] = &s.img;
        rec.stage("cross_attention");
        let rows = s.chunk_rows(HEADS as u64, n[1]);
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
            self.linear.record(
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
            let cross = &self.cross_attention;
            cross.rows(rec, &c, &s.sim, &b.v, &a.cmsg);
            let stats = (&s.col_stats, &s.col_acc);
            cross.cols(rec, &c, &s.sim, (&a.v, &b.cmsg), stats);
        }
        for i in 0..2 {
            rec.stage("projections");
            let (cmsg, msg) = (MatView::full(&s.img[i].cmsg, D), MatView::full(&s.msg, D));
            l.to_out.record(&self.linear, rec, cmsg, msg, n[i], false);
            self.ffn(rec, &l.cross_ffn, img[i].live().0, s, n[i]);
        }
    }

    /// One image's update from the message in `s.msg`.
    fn ffn(&self, rec: &mut Recorder, f: &Ffn, x: &wgpu::Buffer, s: &PerPointScratch, n: u32) {
        rec.stage("ffn");
        let h = MatView::full(&s.hidden, 2 * D);
        let k = &self.linear;
        f.fc0_x.record(k, rec, MatView::full(x, D), h, n, false);
        f.fc0_m.record(k, rec, MatView::full(&s.msg, D), h, n, true);
        self.layernorm_gelu
            .record(rec, &f.norm.gamma, &f.norm.beta, &s.hidden, n);
        f.fc1.record(k, rec, h, MatView::full(x, D), n, true);
    }
}

/// The loop demands of a forward over `n` points per image with self-attention `tiles`. The
/// column passes loop over a similarity chunk's rows, which [`chunk_row_cap`] bounds.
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
            self_attention::loop_iterations(tiles.0, tiles.1, count),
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
