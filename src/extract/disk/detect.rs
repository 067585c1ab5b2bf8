//! `shaders/extract/disk/detect.wgsl`: keypoints from the heatmap on the GPU (kornia's
//! `heatmap_to_keypoints`): strict-maximum NMS above a threshold, a radix select of the
//! k-th largest score, the kept maxima in raster order, and the descriptors' normalisation.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{kernels, read, write, GpuContext, Recorder};

use super::act::Act;

use crate::extract::topk::SEG;
pub use crate::extract::topk::{STATE_COUNT, STATE_LEN};

/// Mirrors `Params` in `shaders/extract/disk/detect.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    stride: u32,
    offset: u32,
    before: u32,
    after: u32,
    threshold: f32,
    max_k: u32,
    shift: u32,
    segs_x: u32,
    n_segs: u32,
    cand_cap: u32,
    sx: f32,
    sy: f32,
    dim4: u32,
    _pad: u32,
}

/// What the selection works on: the heatmap's size and the rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Selection {
    /// Image (heatmap) size.
    pub w: u32,
    /// Image height.
    pub h: u32,
    /// NMS window side.
    pub window: u32,
    /// Scores must be strictly above this.
    pub threshold: f32,
    /// Keypoints kept at most.
    pub max_k: u32,
}

impl Selection {
    /// Most maxima the image can have: two strict maxima are never within `(k − 1) / 2` of
    /// each other in both x and y (each would be in the other's window), so a block of
    /// `(k + 1) / 2` pixels square holds at most one.
    pub fn candidate_capacity(&self) -> u32 {
        let b = self.window.max(1).div_ceil(2);
        self.w.div_ceil(b) * self.h.div_ceil(b)
    }

    /// Slots of the output buffers.
    pub fn keypoint_capacity(&self) -> u32 {
        self.max_k.min(self.candidate_capacity()).max(1)
    }

    /// Loop iterations of the selection's worst invocation: the segment scan reads runs of
    /// n_segs / 256 twice, NMS visits its window, `select_byte` its 256 bins (Mesa 22.3.6's
    /// counts, see `kernels::self_attention::loop_iterations`).
    pub fn loop_iterations(&self) -> u64 {
        let scan = 2 * self.n_segs().1.div_ceil(256) as u64 + 11;
        let k = self.window as u64;
        let nms = k * k + k + 1;
        scan.max(nms).max(SEG as u64 + 1).max(259)
    }

    fn n_segs(&self) -> (u32, u32) {
        let segs_x = self.w.div_ceil(SEG);
        (segs_x, segs_x * self.h)
    }
}

/// Scratch buffers of one image size.
pub struct DetectBuffers {
    keys: wgpu::Buffer,
    cand: wgpu::Buffer,
    hist: wgpu::Buffer,
    /// The selection state; `[STATE_COUNT]` is the number of keypoints kept.
    pub state: wgpu::Buffer,
    seg: wgpu::Buffer,
}

impl DetectBuffers {
    /// Buffers for `s`.
    pub fn new(gpu: &GpuContext, s: &Selection) -> Result<Self> {
        let (_, n_segs) = s.n_segs();
        Ok(Self {
            keys: gpu.storage("disk.keys", s.w as u64 * s.h as u64 * 4)?,
            cand: gpu.storage("disk.candidates", s.candidate_capacity() as u64 * 4)?,
            hist: gpu.storage("disk.histogram", 256 * 4)?,
            state: gpu.storage("disk.state", STATE_LEN as u64 * 4)?,
            seg: gpu.storage("disk.segments", n_segs as u64 * 8)?,
        })
    }
}

/// Where the keypoints go: raster indices, scores, descriptors, keypoints in the original
/// image, `cap` slots each.
pub struct Outputs<'a> {
    /// `[cap]` u32 raster indices into the resized image.
    pub index: &'a wgpu::Buffer,
    /// `[cap]` f32 scores.
    pub scores: &'a wgpu::Buffer,
    /// `[cap, dim]` f32 descriptors (filled by [`super::conv::Describe`] between
    /// [`Detect::select`] and [`Detect::finish`]).
    pub descriptors: &'a wgpu::Buffer,
    /// `[cap, 2]` f32 keypoints in original-image pixels.
    pub keypoints: &'a wgpu::Buffer,
    /// Descriptor width (a multiple of 4).
    pub dim: u32,
}

kernels! {
    /// The compiled kernels.
    pub struct Detect from "extract/disk/detect" with Params {
        nms: "nms",
        select: "select_byte",
        hist: "hist_byte",
        count: "count",
        scan: "scan",
        emit: "emit",
        finish: "finish",
    }
}

impl Detect {
    fn params(s: &Selection, heat: &Act) -> Params {
        let g = heat.geom;
        let (segs_x, n_segs) = s.n_segs();
        Params {
            w: s.w,
            h: s.h,
            stride: g.stride,
            offset: g.index(0, 0) as u32,
            before: (s.window - 1) / 2,
            after: s.window / 2,
            threshold: s.threshold,
            max_k: s.max_k,
            segs_x,
            n_segs,
            cand_cap: s.candidate_capacity(),
            ..Default::default()
        }
    }

    /// Records the selection: `out.index` and `out.scores` of the kept maxima of `heat`
    /// (channel 0) in raster order, their number in `bufs.state[STATE_COUNT]`.
    pub fn select(
        &self,
        rec: &mut Recorder,
        s: &Selection,
        heat: &Act,
        bufs: &DetectBuffers,
        out: &Outputs,
    ) {
        let p = Self::params(s, heat);
        let heat = &heat.chunks[0].buffer;
        rec.clear(&bufs.hist);
        rec.clear(&bufs.state);
        rec.dispatch(
            &self.nms,
            &p,
            &[
                read("heat", heat),
                write("keys", &bufs.keys),
                write("cand", &bufs.cand),
                write("hist", &bufs.hist),
                write("state", &bufs.state),
            ],
            self.nms.groups([s.w, s.h, 1]),
        );
        let topk = crate::extract::topk::TopKKernels {
            select: &self.select,
            hist: &self.hist,
            count: &self.count,
            scan: &self.scan,
            emit: &self.emit,
        };
        let b = crate::extract::topk::TopKBuffers {
            heat,
            keys: &bufs.keys,
            cand: &bufs.cand,
            hist: &bufs.hist,
            state: &bufs.state,
            seg: &bufs.seg,
            index: out.index,
            scores: out.scores,
        };
        let params = |shift| Params { shift, ..p };
        crate::extract::topk::record(rec, &topk, &b, params, p.cand_cap, p.n_segs);
    }

    /// Records the last step: descriptors L2-normalised, keypoints mapped back to the
    /// original image (`scale` = resized / original size per axis, as f32).
    pub fn finish(
        &self,
        rec: &mut Recorder,
        s: &Selection,
        heat: &Act,
        bufs: &DetectBuffers,
        out: &Outputs,
        scale: [f32; 2],
    ) {
        let p = Params {
            sx: scale[0],
            sy: scale[1],
            dim4: out.dim / 4,
            ..Self::params(s, heat)
        };
        rec.dispatch(
            &self.finish,
            &p,
            &[
                read("state", &bufs.state),
                read("index", out.index),
                write("desc", out.descriptors),
                write("kpts", out.keypoints),
            ],
            self.finish.groups([s.keypoint_capacity(), 1, 1]),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::Selection;

    #[test]
    fn selection_loops_follow_the_segments() {
        let s = |w, h, window| Selection {
            w,
            h,
            window,
            threshold: 0.0,
            max_k: 2048,
        };
        assert_eq!(s(1024, 512, 5).loop_iterations(), 259);
        assert_eq!(s(2048, 1024, 5).loop_iterations(), 2 * 128 + 11);
        assert_eq!(s(64, 64, 31).loop_iterations(), 31 * 31 + 32);
    }
}
