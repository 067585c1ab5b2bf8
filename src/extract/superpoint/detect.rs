//! `shaders/extract/superpoint/detect.wgsl` and ALIKED's selection (`aliked/dkd.rs`, the same
//! simple_nms): the official detection on the full-resolution scores: the 65-way softmax
//! and pixel shuffle, simple NMS (two suppression rounds), the border, the threshold
//! (strictly above), the top k by score (`torch.topk` order; raster order when all are
//! kept), and the integer keypoints with their scores.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::extract::aliked::dkd::{Detection, Dkd, DkdBuffers, MapLayout, Rule};
use crate::extract::aliked::layers::Size;
use crate::gpu::{kernels, read, write, GpuContext, Recorder};

/// Mirrors `Params` in `detect.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    cw: u32,
    ch: u32,
    w: u32,
    sx: f32,
    sy: f32,
    _pad: [u32; 3],
}

kernels! {
    /// The softmax and the keypoints.
    pub struct DetectKernels from "extract/superpoint/detect" with Params {
        cells: "cells",
        keypoints: "keypoints",
    }
}

/// The detection's kernels.
pub struct Detect {
    kernels: DetectKernels,
    dkd: Dkd,
}

/// What the detection reads and writes.
pub struct DetectBuffers<'a> {
    /// convPb's logits, `[65][cells]`.
    pub logits: &'a wgpu::Buffer,
    /// Out: the scores, `[8·ch][8·cw]`.
    pub heat: &'a wgpu::Buffer,
    /// The selection's scratch, and the keypoints (`keypoints`, `scores`) it leaves.
    pub dkd: &'a DkdBuffers,
}

impl Detect {
    /// Compiles (or takes from the device's cache) the kernels.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            kernels: DetectKernels::new(gpu)?,
            dkd: Dkd::new(gpu)?,
        })
    }

    /// Records the detection of a `cells` map under `d` (its size is the cells' × 8) and
    /// `border`; `scale` = resized / original size per axis (f32).
    pub fn record(
        &self,
        rec: &mut Recorder,
        cells: Size,
        d: &Detection,
        border: u32,
        b: &DetectBuffers,
        scale: [f32; 2],
    ) {
        let p = Params {
            cw: cells.w,
            ch: cells.h,
            w: d.w,
            sx: scale[0],
            sy: scale[1],
            _pad: [0; 3],
        };
        let k = &self.kernels;
        rec.dispatch(
            &k.cells,
            &p,
            &[read("logits", b.logits), write("heat", b.heat)],
            k.cells.groups([cells.w, cells.h, 1]),
        );
        let rule = Rule {
            border,
            mean_fallback: false,
        };
        let layout = MapLayout {
            stride: d.w,
            offset: 0,
        };
        self.dkd.select(rec, d, rule, b.heat, layout, b.dkd);
        rec.dispatch(
            &k.keypoints,
            &p,
            &[
                read("heat", b.heat),
                read("state", &b.dkd.state),
                read("sorted", &b.dkd.sorted),
                write("kpts", &b.dkd.keypoints),
                write("kscores", &b.dkd.scores),
            ],
            k.keypoints.groups([d.keypoint_capacity(), 1, 1]),
        );
    }
}
