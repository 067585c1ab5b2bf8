//! `shaders/filter.wgsl`: mutual nearest neighbours above the threshold, scattered back to
//! original indices.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{GpuContext, Kernel, Recorder};
use crate::shader;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n_self: u32,
    n_orig: u32,
    threshold: f32,
    _pad: u32,
}

/// One image's side of the filter.
pub struct FilterSide<'a> {
    /// Surviving points of this image.
    pub n: u32,
    /// This image's argmax (into the other image's survivors).
    pub arg_self: &'a wgpu::Buffer,
    /// The other image's argmax.
    pub arg_other: &'a wgpu::Buffer,
    /// Original index of each survivor, this image and the other.
    pub ind: (&'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Outputs over original indices: matches (i32, −1 unmatched) and scores.
    pub out: (&'a wgpu::Buffer, &'a wgpu::Buffer),
}

/// The filter kernels.
pub struct Filter {
    init: Arc<Kernel>,
    side: [Arc<Kernel>; 2],
}

impl Filter {
    /// Compiles (or fetches) the kernels.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        let get = |e| gpu.pipelines().get(&shader!("filter"), e, &[]);
        Ok(Self {
            init: get("init")?,
            side: [get("filter0")?, get("filter1")?],
        })
    }

    /// Sets all `n_orig` outputs to unmatched.
    pub fn init(
        &self,
        rec: &mut Recorder,
        n_orig: u32,
        matches: &wgpu::Buffer,
        scores: &wgpu::Buffer,
    ) {
        let params = Params {
            n_self: 0,
            n_orig,
            threshold: 0.0,
            _pad: 0,
        };
        rec.dispatch(
            &self.init,
            &params,
            &[matches, scores],
            [n_orig.div_ceil(64), 1, 1],
        );
    }

    /// Writes image `side`'s matches; `max0` is image 0's row max of P.
    pub fn record(
        &self,
        rec: &mut Recorder,
        side: usize,
        s: &FilterSide,
        max0: &wgpu::Buffer,
        threshold: f32,
    ) {
        let params = Params {
            n_self: s.n,
            n_orig: 0,
            threshold,
            _pad: 0,
        };
        let bufs = [
            s.arg_self,
            s.arg_other,
            max0,
            s.ind.0,
            s.ind.1,
            s.out.0,
            s.out.1,
        ];
        rec.dispatch(&self.side[side], &params, &bufs, [s.n.div_ceil(64), 1, 1]);
    }
}
