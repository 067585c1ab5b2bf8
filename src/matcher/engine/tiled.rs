//! The tiled set (`shaders/matcher/tiled/`): workgroup-tiled products with fused epilogues,
//! FlashAttention-style attention for self- and cross-attention, an assignment head that
//! keeps per-block partials instead of a similarity matrix; every dispatch covers both
//! images (workgroup z) and takes its size from the live points counted on the GPU, so the
//! host may record a layer before the counts of the one before it are back. What GPUs want.

use crate::error::{Error, Result};
use crate::gpu::{Counter, Counts, GpuContext, GpuCounts, GridRule, Recorder, Source};
use crate::matcher::buffers::ImageBuffers;
use crate::matcher::buffers::Shape;
use crate::matcher::config::{KernelChoice, Precision};
use crate::matcher::kernels::compact::Compact;
use crate::matcher::kernels::confidence::{ConfidenceBuffers, ConfidenceLive, Thresholds};
use crate::matcher::kernels::linear::Linear;
use crate::matcher::kernels::mlp::LayerNormGeluRows;
use crate::matcher::kernels::pairs::Pairs;
use crate::matcher::kernels::tiled::assignment::{TiledAssignment, TiledAssignmentBuffers};
use crate::matcher::kernels::tiled::attention::{Heads, TiledAttention};
use crate::matcher::kernels::tiled::check_precision;
use crate::matcher::kernels::tiled::product::{Projection, Rows, TiledProduct};
use crate::matcher::units::{linear, Norm};
use crate::tensors::Tensor;
use crate::weights::{FfnWeights, Weights, DIM, HEADS, HEAD_DIM};

use super::{most_points, Engine, Head, LoopDemand, Recount, Scratch};

const D: u32 = DIM as u32;

/// The tiled kernels and every layer's weights in their layout.
pub(crate) struct Tiled {
    precision: Precision,
    product: TiledProduct,
    attention: TiledAttention,
    assignment: TiledAssignment,
    layernorm_gelu: LayerNormGeluRows,
    confidence: ConfidenceLive,
    layers: Vec<Layer>,
}

/// One layer in the tiled kernels' layout.
struct Layer {
    /// Wqkv with its rows as `[q | k | v]` (see [`qkv_blocks`]).
    self_attention: Unit,
    /// `[qk | v]` stacked: one product for both images.
    cross_attention: Unit,
    /// The assignment head's m = final_proj(x) / 256^¼ (eq. 6).
    final_proj: Linear,
}

/// An attention unit: projection, attention, output projection, update MLP (eq. 1).
struct Unit {
    proj: Linear,
    out_proj: Linear,
    ffn: Ffn,
}

/// The update MLP, its first layer one K = 512 product whose last 256 columns the kernel
/// reads from the message.
struct Ffn {
    fc0: Linear,
    norm: Norm,
    fc1: Linear,
}

impl Ffn {
    fn new(gpu: &GpuContext, label: &str, w: &FfnWeights) -> Result<Self> {
        Ok(Self {
            fc0: linear(gpu, &format!("{label}.ffn.0"), &w.fc0)?,
            norm: Norm::new(gpu, label, w)?,
            fc1: linear(gpu, &format!("{label}.ffn.3"), &w.fc1)?,
        })
    }
}

/// Which attention a [`Unit`] records.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Attention {
    /// Rotated q and k, keys of the query's own image.
    SelfImage,
    /// q = k, keys and values of the other image.
    Cross,
}

/// Scratch of the tiled set: each buffer holds both images, image 1's rows `rows` rows after
/// image 0's, so that one dispatch serves both. The activations (all but the partials) are
/// stored at the kernels' precision, f16 halving these buffers.
pub(crate) struct TiledScratch {
    /// Rows per image (the larger capacity).
    rows: u32,
    /// Projections: `[q | k | v]` in self-attention, `[qk | v | ·]` in cross-attention.
    proj: wgpu::Buffer,
    attn: wgpu::Buffer,
    msg: wgpu::Buffer,
    /// The update MLP's hidden layer; after the layers, the assignment head's m (f32).
    hidden: wgpu::Buffer,
    /// Per-row and per-column partials of the assignment head.
    partials: [wgpu::Buffer; 2],
    /// Both images' live points, in two slots (a layer's and the next one's), and the
    /// kernels' dispatch sizes for them.
    live: GpuCounts,
    /// The slot of the layer recorded last.
    slot: u32,
}

impl TiledScratch {
    /// Both images' rows of `buffer`, `width` elements each.
    fn rows<'a>(&self, buffer: &'a wgpu::Buffer, width: u32) -> Rows<'a> {
        Rows {
            buffer,
            stride: width,
            image: self.rows * width,
        }
    }

    /// The live points of the layer recorded last, at most `n`.
    fn live(&self, n: [u32; 2]) -> Counts<'_> {
        self.live.slot(self.slot, n)
    }
}

impl Scratch for TiledScratch {
    fn buffers(&self) -> Vec<&wgpu::Buffer> {
        let [r, c] = &self.partials;
        vec![&self.proj, &self.attn, &self.msg, &self.hidden, r, c]
    }

    fn other_bytes(&self) -> u64 {
        self.live.bytes()
    }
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

/// `[a; b]` stacked by rows.
fn stack(a: &(Tensor, Tensor), b: &(Tensor, Tensor)) -> (Tensor, Tensor) {
    let rows = |a: &Tensor, b: &Tensor| {
        let mut shape = a.shape.clone();
        shape[0] += b.shape[0];
        Tensor::new(shape, [&a.data[..], &b.data[..]].concat())
    };
    (rows(&a.0, &b.0), rows(&a.1, &b.1))
}

/// Every grid the tiled kernels dispatch over the live points (what the GPU counts compute
/// indirect arguments for).
pub(crate) fn grids() -> Vec<GridRule> {
    vec![
        TiledProduct::grid(3 * D),
        TiledProduct::grid(2 * D),
        TiledProduct::grid(D),
        TiledAttention::GRID,
        LayerNormGeluRows::GRID,
        ConfidenceLive::grid(0),
        ConfidenceLive::grid(1),
    ]
}

impl Engine for Tiled {
    type Scratch = TiledScratch;

    fn new(gpu: &GpuContext, weights: &Weights, precision: Precision) -> Result<Self> {
        check_precision(gpu, precision)?;
        let mut layers = Vec::new();
        for i in 0..weights.variant.n_layers {
            let (s, c) = (&weights.self_attn[i], &weights.cross_attn[i]);
            let (sl, cl) = (format!("self_attn.{i}"), format!("cross_attn.{i}"));
            layers.push(Layer {
                self_attention: Unit {
                    proj: linear(gpu, &format!("{sl}.Wqkv"), &qkv_blocks(&s.wqkv))?,
                    out_proj: linear(gpu, &format!("{sl}.out_proj"), &s.out_proj)?,
                    ffn: Ffn::new(gpu, &sl, &s.ffn)?,
                },
                cross_attention: Unit {
                    proj: linear(gpu, &format!("{cl}.to_qk+to_v"), &stack(&c.to_qk, &c.to_v))?,
                    out_proj: linear(gpu, &format!("{cl}.to_out"), &c.to_out)?,
                    ffn: Ffn::new(gpu, &cl, &c.ffn)?,
                },
                final_proj: crate::matcher::units::final_proj(gpu, i, &weights.assignment[i])?,
            });
        }
        Ok(Self {
            precision,
            product: TiledProduct::with_precision(gpu, precision)?,
            attention: TiledAttention::with_precision(gpu, precision)?,
            assignment: TiledAssignment::new(gpu)?,
            layernorm_gelu: LayerNormGeluRows::with_precision(gpu, precision)?,
            confidence: ConfidenceLive::new(gpu)?,
            layers,
        })
    }

    fn set(&self) -> KernelChoice {
        KernelChoice::Tiled
    }

    fn precision(&self) -> Precision {
        self.precision
    }

    fn records_ahead(&self) -> bool {
        true
    }

    fn batches(&self) -> bool {
        true
    }

    fn scratch(&self, gpu: &GpuContext, shape: &Shape, _: u64) -> Result<TiledScratch> {
        let rows = shape.cap[0].max(shape.cap[1]);
        let bytes = self.precision.bytes() as u64;
        let f = |name: &str, width: u64| {
            gpu.storage(&format!("tiled.{name}"), 2 * rows as u64 * width * bytes)
        };
        let d = DIM as u64;
        let [pr, pc] = TiledAssignment::batch_partial_bytes(shape.cap, shape.most);
        Ok(TiledScratch {
            rows,
            proj: f("proj", 3 * d)?,
            attn: f("attn", d)?,
            msg: f("msg", d)?,
            // Also m, [2, rows, 256] f32, after the layers.
            hidden: gpu.storage("tiled.hidden", 2 * rows as u64 * (2 * d * bytes).max(4 * d))?,
            partials: [
                gpu.storage("tiled.row_partials", pr)?,
                gpu.storage("tiled.col_partials", pc)?,
            ],
            live: GpuCounts::new(gpu, grids(), 2)?,
            slot: 0,
        })
    }

    fn largest_scratch(&self, shape: &Shape, _: u64) -> u64 {
        let rows = shape.cap[0].max(shape.cap[1]) as u64;
        let bytes = self.precision.bytes() as u64;
        let proj = 2 * rows * 3 * DIM as u64 * bytes;
        let hidden = 2 * rows * (2 * DIM as u64 * bytes).max(4 * DIM as u64);
        let [pr, pc] = TiledAssignment::batch_partial_bytes(shape.cap, shape.most);
        proj.max(hidden).max(pr).max(pc)
    }

    /// The largest buffer, `[n, 768]` for the self-attention projections of both images at
    /// the activations' precision, must fit one storage binding; so must the assignment's
    /// partials, `[n, ⌈n/64⌉]` of 8 bytes, which outgrow f16 projections beyond 32,768 points.
    fn max_points(&self, gpu: &GpuContext) -> usize {
        let per_point = (2 * 3 * DIM) as u64 * self.precision.bytes() as u64;
        most_points(gpu, per_point, |max, c| {
            TiledAssignment::partial_bytes(c, c)[0] <= max
        })
    }

    fn loop_demands(&self, n: [u32; 2]) -> Vec<LoopDemand> {
        let keys = n[0].max(n[1]);
        let mut v = vec![LoopDemand {
            kernel: "tiled.attention",
            what: format!("{keys} keys (the larger image)"),
            iterations: self.attention.loop_iterations(keys),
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

    fn recount(&self, rec: &mut Recorder, s: &mut TiledScratch, how: Recount) {
        match how {
            // Slot 0 until the first pruning.
            Recount::Inputs(n) => {
                s.slot = 0;
                s.live.update(rec, 0, 0, n.map(Source::Host), None);
            }
            Recount::Moved { prune, counts } => {
                let from = s.slot;
                s.slot = 1 - from;
                let how = prune.map(|p| if p { Source::Counted } else { Source::Keep });
                // The confidence kernel's (unconfident, kept) pairs: kept is word 2·i + 1;
                // all four words are zeroed for the new layer.
                let counter = Counter {
                    buffer: counts,
                    stride: 2,
                    offset: 1,
                    clear: 4,
                };
                s.live.update(rec, from, s.slot, how, Some(&counter));
            }
        }
    }

    fn undo_recount(&self, s: &mut TiledScratch) {
        s.slot = 1 - s.slot;
    }

    fn record_layer(
        &self,
        rec: &mut Recorder,
        layer: usize,
        (img, s): (&[ImageBuffers; 2], &TiledScratch),
        n: [u32; 2],
        pairs: &Pairs,
    ) {
        let l = &self.layers[layer];
        let live = (&s.live(n), pairs);
        self.unit(rec, &l.self_attention, Attention::SelfImage, (img, s), live);
        self.unit(rec, &l.cross_attention, Attention::Cross, (img, s), live);
    }

    fn record_confidence(
        &self,
        rec: &mut Recorder,
        s: &TiledScratch,
        (t, b): (&Thresholds, &ConfidenceBuffers),
        n: [u32; 2],
        pairs: &Pairs,
    ) {
        self.confidence.record_live(rec, t, b, (&s.live(n), pairs));
    }

    fn record_head(&self, rec: &mut Recorder, h: Head<TiledScratch>) {
        let (s, n) = (h.scratch, h.n);
        let [a, b] = h.img;
        // The hidden layer is free once the layers are done: it holds m here, in f32 (the
        // assignment head's precision) either way: [2, rows, 512] f16 is [2, rows, 256] f32.
        let mproj = s.rows(&s.hidden, D);
        self.product.project_f32(
            rec,
            &Projection {
                x: states(h.img),
                m: None,
                layer: &self.layers[h.layer].final_proj,
                rotary: None,
                y: mproj,
                rows: s.live(n),
            },
        );
        let bufs = TiledAssignmentBuffers {
            mproj: (mproj.buffer, mproj.image),
            z: [&a.logits, &b.logits],
            partials: [&s.partials[0], &s.partials[1]],
            lse: [&a.lse, &b.lse],
            best: [(&a.best, &a.arg), (&b.best, &b.arg)],
        };
        self.assignment.record(rec, &bufs, &h.pairs);
    }

    fn check_log_assignment(&self, _: &TiledScratch, _: [u32; 2]) -> Result<()> {
        Err(Error::InvalidInput(
            "the tiled (gpu) kernels never form the log-assignment: trace it with the per-point (cpu) kernels"
                .into(),
        ))
    }
}

impl Tiled {
    /// One attention unit over both images: projections (rotated q and k for
    /// self-attention), attention (keys of the other image for cross-attention), message,
    /// update MLP.
    fn unit(
        &self,
        rec: &mut Recorder,
        u: &Unit,
        attention: Attention,
        (img, s): (&[ImageBuffers; 2], &TiledScratch),
        (live, pairs): (&Counts, &Pairs),
    ) {
        let self_image = attention == Attention::SelfImage;
        rec.stage("projections");
        let enc = [img[0].live().1, img[1].live().1];
        self.product.project(
            rec,
            &Projection {
                x: states(img),
                m: None,
                layer: &u.proj,
                rotary: self_image.then_some(enc),
                y: s.rows(&s.proj, 3 * D),
                rows: *live,
            },
        );
        // Self: q, k, v at [q | k | v]; cross: image z's qk against the other image's qk
        // and v, both directions, no M×N matrix.
        let ((q, key, v), stage) = match attention {
            Attention::SelfImage => ((0, D, 2 * D), "self_attention"),
            Attention::Cross => ((0, 0, D), "cross_attention"),
        };
        rec.stage(stage);
        let stride = 3 * D;
        let heads = Heads {
            proj: &s.proj,
            stride,
            image: s.rows * stride,
            q,
            k: key,
            v,
        };
        let out = (&s.attn, s.rows * D);
        self.attention
            .record(rec, &heads, !self_image, out, (live, pairs));
        rec.stage("projections");
        let (attn, msg) = (s.rows(&s.attn, D), s.rows(&s.msg, D));
        self.product.to_scratch(rec, attn, &u.out_proj, msg, live);
        self.ffn(rec, &u.ffn, img, s, live);
    }

    /// Both images' update from the message in `s.msg`: three dispatches.
    fn ffn(
        &self,
        rec: &mut Recorder,
        f: &Ffn,
        img: &[ImageBuffers; 2],
        s: &TiledScratch,
        live: &Counts,
    ) {
        rec.stage("ffn");
        self.product.project(
            rec,
            &Projection {
                x: states(img),
                m: Some(s.rows(&s.msg, D)),
                layer: &f.fc0,
                rotary: None,
                y: s.rows(&s.hidden, 2 * D),
                rows: *live,
            },
        );
        let hidden = (&s.hidden, s.rows * 2 * D);
        self.layernorm_gelu
            .record_images(rec, &f.norm.gamma, &f.norm.beta, hidden, live);
        self.product
            .to_states(rec, s.rows(&s.hidden, 2 * D), &f.fc1, states(img), live);
    }
}

/// Both images' live states.
fn states(img: &[ImageBuffers; 2]) -> [&wgpu::Buffer; 2] {
    [img[0].live().0, img[1].live().0]
}
