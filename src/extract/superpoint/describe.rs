//! `shaders/extract/superpoint/describe.wgsl`: the official descriptors: convDb's output
//! L2-normalised per cell, then `sample_descriptors` (s = 8: bilinear, align_corners=True) at
//! each kept keypoint, L2-normalised again.

use bytemuck::{Pod, Zeroable};

use crate::extract::aliked::layers::Size;
use crate::gpu::{kernels, read, write, Recorder};

/// Mirrors `Params` in `describe.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    cw: u32,
    ch: u32,
    w: u32,
    dim: u32,
}

kernels! {
    /// The normalisation and the sampling.
    pub struct Describe from "extract/superpoint/describe" with Params {
        normalize: "normalize",
        sample: "sample",
    }
}

/// What the descriptor stage reads and writes.
pub struct DescribeBuffers<'a> {
    /// convDb's output, `[dim][cells]`; normalised in place.
    pub dense: &'a wgpu::Buffer,
    /// The selection state (the kept count).
    pub state: &'a wgpu::Buffer,
    /// The kept pixels' raster indices in the score map.
    pub sorted: &'a wgpu::Buffer,
    /// Out: `[cap][dim]`.
    pub descriptors: &'a wgpu::Buffer,
}

impl Describe {
    /// Records the dense normalisation alone (the stages of the tests).
    pub fn record_dense(&self, rec: &mut Recorder, cells: Size, dim: u32, dense: &wgpu::Buffer) {
        let p = Self::params(cells, dim);
        rec.dispatch(
            &self.normalize,
            &p,
            &[write("dense", dense)],
            self.normalize.groups([cells.w * cells.h, 1, 1]),
        );
    }

    /// Records the descriptors of up to `cap` keypoints.
    pub fn record(&self, rec: &mut Recorder, cells: Size, dim: u32, cap: u32, b: &DescribeBuffers) {
        self.record_dense(rec, cells, dim, b.dense);
        let p = Self::params(cells, dim);
        rec.dispatch(
            &self.sample,
            &p,
            &[
                read("dense", b.dense),
                read("state", b.state),
                read("sorted", b.sorted),
                write("descriptors", b.descriptors),
            ],
            [cap, 1, 1],
        );
    }

    fn params(cells: Size, dim: u32) -> Params {
        Params {
            cw: cells.w,
            ch: cells.h,
            w: cells.w * 8,
            dim,
        }
    }
}
