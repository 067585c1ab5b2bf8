//! `shaders/matcher/per_point/assignment.wgsl`: row/column log-sum-exps and argmaxes of the double
//! log-softmax assignment, chunk by chunk.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

/// Mirrors `Params` in `shaders/matcher/per_point/assignment.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct AssignmentChunk {
    /// Rows of image 0 in this chunk.
    pub rows: u32,
    /// Points of image 1.
    pub n: u32,
    /// First row of the chunk.
    pub i0: u32,
    /// Points of image 0.
    pub m: u32,
    /// 1 on the first chunk.
    pub first: u32,
    /// 1 on the last chunk.
    pub last: u32,
    /// Padding.
    pub _pad: [u32; 2],
}

/// Buffers the assignment passes read and write.
pub struct AssignmentBuffers<'a> {
    /// The similarity chunk `[R, N]`.
    pub sim: &'a wgpu::Buffer,
    /// Matchability logits of image 0 `[M]` and image 1 `[N]`.
    pub z: [&'a wgpu::Buffer; 2],
    /// Row log-sum-exp `[M]`.
    pub row_lse: &'a wgpu::Buffer,
    /// Column log-sum-exp `[N]` (running max during pass 1).
    pub col_lse: &'a wgpu::Buffer,
    /// Column running sum `[N]`.
    pub col_sum: &'a wgpu::Buffer,
    /// Row max of P and its argmax `[M]`.
    pub row_best: (&'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Column max of P and its argmax `[N]`.
    pub col_best: (&'a wgpu::Buffer, &'a wgpu::Buffer),
}

kernels! {
    /// The assignment kernels.
    pub struct Assignment from "matcher/per_point/assignment" with AssignmentChunk {
        row_lse: "row_lse_pass",
        col_lse: "col_lse_pass",
        row_max: "row_max_pass",
        col_max: "col_max_pass",
        scores: "scores_pass",
    }
}

impl Assignment {
    /// Loop iterations of the worst row-pass invocation over `n` columns (the log-sum-exp
    /// pass reads its row twice; Mesa 22.3.6's count, see `self_attention::loop_iterations`).
    pub fn row_loop_iterations(n: u32) -> u64 {
        2 * n as u64 + 2
    }

    /// Loop iterations of the worst column-pass invocation over a chunk of `rows` rows.
    pub fn col_loop_iterations(rows: u32) -> u64 {
        2 * rows as u64 + 2
    }

    /// Pass 1 over a chunk: row log-sum-exps, running column log-sum-exps.
    pub fn lse(&self, rec: &mut Recorder, c: &AssignmentChunk, b: &AssignmentBuffers) {
        rec.dispatch(
            &self.row_lse,
            c,
            &[read("sim", b.sim), write("row_lse", b.row_lse)],
            self.row_lse.groups([c.rows, 1, 1]),
        );
        rec.dispatch(
            &self.col_lse,
            c,
            &[
                read("sim", b.sim),
                write("col_lse", b.col_lse),
                write("col_sum", b.col_sum),
            ],
            self.col_lse.groups([c.n, 1, 1]),
        );
    }

    /// Pass 2 over a chunk: row and column max/argmax of P.
    pub fn best(&self, rec: &mut Recorder, c: &AssignmentChunk, b: &AssignmentBuffers) {
        let inputs = [
            read("sim", b.sim),
            read("z0", b.z[0]),
            read("z1", b.z[1]),
            read("row_lse", b.row_lse),
            read("col_lse", b.col_lse),
        ];
        let rows = [write("max0", b.row_best.0), write("arg0", b.row_best.1)];
        rec.dispatch(
            &self.row_max,
            c,
            &[&inputs[..], &rows].concat(),
            self.row_max.groups([c.rows, 1, 1]),
        );
        let cols = [write("max1", b.col_best.0), write("arg1", b.col_best.1)];
        rec.dispatch(
            &self.col_max,
            c,
            &[&inputs[..], &cols].concat(),
            self.col_max.groups([c.n, 1, 1]),
        );
    }

    /// Writes the chunk's rows of the full `[M+1, N+1]` log-assignment (debugging only).
    pub fn scores(
        &self,
        rec: &mut Recorder,
        c: &AssignmentChunk,
        b: &AssignmentBuffers,
        out: &wgpu::Buffer,
    ) {
        let binds = [
            read("sim", b.sim),
            read("z0", b.z[0]),
            read("z1", b.z[1]),
            read("row_lse", b.row_lse),
            read("col_lse", b.col_lse),
            write("scores", out),
        ];
        // One invocation per entry, the dustbin column and row included.
        let groups = self.scores.groups([c.n + 1, c.rows + 1, 1]);
        rec.dispatch(&self.scores, c, &binds, groups);
    }
}

#[cfg(test)]
mod tests {
    use super::Assignment;

    #[test]
    fn loops_are_two_passes() {
        assert_eq!(Assignment::row_loop_iterations(2048), 4098);
        assert_eq!(Assignment::col_loop_iterations(1024), 2050);
    }
}
