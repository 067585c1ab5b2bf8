//! `shaders/extract/aliked/dkd.wgsl`: ALIKED's keypoint detection (DKD) on the score map:
//! simple_nms, the border, the threshold (or the map's mean when nothing passes), at most
//! n_limit by score (shared with DISK: `shaders/shared/topk.wgsl`), the official order, and
//! the soft-argmax refinement.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::extract::topk::{self, TopKBuffers, TopKKernels};
use crate::gpu::{kernels, read, write, GpuContext, Recorder};

use crate::extract::topk::SEG;
pub use crate::extract::topk::{STATE_COUNT, STATE_LEN};

/// Mirrors `Params` in `dkd.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    stride: u32,
    offset: u32,
    radius: u32,
    threshold: f32,
    max_k: u32,
    shift: u32,
    segs_x: u32,
    n_segs: u32,
    cand_cap: u32,
    fallback: u32,
    sx: f32,
    sy: f32,
    border: u32,
    _pad: u32,
}

/// The detection's rules and the score map's size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Score map (image) width.
    pub w: u32,
    /// Height.
    pub h: u32,
    /// NMS radius (window 2r + 1) and soft-argmax radius.
    pub radius: u32,
    /// Scores must be strictly above this.
    pub threshold: f32,
    /// n_limit.
    pub max_k: u32,
}

impl Detection {
    /// Most candidates the map can have: every pixel off the border (simple_nms keeps ties,
    /// so maxima can touch).
    pub fn candidate_capacity(&self) -> u32 {
        let inner = |n: u32| n.saturating_sub(2 * self.radius);
        (inner(self.w) * inner(self.h)).max(1)
    }

    /// Slots of the output buffers.
    pub fn keypoint_capacity(&self) -> u32 {
        self.max_k.min(self.candidate_capacity()).max(1)
    }

    fn n_segs(&self) -> (u32, u32) {
        let segs_x = self.w.div_ceil(SEG);
        (segs_x, segs_x * self.h)
    }

    /// Loop iterations of the worst invocation: the window scans, the segment scan, the
    /// histogram walk, the mean's stride loop and the rank sort (Mesa 22.3.6's counts).
    pub fn loop_iterations(&self) -> u64 {
        let side = 2 * self.radius as u64 + 1;
        let window = side * side + side + 1;
        let refine = 2 * side * side + 2;
        let scan = 2 * self.n_segs().1.div_ceil(256) as u64 + 11;
        window
            .max(refine)
            .max(scan)
            .max(SEG as u64 + 1)
            .max(259)
            .max(self.mean_loop_iterations())
            .max(self.order_loop_iterations())
    }

    /// `mean_score`: a stride of 256 over the map, then the halvings of the reduction.
    pub fn mean_loop_iterations(&self) -> u64 {
        (self.w as u64 * self.h as u64).div_ceil(256) + 10
    }

    /// `order`: one pass over the kept keypoints.
    pub fn order_loop_iterations(&self) -> u64 {
        self.keypoint_capacity() as u64 + 1
    }
}

/// Scratch of one size and rule, and the keypoints found.
pub struct DkdBuffers {
    keys: wgpu::Buffer,
    cand: wgpu::Buffer,
    hist: wgpu::Buffer,
    /// The selection state; `[STATE_COUNT]` is the number of keypoints kept.
    pub state: wgpu::Buffer,
    /// `[cap]` raster indices of the kept maxima, in the official order.
    pub sorted: wgpu::Buffer,
    seg: wgpu::Buffer,
    index: wgpu::Buffer,
    pixel_scores: wgpu::Buffer,
    mask: wgpu::Buffer,
    supp: wgpu::Buffer,
    supp_scores: wgpu::Buffer,
    mean: wgpu::Buffer,
    /// `[cap, 2]` keypoints in the original image's pixels.
    pub keypoints: wgpu::Buffer,
    /// `[cap, 2]` keypoints in [−1, 1] of the (resized) image, as SDDH takes them.
    pub normalized: wgpu::Buffer,
    /// `[cap]` keypoint scores (the score map sampled at the keypoint).
    pub scores: wgpu::Buffer,
}

impl DkdBuffers {
    /// Buffers for `d`.
    pub fn new(gpu: &GpuContext, d: &Detection) -> Result<Self> {
        let px = d.w as u64 * d.h as u64 * 4;
        let cap = d.keypoint_capacity() as u64;
        let s = |label: &str, bytes: u64| gpu.storage(&format!("aliked.dkd.{label}"), bytes);
        Ok(Self {
            keys: s("keys", px)?,
            cand: s("candidates", d.candidate_capacity() as u64 * 4)?,
            hist: s("histogram", 256 * 4)?,
            state: s("state", STATE_LEN as u64 * 4)?,
            seg: s("segments", d.n_segs().1 as u64 * 8)?,
            index: s("index", cap * 4)?,
            pixel_scores: s("pixel_scores", cap * 4)?,
            mask: s("mask", px)?,
            supp: s("suppressed", px)?,
            supp_scores: s("suppressed_scores", px)?,
            mean: s("mean", 8)?,
            sorted: s("sorted", cap * 4)?,
            keypoints: s("keypoints", cap * 8)?,
            normalized: s("normalized", cap * 8)?,
            scores: s("scores", cap * 4)?,
        })
    }
}

kernels! {
    /// The compiled kernels.
    pub struct Dkd from "extract/aliked/dkd" with Params {
        peaks: "peaks",
        suppress: "suppress",
        grow: "grow",
        mean: "mean_score",
        candidates: "candidates",
        select: "select_byte",
        hist: "hist_byte",
        count: "count",
        scan: "scan",
        emit: "emit",
        order: "order",
        refine: "refine",
    }
}

/// Where the score map lies in its (padded) plane: pixel (x, y) at `offset + y·stride + x`.
#[derive(Clone, Copy, Debug)]
pub struct MapLayout {
    /// Row stride.
    pub stride: u32,
    /// Index of pixel (0, 0).
    pub offset: u32,
}

/// What the selection does beyond the simple NMS of radius `Detection::radius`: ALIKED's
/// border is the radius, with the mean-score fallback; SuperPoint's is `remove_borders`,
/// without one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rule {
    /// Candidates lie this many pixels off each edge.
    pub border: u32,
    /// When no maximum passes the threshold, take those above the map's mean.
    pub mean_fallback: bool,
}

impl Dkd {
    fn params(d: &Detection, layout: MapLayout, border: u32, scale: [f32; 2]) -> Params {
        let (segs_x, n_segs) = d.n_segs();
        Params {
            w: d.w,
            h: d.h,
            stride: layout.stride,
            offset: layout.offset,
            radius: d.radius,
            threshold: d.threshold,
            max_k: d.max_k,
            segs_x,
            n_segs,
            cand_cap: d.candidate_capacity(),
            sx: scale[0],
            sy: scale[1],
            border,
            ..Default::default()
        }
    }

    /// Records the detection on `score` (laid out as `layout`); `scale` = resized /
    /// original size per axis (f32), for the keypoints in the original image.
    pub fn record(
        &self,
        rec: &mut Recorder,
        d: &Detection,
        score: &wgpu::Buffer,
        layout: MapLayout,
        b: &DkdBuffers,
        scale: [f32; 2],
    ) {
        let rule = Rule {
            border: d.radius,
            mean_fallback: true,
        };
        self.select(rec, d, rule, score, layout, b);
        let p = Self::params(d, layout, rule.border, scale);
        let cap = d.keypoint_capacity();
        rec.dispatch(
            &self.refine,
            &p,
            &[
                read("heat", score),
                read("state", &b.state),
                read("sorted", &b.sorted),
                write("kpts", &b.keypoints),
                write("kpts_norm", &b.normalized),
                write("kscores", &b.scores),
            ],
            self.refine.groups([cap, 1, 1]),
        );
    }

    /// Records simple_nms, the candidates under `rule`, the top-k selection and the official
    /// order: the kept maxima's raster indices in `b.sorted`, their count in `b.state`.
    pub fn select(
        &self,
        rec: &mut Recorder,
        d: &Detection,
        rule: Rule,
        score: &wgpu::Buffer,
        layout: MapLayout,
        b: &DkdBuffers,
    ) {
        let p = Self::params(d, layout, rule.border, [1.0, 1.0]);
        let n_segs = p.n_segs;
        let px = self.peaks.groups([d.w, d.h, 1]);
        rec.clear(&b.hist);
        rec.clear(&b.state);
        rec.dispatch(
            &self.peaks,
            &p,
            &[read("heat", score), write("mask", &b.mask)],
            px,
        );
        for _ in 0..2 {
            rec.dispatch(
                &self.suppress,
                &p,
                &[
                    read("heat", score),
                    read("mask", &b.mask),
                    write("supp", &b.supp),
                    write("supp_scores", &b.supp_scores),
                ],
                px,
            );
            rec.dispatch(
                &self.grow,
                &p,
                &[
                    write("mask", &b.mask),
                    read("supp", &b.supp),
                    read("supp_scores", &b.supp_scores),
                ],
                px,
            );
        }
        let cand_binds = |fallback: u32| Params { fallback, ..p };
        let passes: &[u32] = match rule.mean_fallback {
            true => &[0, 1],
            false => &[0],
        };
        for &fallback in passes {
            if fallback == 1 {
                rec.dispatch(
                    &self.mean,
                    &p,
                    &[
                        read("heat", score),
                        read("state", &b.state),
                        write("mean", &b.mean),
                    ],
                    [1, 1, 1],
                );
            }
            rec.dispatch(
                &self.candidates,
                &cand_binds(fallback),
                &[
                    read("heat", score),
                    read("mask", &b.mask),
                    read("mean", &b.mean),
                    write("keys", &b.keys),
                    write("cand", &b.cand),
                    write("hist", &b.hist),
                    write("state", &b.state),
                ],
                px,
            );
        }
        let k = TopKKernels {
            select: &self.select,
            hist: &self.hist,
            count: &self.count,
            scan: &self.scan,
            emit: &self.emit,
        };
        let bufs = TopKBuffers {
            heat: score,
            keys: &b.keys,
            cand: &b.cand,
            hist: &b.hist,
            state: &b.state,
            seg: &b.seg,
            index: &b.index,
            scores: &b.pixel_scores,
        };
        topk::record(
            rec,
            &k,
            &bufs,
            |shift| Params { shift, ..p },
            p.cand_cap,
            n_segs,
        );
        let cap = d.keypoint_capacity();
        rec.dispatch(
            &self.order,
            &p,
            &[
                read("state", &b.state),
                read("index", &b.index),
                read("scores", &b.pixel_scores),
                write("sorted", &b.sorted),
            ],
            self.order.groups([cap, 1, 1]),
        );
    }
}
