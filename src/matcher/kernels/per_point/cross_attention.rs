//! `shaders/matcher/per_point/cross_attention.wgsl`: both messages of bidirectional cross-attention from one
//! similarity chunk.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{read, write, GpuContext, Kernel, Recorder};
use crate::shader;
use crate::weights::HEADS;

/// Mirrors `Params` in `shaders/matcher/per_point/cross_attention.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct CrossChunk {
    /// Rows of image 0 in this chunk.
    pub rows: u32,
    /// Points of image 1.
    pub n: u32,
    /// First row of the chunk.
    pub i0: u32,
    /// 1 on the first chunk.
    pub first: u32,
    /// 1 on the last chunk.
    pub last: u32,
    /// Padding.
    pub _pad: [u32; 3],
}

/// The `rows` and `cols` kernels.
pub struct CrossAttention {
    rows: Arc<Kernel>,
    cols: Arc<Kernel>,
    tq: u32,
}

impl CrossAttention {
    /// Compiles (or fetches) the variant for this adapter.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        // One row per invocation, as in self_attention.rs (TQ > 1 broke on lavapipe for long
        // rows).
        let tq = 1;
        let consts = [("TQ", tq)];
        Ok(Self {
            rows: gpu.pipelines().get::<CrossChunk>(
                &shader!("matcher/per_point/cross_attention"),
                "rows",
                &consts,
            )?,
            cols: gpu.pipelines().get::<CrossChunk>(
                &shader!("matcher/per_point/cross_attention"),
                "cols",
                &consts,
            )?,
            tq,
        })
    }

    /// Loop iterations of one `rows` invocation over `n` columns: two passes over the row
    /// (Mesa 22.3.6's count; see `self_attention::loop_iterations`).
    pub fn rows_loop_iterations(n: u32) -> u64 {
        2 * n as u64 + 4
    }

    /// Loop iterations of one `cols` invocation over a chunk of `rows` rows.
    pub fn cols_loop_iterations(rows: u32) -> u64 {
        2 * rows as u64 + 4
    }

    /// Image 0 ← 1 for the chunk's rows: `m0 = softmax_j(S) v1`.
    pub fn rows(
        &self,
        rec: &mut Recorder,
        c: &CrossChunk,
        sim: &wgpu::Buffer,
        v1: &wgpu::Buffer,
        m0: &wgpu::Buffer,
    ) {
        let groups = self
            .rows
            .groups([c.rows.div_ceil(self.tq), HEADS as u32, 1]);
        let binds = [read("sim", sim), read("v_src", v1), write("msg", m0)];
        rec.dispatch(&self.rows, c, &binds, groups);
    }

    /// Image 1 ← 0, accumulated over chunks: `m1 = softmax_i(S)ᵀ v0`, written on the last
    /// chunk; `(col_stats, col_acc)` carry the columns' softmax state between chunks.
    pub fn cols(
        &self,
        rec: &mut Recorder,
        c: &CrossChunk,
        sim: &wgpu::Buffer,
        (v0, m1): (&wgpu::Buffer, &wgpu::Buffer),
        (col_stats, col_acc): (&wgpu::Buffer, &wgpu::Buffer),
    ) {
        let groups = self.cols.groups([c.n.div_ceil(self.tq), HEADS as u32, 1]);
        let binds = [
            read("sim", sim),
            read("v_src", v0),
            write("msg", m1),
            write("col_stats", col_stats),
            write("col_acc", col_acc),
        ];
        rec.dispatch(&self.cols, c, &binds, groups);
    }
}

#[cfg(test)]
mod tests {
    use super::CrossAttention;

    #[test]
    fn loops_are_two_passes() {
        assert_eq!(CrossAttention::rows_loop_iterations(1024), 2052);
        assert_eq!(CrossAttention::cols_loop_iterations(2048), 4100);
        assert!(CrossAttention::rows_loop_iterations(32_765) <= 65_535);
        assert!(CrossAttention::rows_loop_iterations(32_766) > 65_535);
    }
}
