//! `shaders/matcher/filter.wgsl`: mutual nearest neighbours above the threshold, scattered back to
//! original indices.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

use super::pairs::Pairs;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    _pad: u32,
    n_orig: u32,
    threshold: f32,
    side: u32,
}

/// One image's side of the filter.
pub struct FilterSide<'a> {
    /// The pairs whose matches are filtered (their survivors).
    pub pairs: Pairs<'a>,
    /// This image's argmax (rows of the other image's side).
    pub arg_self: &'a wgpu::Buffer,
    /// The other image's argmax.
    pub arg_other: &'a wgpu::Buffer,
    /// Original index of each survivor, this image and the other.
    pub ind: (&'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Outputs over original indices: matches (i32, −1 unmatched) and scores.
    pub out: (&'a wgpu::Buffer, &'a wgpu::Buffer),
}

kernels! {
    /// The filter kernels.
    pub struct Filter from "matcher/filter" with Params {
        init: "init",
        filter: "filter_side",
    }
}

impl Filter {
    /// Sets all `n_orig` outputs to unmatched.
    pub fn init(
        &self,
        rec: &mut Recorder,
        n_orig: u32,
        matches: &wgpu::Buffer,
        scores: &wgpu::Buffer,
    ) {
        let params = Params {
            _pad: 0,
            n_orig,
            threshold: 0.0,
            side: 0,
        };
        rec.dispatch(
            &self.init,
            &params,
            &[write("matches", matches), write("mscores", scores)],
            self.init.groups([n_orig, 1, 1]),
        );
    }

    /// Writes image `side`'s matches in every pair of `s.pairs`; `max0` is image 0's row max
    /// of P.
    pub fn record(
        &self,
        rec: &mut Recorder,
        side: usize,
        s: &FilterSide,
        max0: &wgpu::Buffer,
        threshold: f32,
    ) {
        let params = Params {
            _pad: 0,
            n_orig: 0,
            threshold,
            side: side as u32,
        };
        let binds = [
            read("arg_self", s.arg_self),
            read("arg_other", s.arg_other),
            read("max0", max0),
            read("ind_self", s.ind.0),
            read("ind_other", s.ind.1),
            write("matches", s.out.0),
            write("mscores", s.out.1),
            read("pairs", s.pairs.buffer),
        ];
        let groups = [s.pairs.most[side], 1, s.pairs.count];
        rec.dispatch(&self.filter, &params, &binds, self.filter.groups(groups));
    }
}
