//! The paper's units on the GPU: each holds its weights and records its kernels.

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use crate::error::{Error, Result};
use crate::gpu::{Counts, GpuContext, GridRule, Recorder};
use crate::kernels::assignment::{Assignment, AssignmentBuffers, AssignmentChunk};
use crate::kernels::compact::{Compact, CompactBuffers};
use crate::kernels::confidence::{pack_weights, Confidence, ConfidenceBuffers, Thresholds};
use crate::kernels::cross_attention::{CrossAttention, CrossChunk};
use crate::kernels::filter::{Filter, FilterSide};
use crate::kernels::linear::{Linear, LinearKernel, Product};
use crate::kernels::mlp::LayerNormGelu;
use crate::kernels::rotary::Rotary;
use crate::kernels::self_attention::SelfAttention;
use crate::kernels::tiled::assignment::{TiledAssignment, TiledAssignmentBuffers};
use crate::kernels::tiled::attention::TiledAttention;
use crate::kernels::tiled::product::{Projection, TiledProduct};
use crate::kernels::MatView;
use crate::model::config::{KernelChoice, Precision};
use crate::tensors::Tensor;
use crate::weights::{
    AssignmentWeights, CrossWeights, FfnWeights, SelfWeights, DIM, HEADS, HEAD_DIM,
};

use super::workspace::{ImageBuffers, TiledScratch, Workspace};

const D: u32 = DIM as u32;

/// Every kernel the model uses, compiled once per matcher (and cached per device).
pub(crate) struct Kernels {
    pub linear: LinearKernel,
    pub rotary: Rotary,
    pub layernorm_gelu: LayerNormGelu,
    pub filter: Filter,
    pub confidence: Confidence,
    pub compact: Compact,
    /// The GPU variant of the products, attention and assignment, when chosen.
    pub tiled: Option<Tiled>,
    /// The per-point attention and assignment, when the tiled ones are not chosen (compiling
    /// both sets cost the tiled set's first run 12 s more on lavapipe).
    pub layered: Option<Layered>,
}

/// The kernels only the per-point (layered) set uses.
pub(crate) struct Layered {
    pub self_attention: SelfAttention,
    pub cross_attention: CrossAttention,
    pub assignment: Assignment,
}

/// The kernels of `shaders/tiled/`.
pub(crate) struct Tiled {
    /// How the scratch activations are stored.
    pub precision: Precision,
    pub product: TiledProduct,
    pub attention: TiledAttention,
    pub assignment: TiledAssignment,
}

/// Whether `choice` means the tiled kernels on this device (`Auto` reads `LIGHTGLUE_KERNELS`).
pub(crate) fn use_tiled(gpu: &GpuContext, choice: KernelChoice) -> Result<bool> {
    let choice = match (choice, std::env::var("LIGHTGLUE_KERNELS")) {
        (KernelChoice::Auto, Ok(v)) if !v.is_empty() => v
            .parse()
            .map_err(|e: String| Error::InvalidInput(format!("LIGHTGLUE_KERNELS: {e}")))?,
        (c, _) => c,
    };
    let supported = crate::kernels::tiled::supported(gpu);
    match choice {
        KernelChoice::Cpu => Ok(false),
        KernelChoice::Auto => Ok(!gpu.adapter().is_cpu() && supported.is_ok()),
        KernelChoice::Gpu => supported.map(|_| true).map_err(|e| {
            Error::InvalidInput(format!("the gpu kernels cannot run on this device: {e}"))
        }),
    }
}

/// Whether activations can be stored at `precision` with these kernels on this device: f16
/// needs the tiled kernels and `SHADER_F16`. Never a silent fallback to f32.
pub(crate) fn check_precision(gpu: &GpuContext, tiled: bool, precision: Precision) -> Result<()> {
    if precision == Precision::F16 && !tiled {
        return Err(Error::InvalidInput(
            "precision f16 needs the gpu kernels (kernels = gpu, or auto on a GPU); the cpu kernels are f32 only"
                .into(),
        ));
    }
    crate::kernels::tiled::check_precision(gpu, precision)
}

impl Kernels {
    /// The per-point kernels; only their recording paths call this.
    pub fn layered(&self) -> &Layered {
        self.layered
            .as_ref()
            .expect("per-point kernels used by a matcher built with the tiled ones")
    }

    pub fn new(gpu: &GpuContext, tiled: bool, precision: Precision) -> Result<Self> {
        check_precision(gpu, tiled, precision)?;
        Ok(Self {
            tiled: if tiled {
                Some(Tiled {
                    precision,
                    product: TiledProduct::with_precision(gpu, precision)?,
                    attention: TiledAttention::with_precision(gpu, precision)?,
                    assignment: TiledAssignment::new(gpu)?,
                })
            } else {
                None
            },
            layered: if tiled {
                None
            } else {
                Some(Layered {
                    self_attention: SelfAttention::new(gpu)?,
                    cross_attention: CrossAttention::new(gpu)?,
                    assignment: Assignment::new(gpu)?,
                })
            },
            linear: LinearKernel::new(gpu)?,
            rotary: Rotary::new(gpu)?,
            layernorm_gelu: LayerNormGelu::with_precision(gpu, precision)?,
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

/// The loop demands of a forward over `n` points per image with these kernels. The column
/// passes of the layered kernels loop over a similarity chunk's rows, which [`chunk_row_cap`]
/// bounds; the tiled kernels' products and assignment loop over fixed widths and blocks of 64.
pub(crate) fn loop_demands(k: &Kernels, n: [u32; 2]) -> Vec<LoopDemand> {
    match &k.tiled {
        Some(t) => tiled_loop_demands(&t.attention, n),
        None => layered_loop_demands(k.layered().self_attention.tiles(), n),
    }
}

fn tiled_loop_demands(attention: &TiledAttention, n: [u32; 2]) -> Vec<LoopDemand> {
    let keys = n[0].max(n[1]);
    let mut v = vec![LoopDemand {
        kernel: "tiled.attention",
        what: format!("{keys} keys (the larger image)"),
        iterations: attention.loop_iterations(keys),
    }];
    for (i, &count) in n.iter().enumerate() {
        v.push(LoopDemand {
            kernel: "compact.scan",
            what: format!("pruning {count} points of image {i}"),
            iterations: Compact::scan_loop_iterations(count),
        });
    }
    v
}

/// [`loop_demands`] of the layered kernels, with self-attention `tiles`.
pub(crate) fn layered_loop_demands(tiles: (u32, u32), n: [u32; 2]) -> Vec<LoopDemand> {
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
    fc0: Fc0,
    gamma: wgpu::Buffer,
    beta: wgpu::Buffer,
    fc1: Linear,
}

/// The first layer, over `[x | m]`.
enum Fc0 {
    /// Split by input columns, x-half (with bias) and message half: two products instead of a
    /// concatenation, one image at a time.
    Split { x: Linear, m: Linear },
    /// One K = 512 product whose last 256 columns the tiled kernel reads from the message.
    Whole(Linear),
}

impl Ffn {
    fn new(gpu: &GpuContext, label: &str, w: &FfnWeights, tiled: bool) -> Result<Self> {
        let fc0 = if tiled {
            Fc0::Whole(linear(gpu, &format!("{label}.ffn.0"), &w.fc0)?)
        } else {
            let half = |name: &str, start, bias| {
                let name = format!("{label}.ffn.0.{name}");
                Linear::from_columns(gpu, &name, &w.fc0.0, start, DIM, bias, 1.0)
            };
            Fc0::Split {
                x: half("x", 0, Some(&w.fc0.1))?,
                m: half("m", DIM, None)?,
            }
        };
        Ok(Self {
            fc0,
            gamma: gpu.upload(&format!("{label}.ffn.1.weight"), &w.norm.0.data)?,
            beta: gpu.upload(&format!("{label}.ffn.1.bias"), &w.norm.1.data)?,
            fc1: linear(gpu, &format!("{label}.ffn.3"), &w.fc1)?,
        })
    }

    /// One image's update, with the split first layer.
    fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        x: &wgpu::Buffer,
        msg: &wgpu::Buffer,
        hidden: &wgpu::Buffer,
        n: u32,
    ) {
        let Fc0::Split { x: fc0_x, m: fc0_m } = &self.fc0 else {
            unreachable!("the layered kernels split the first layer")
        };
        rec.stage("ffn");
        let h = MatView::full(hidden, 2 * D);
        fc0_x.record(&k.linear, rec, MatView::full(x, D), h, n, false);
        fc0_m.record(&k.linear, rec, MatView::full(msg, D), h, n, true);
        k.layernorm_gelu
            .record(rec, &self.gamma, &self.beta, hidden, n);
        self.fc1
            .record(&k.linear, rec, h, MatView::full(x, D), n, true);
    }

    /// Both images' update from the message in `t.msg`: three dispatches.
    fn record_tiled(
        &self,
        t: &Tiled,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        live: &Counts,
    ) {
        let Fc0::Whole(fc0) = &self.fc0 else {
            unreachable!("the tiled kernels take the first layer whole")
        };
        let s = tiled_scratch(ws);
        rec.stage("ffn");
        t.product.project(
            rec,
            &Projection {
                x: states(ws),
                m: Some(s.rows(&s.msg, D)),
                layer: fc0,
                rotary: None,
                y: s.rows(&s.hidden, 2 * D),
                rows: *live,
            },
        );
        let hidden = (&s.hidden, s.rows * 2 * D);
        k.layernorm_gelu
            .record_images(rec, &self.gamma, &self.beta, hidden, live);
        t.product
            .to_states(rec, s.rows(&s.hidden, 2 * D), &self.fc1, states(ws), live);
    }
}

fn tiled_scratch(ws: &Workspace) -> &TiledScratch {
    ws.tiled
        .as_ref()
        .expect("a workspace for the tiled kernels")
}

/// Both images' live states.
fn states(ws: &Workspace) -> [&wgpu::Buffer; 2] {
    [ws.img[0].live().0, ws.img[1].live().0]
}

/// Self-attention unit (eq. 2-3): rotary attention within each image.
pub(crate) struct SelfAttentionUnit {
    /// For the tiled kernels its rows are permuted to give `[q | k | v]` (see `new`).
    wqkv: Linear,
    out_proj: Linear,
    ffn: Ffn,
}

/// Wqkv's rows reordered from the official interleaving (output h·192 + d·3 + t for head h,
/// dimension d, t = q, k, v) to `[q | k | v]` with head h at 64·h of each, so that the tiled
/// projection writes q, k and v directly and no split pass remains.
fn qkv_blocks(w: &(Tensor, Tensor)) -> (Tensor, Tensor) {
    let (inp, hd) = (w.0.shape[1], HEAD_DIM);
    let mut weight = Vec::with_capacity(w.0.data.len());
    let mut bias = Vec::with_capacity(w.1.data.len());
    for t in 0..3 {
        for h in 0..HEADS {
            for d in 0..hd {
                let row = h * hd * 3 + d * 3 + t;
                weight.extend_from_slice(&w.0.data[row * inp..(row + 1) * inp]);
                bias.push(w.1.data[row]);
            }
        }
    }
    (
        Tensor::new(w.0.shape.clone(), weight),
        Tensor::new(w.1.shape.clone(), bias),
    )
}

impl SelfAttentionUnit {
    pub fn new(gpu: &GpuContext, layer: usize, w: &SelfWeights, tiled: bool) -> Result<Self> {
        let l = format!("self_attn.{layer}");
        let wqkv = if tiled {
            qkv_blocks(&w.wqkv)
        } else {
            w.wqkv.clone()
        };
        Ok(Self {
            wqkv: linear(gpu, &format!("{l}.Wqkv"), &wqkv)?,
            out_proj: linear(gpu, &format!("{l}.out_proj"), &w.out_proj)?,
            ffn: Ffn::new(gpu, &l, &w.ffn, tiled)?,
        })
    }

    /// Updates both images' live states in place.
    pub fn record(&self, k: &Kernels, rec: &mut Recorder, ws: &Workspace, p: Points) {
        let (Some(t), Some(live)) = (&k.tiled, p.live) else {
            for i in 0..2 {
                self.record_image(k, rec, ws, &ws.img[i], p.n[i]);
            }
            return;
        };
        TiledUnit {
            proj: &self.wqkv,
            rotary: true,
            heads: (0, D, 2 * D),
            stage: "self_attention",
            out_proj: &self.out_proj,
            ffn: &self.ffn,
        }
        .record(t, k, rec, ws, &live);
    }

    fn record_image(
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
        k.layered()
            .self_attention
            .record(rec, &s.q, &s.k, &s.v, &s.attn, n);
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

/// An attention unit on the tiled kernels, both images per dispatch: projections (rotated
/// q and k for self-attention), attention with q, k and v at the `heads` columns of the
/// projections (keys of the other image for cross-attention), message, update MLP.
struct TiledUnit<'a> {
    proj: &'a Linear,
    /// Self-attention: q and k rotated, keys of the query's image. Else cross-attention.
    rotary: bool,
    heads: (u32, u32, u32),
    stage: &'static str,
    out_proj: &'a Linear,
    ffn: &'a Ffn,
}

impl TiledUnit<'_> {
    fn record(&self, t: &Tiled, k: &Kernels, rec: &mut Recorder, ws: &Workspace, live: &Counts) {
        let s = tiled_scratch(ws);
        rec.stage("projections");
        let enc = [ws.img[0].live().1, ws.img[1].live().1];
        t.product.project(
            rec,
            &Projection {
                x: states(ws),
                m: None,
                layer: self.proj,
                rotary: self.rotary.then_some(enc),
                y: s.rows(&s.proj, 3 * D),
                rows: *live,
            },
        );
        rec.stage(self.stage);
        let (q, key, v) = self.heads;
        let out = (&s.attn, s.rows * D);
        t.attention
            .record(rec, &s.heads(q, key, v), !self.rotary, out, live);
        rec.stage("projections");
        let (attn, msg) = (s.rows(&s.attn, D), s.rows(&s.msg, D));
        t.product.to_scratch(rec, attn, self.out_proj, msg, live);
        self.ffn.record_tiled(t, k, rec, ws, live);
    }
}

/// Cross-attention's projections of the states.
enum CrossProjections {
    /// Shared query/key and value, one product each per image.
    Split { to_qk: Linear, to_v: Linear },
    /// `[qk | v]` stacked at upload: one product for both images.
    Stacked(Linear),
}

/// Bidirectional cross-attention unit (eq. 5): one similarity, softmax along both axes.
pub(crate) struct CrossAttentionUnit {
    proj: CrossProjections,
    to_out: Linear,
    ffn: Ffn,
}

impl CrossAttentionUnit {
    pub fn new(gpu: &GpuContext, layer: usize, w: &CrossWeights, tiled: bool) -> Result<Self> {
        let l = format!("cross_attn.{layer}");
        let proj = if tiled {
            let stack = |a: &Tensor, b: &Tensor| {
                let mut shape = a.shape.clone();
                shape[0] += b.shape[0];
                Tensor::new(shape, [&a.data[..], &b.data[..]].concat())
            };
            let w = (stack(&w.to_qk.0, &w.to_v.0), stack(&w.to_qk.1, &w.to_v.1));
            CrossProjections::Stacked(linear(gpu, &format!("{l}.to_qk+to_v"), &w)?)
        } else {
            CrossProjections::Split {
                to_qk: linear(gpu, &format!("{l}.to_qk"), &w.to_qk)?,
                to_v: linear(gpu, &format!("{l}.to_v"), &w.to_v)?,
            }
        };
        Ok(Self {
            proj,
            to_out: linear(gpu, &format!("{l}.to_out"), &w.to_out)?,
            ffn: Ffn::new(gpu, &l, &w.ffn, tiled)?,
        })
    }

    /// Updates both images' live states.
    pub fn record(&self, k: &Kernels, rec: &mut Recorder, ws: &Workspace, p: Points) {
        match (&k.tiled, &self.proj, p.live) {
            (Some(t), CrossProjections::Stacked(qkv), Some(live)) => {
                self.record_tiled(t, qkv, k, rec, ws, &live)
            }
            (None, CrossProjections::Split { to_qk, to_v }, _) => {
                self.record_layered(to_qk, to_v, k, rec, ws, p.n)
            }
            _ => unreachable!("weights laid out for the other kernels"),
        }
    }

    fn record_tiled(
        &self,
        t: &Tiled,
        qkv: &Linear,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        live: &Counts,
    ) {
        // Image z's qk against the other image's qk and v: both directions, no M×N matrix.
        TiledUnit {
            proj: qkv,
            rotary: false,
            heads: (0, 0, D),
            stage: "cross_attention",
            out_proj: &self.to_out,
            ffn: &self.ffn,
        }
        .record(t, k, rec, ws, live);
    }

    fn record_layered(
        &self,
        to_qk: &Linear,
        to_v: &Linear,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        n: [u32; 2],
    ) {
        let s = &ws.scratch;
        rec.stage("projections");
        for (img, &count) in ws.img.iter().zip(&n) {
            let x = MatView::full(img.live().0, D);
            to_qk.record(&k.linear, rec, x, MatView::full(&img.qk, D), count, false);
            to_v.record(&k.linear, rec, x, MatView::full(&img.v, D), count, false);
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
            let cross = &k.layered().cross_attention;
            cross.rows(rec, &c, &s.sim, &b.v, &a.cmsg);
            cross.cols(rec, &c, &s.sim, &a.v, &b.cmsg, &s.col_stats, &s.col_acc);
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
    /// writes the full log-assignment (the caller checked that one chunk holds S; the
    /// layered kernels only).
    pub fn record(
        &self,
        k: &Kernels,
        rec: &mut Recorder,
        ws: &Workspace,
        p: Points,
        scores: Option<&wgpu::Buffer>,
    ) {
        let n = p.n;
        for (img, &count) in ws.img.iter().zip(&n) {
            let x = MatView::full(img.live().0, D);
            if k.tiled.is_none() {
                self.final_proj.record(
                    &k.linear,
                    rec,
                    x,
                    MatView::full(&img.mproj, D),
                    count,
                    false,
                );
            }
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
        if let (Some(t), Some(live)) = (&k.tiled, p.live) {
            let s = tiled_scratch(ws);
            // The hidden layer is free once the layers are done: it holds m here, in f32 (the
            // assignment head's precision) either way: [2, rows, 512] f16 is [2, rows, 256] f32.
            let mproj = s.rows(&s.hidden, D);
            t.product.project_f32(
                rec,
                &Projection {
                    x: states(ws),
                    m: None,
                    layer: &self.final_proj,
                    rotary: None,
                    y: mproj,
                    rows: live,
                },
            );
            let bufs = TiledAssignmentBuffers {
                mproj: (mproj.buffer, mproj.image),
                z: [&a.logits, &b.logits],
                partials: [&s.partials[0], &s.partials[1]],
                lse: [&a.lse, &b.lse],
                best: [(&a.best, &a.arg), (&b.best, &b.arg)],
            };
            t.assignment.record(rec, &bufs, n[0], n[1]);
            return;
        }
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
            k.layered().assignment.lse(rec, c, &bufs);
        }
        for c in &chunks {
            // With one chunk, S is still in place from pass 1.
            if chunks.len() > 1 {
                sim(rec, c);
            }
            k.layered().assignment.best(rec, c, &bufs);
            if let Some(out) = scores {
                k.layered().assignment.scores(rec, c, &bufs, out);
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
    weights: wgpu::Buffer,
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
            weights: gpu.upload(
                &format!("token_confidence.{layer}+log_assignment.{layer}.matchability"),
                &pack_weights(
                    &c.0.data,
                    &m.matchability.0.data,
                    [c.1.data[0], m.matchability.1.data[0]],
                ),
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
        p: Points,
        t: Thresholds,
    ) {
        let b = &ws.img[img];
        rec.stage("confidence");
        let bufs = ConfidenceBuffers {
            x: b.live().0,
            weights: &self.weights,
            out: (&b.conf, &b.matchability, &b.keep),
            counts: &ws.scratch.counts,
        };
        let t = Thresholds {
            n: p.n[img],
            image: img as u32,
            ..t
        };
        match (&k.tiled, p.live) {
            (Some(_), Some(live)) => k.confidence.record_live(rec, &t, &bufs, &live),
            _ => k.confidence.record(rec, &t, &bufs),
        }
    }
}

/// Records the compaction of image `img`'s `n` live points into its spare buffers; the
/// caller flips `cur` afterwards.
pub(crate) fn record_prune(k: &Kernels, rec: &mut Recorder, img: &ImageBuffers, n: u32) {
    rec.stage("compaction");
    k.compact.record(rec, n, &compact_buffers(img));
}

/// Records the move of image `img`'s `n` live points, unpruned, into its spare buffers (so
/// that a speculative layer leaves the states of the layer before it intact); the caller
/// flips `cur` afterwards.
pub(crate) fn record_carry(k: &Kernels, rec: &mut Recorder, img: &ImageBuffers, n: u32) {
    rec.stage("compaction");
    k.compact.carry(rec, n, &compact_buffers(img));
}

fn compact_buffers(img: &ImageBuffers) -> CompactBuffers<'_> {
    CompactBuffers {
        keep: &img.keep,
        pos: &img.pos,
        from: img.live(),
        to: img.spare(),
        prune: &img.prune,
    }
}

/// The live points of a layer as the kernels take them: `n` on the host (exact for the
/// layered kernels; for the tiled kernels an upper bound) and, for the tiled kernels, the
/// exact counts on the GPU, which a layer recorded ahead of the host's readback reads.
#[derive(Clone, Copy)]
pub(crate) struct Points<'a> {
    pub n: [u32; 2],
    pub live: Option<Counts<'a>>,
}

/// Every grid the tiled kernels dispatch over the live points (what the GPU counts compute
/// indirect arguments for).
pub(crate) fn tiled_grids() -> Vec<GridRule> {
    vec![
        TiledProduct::grid(3 * D),
        TiledProduct::grid(2 * D),
        TiledProduct::grid(D),
        TiledAttention::GRID,
        LayerNormGelu::GRID,
        Confidence::grid(0),
        Confidence::grid(1),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_demands_follow_the_points() {
        let d = layered_loop_demands((1, 8), [1000, 3000]);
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
