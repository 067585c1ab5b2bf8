//! `shaders/matcher/match_list.wgsl`: the matches of image 0's outputs as a list on the GPU,
//! with the arguments of an indirect draw.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    capacity: u32,
    vertices: u32,
    _pad: u32,
}

/// Where the list goes: `[capacity]` index pairs and scores, and the 32-byte draw block.
pub struct ListBuffers<'a> {
    /// `[capacity]` (i, j) as `vec2<u32>`.
    pub pairs: &'a wgpu::Buffer,
    /// `[capacity]` f32.
    pub scores: &'a wgpu::Buffer,
    /// `[vertex_count, instance_count, 0, 0, matches, 0, 0, 0]` u32.
    pub draw: &'a wgpu::Buffer,
    /// Entries the list holds.
    pub capacity: u32,
    /// The draw's vertex count.
    pub vertices: u32,
}

kernels! {
    /// The list kernel.
    pub struct MatchList from "matcher/match_list" with Params {
        list: "main",
    }
}

impl MatchList {
    /// Lists the matches of image 0's `n` outputs (`matches0`, `mscores0`) into `out`.
    pub fn record(
        &self,
        rec: &mut Recorder,
        n: u32,
        (matches0, mscores0): (&wgpu::Buffer, &wgpu::Buffer),
        out: &ListBuffers,
    ) {
        let params = Params {
            n,
            capacity: out.capacity,
            vertices: out.vertices,
            _pad: 0,
        };
        let binds = [
            read("matches0", matches0),
            read("mscores0", mscores0),
            write("pairs", out.pairs),
            write("scores", out.scores),
            write("draw", out.draw),
        ];
        rec.dispatch(&self.list, &params, &binds, [1, 1, 1]);
    }
}
