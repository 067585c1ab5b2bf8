//! `shaders/matcher/tiled/assignment.wgsl`: the assignment head's row and column statistics from
//! per-block partials, without the similarity matrix.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};
use crate::matcher::kernels::pairs::Pairs;

use super::TILE;

/// Mirrors `Params` in `shaders/matcher/tiled/assignment.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct Params {
    _pad0: [u32; 2],
    image4: u32,
    row_blocks: u32,
    col_blocks: u32,
    _pad: [u32; 3],
}

/// What the passes read and write.
pub struct TiledAssignmentBuffers<'a> {
    /// m = final_proj(x) / 256^¼ of image 0, then of image 1 `image` floats later, `[·, 256]`.
    pub mproj: (&'a wgpu::Buffer, u32),
    /// Matchability logits of both images.
    pub z: [&'a wgpu::Buffer; 2],
    /// Per-row partials `[rows, ⌈n/64⌉]` and per-column `[rows, ⌈m/64⌉]` of 8 bytes each,
    /// over the rows of each side, for the largest m and n of the pairs (see
    /// [`TiledAssignment::partial_bytes`]).
    pub partials: [&'a wgpu::Buffer; 2],
    /// Row and column log-sum-exp of S.
    pub lse: [&'a wgpu::Buffer; 2],
    /// Max and argmax of P per row (image 0) and per column (image 1).
    pub best: [(&'a wgpu::Buffer, &'a wgpu::Buffer); 2],
}

kernels! {
    /// The compiled passes.
    pub struct TiledAssignment from "matcher/tiled/assignment" with Params {
        lse_partials: "lse_partials",
        lse_reduce: "lse_reduce",
        best_partials: "best_partials",
        best_reduce: "best_reduce",
    }
}

impl TiledAssignment {
    /// Bytes of the per-row and per-column partials for `m × n` points.
    pub fn partial_bytes(m: u32, n: u32) -> [u64; 2] {
        Self::batch_partial_bytes([m, n], [m, n])
    }

    /// Bytes of the partials for `rows` rows on each side and pairs of at most `most` points
    /// per image.
    pub fn batch_partial_bytes(rows: [u32; 2], most: [u32; 2]) -> [u64; 2] {
        [
            8 * rows[0].max(1) as u64 * most[1].div_ceil(TILE).max(1) as u64,
            8 * rows[1].max(1) as u64 * most[0].div_ceil(TILE).max(1) as u64,
        ]
    }

    /// Records the four passes over the live points of every pair of `pairs`.
    pub fn record(&self, rec: &mut Recorder, b: &TiledAssignmentBuffers, pairs: &Pairs) {
        let [m, n] = pairs.most;
        let params = Params {
            _pad0: [0; 2],
            image4: b.mproj.1 / 4,
            row_blocks: m.div_ceil(TILE),
            col_blocks: n.div_ceil(TILE),
            _pad: [0; 3],
        };
        let blocks = [n.div_ceil(TILE), m.div_ceil(TILE), pairs.count];
        let lines = self.lse_reduce.groups([m.max(n), 2, pairs.count]);
        let [rows, cols] = b.partials;
        rec.dispatch(
            &self.lse_partials,
            &params,
            &[
                read("mproj", b.mproj.0),
                write("row_part", rows),
                write("col_part", cols),
                read("pairs", pairs.buffer),
            ],
            blocks,
        );
        rec.dispatch(
            &self.lse_reduce,
            &params,
            &[
                read("row_part", rows),
                read("col_part", cols),
                write("row_lse", b.lse[0]),
                write("col_lse", b.lse[1]),
                read("pairs", pairs.buffer),
            ],
            lines,
        );
        rec.dispatch(
            &self.best_partials,
            &params,
            &[
                read("mproj", b.mproj.0),
                read("z0", b.z[0]),
                read("z1", b.z[1]),
                read("row_lse", b.lse[0]),
                read("col_lse", b.lse[1]),
                write("row_part", rows),
                write("col_part", cols),
                read("pairs", pairs.buffer),
            ],
            blocks,
        );
        rec.dispatch(
            &self.best_reduce,
            &params,
            &[
                read("row_part", rows),
                read("col_part", cols),
                write("max0", b.best[0].0),
                write("arg0", b.best[0].1),
                write("max1", b.best[1].0),
                write("arg1", b.best[1].1),
                read("pairs", pairs.buffer),
            ],
            lines,
        );
    }
}
