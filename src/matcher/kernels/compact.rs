//! `shaders/matcher/compact.wgsl`: prefix sum over the keep mask and gather of the survivors.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

use super::pairs::Pairs;

#[repr(C)]
#[derive(Clone, Copy, Default, Pod, Zeroable)]
struct Params {
    n: u32,
    start: u32,
    carry: u32,
    image: u32,
    first: u32,
    orig: u32,
    _pad: [u32; 2],
}

/// Points whose index map [`Compact::init`] starts: `n` of them from row `first`, their
/// outputs (original indices) from `orig`.
#[derive(Clone, Copy, Debug)]
pub struct Points {
    /// How many.
    pub n: u32,
    /// Row of the first.
    pub first: u32,
    /// Original index of the first.
    pub orig: u32,
}

impl Points {
    /// `n` points from row 0, original indices from 0.
    pub fn alone(n: u32) -> Self {
        Self {
            n,
            first: 0,
            orig: 0,
        }
    }
}

/// One image's compaction: from the current buffers to the spare ones.
pub struct CompactBuffers<'a> {
    /// Keep mask `[n]`.
    pub keep: &'a wgpu::Buffer,
    /// Scratch for the exclusive prefix sum `[n]`.
    pub pos: &'a wgpu::Buffer,
    /// States, encodings and original indices to read.
    pub from: (&'a wgpu::Buffer, &'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Where the survivors go.
    pub to: (&'a wgpu::Buffer, &'a wgpu::Buffer, &'a wgpu::Buffer),
    /// Per original point, the number of layers it took part in.
    pub prune: &'a wgpu::Buffer,
}

kernels! {
    /// The scan and gather kernels.
    pub struct Compact from "matcher/compact" with Params {
        scan: "scan",
        scan_pairs: "scan_pairs",
        gather: "gather",
        init: "init",
    }
}

impl Compact {
    /// Loop iterations of the scan's worst invocation over `n` points: each of its 256
    /// invocations reads a run of n / 256 twice (Mesa 22.3.6's count).
    pub fn scan_loop_iterations(n: u32) -> u64 {
        2 * n.div_ceil(256) as u64 + 11
    }

    /// Packs the `n` points' survivors into `to`, in order.
    pub fn record(&self, rec: &mut Recorder, n: u32, b: &CompactBuffers) {
        let params = Params {
            n,
            ..Default::default()
        };
        // One workgroup scans the whole mask.
        rec.dispatch(
            &self.scan,
            &params,
            &[read("keep", b.keep), write("pos", b.pos)],
            [1, 1, 1],
        );
        self.gather(rec, &params, b);
    }

    /// Moves all `n` points to the same rows of `to` (no pruning, prune counters unchanged).
    pub fn carry(&self, rec: &mut Recorder, n: u32, b: &CompactBuffers) {
        let params = Params {
            n,
            carry: 1,
            ..Default::default()
        };
        self.gather(rec, &params, b);
    }

    /// Moves image `image` of every pair of `pairs` (over `rows` rows of its side) to its
    /// rows of the next layer in `to`, as each pair's `how` says.
    pub fn record_pairs(
        &self,
        rec: &mut Recorder,
        (rows, image): (u32, u32),
        pairs: &Pairs,
        b: &CompactBuffers,
    ) {
        let params = Params {
            n: rows,
            image,
            ..Default::default()
        };
        // One workgroup per pair scans its mask.
        let binds = [
            read("keep", b.keep),
            write("pos", b.pos),
            read("pairs", pairs.buffer),
        ];
        rec.dispatch(&self.scan_pairs, &params, &binds, [1, 1, pairs.count]);
        self.gather(rec, &params, b);
    }

    fn gather(&self, rec: &mut Recorder, params: &Params, b: &CompactBuffers) {
        let binds = [
            read("x_in", b.from.0),
            read("enc_in", b.from.1),
            read("ind_in", b.from.2),
            read("pos_in", b.pos),
            write("x_out", b.to.0),
            write("enc_out", b.to.1),
            write("ind_out", b.to.2),
            write("prune", b.prune),
        ];
        // 16 points per workgroup (16 invocations per point).
        let groups = [params.n.div_ceil(16), 1, 1];
        rec.dispatch(&self.gather, params, &binds, groups);
    }

    /// Identity index map over the points `at` (original indices from `at.orig`) and their
    /// prune counters set to `start`.
    pub fn init(
        &self,
        rec: &mut Recorder,
        at: Points,
        ind: &wgpu::Buffer,
        prune: &wgpu::Buffer,
        start: u32,
    ) {
        let params = Params {
            n: at.n,
            start,
            first: at.first,
            orig: at.orig,
            ..Default::default()
        };
        rec.dispatch(
            &self.init,
            &params,
            &[write("ind_out", ind), write("prune", prune)],
            self.init.groups([at.n, 1, 1]),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::Compact;

    #[test]
    fn scan_loops_follow_the_runs() {
        assert_eq!(Compact::scan_loop_iterations(16_384), 139);
        assert_eq!(Compact::scan_loop_iterations(32_768), 267);
        assert_eq!(Compact::scan_loop_iterations(0), 11);
    }
}
