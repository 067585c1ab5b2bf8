//! `shaders/matcher/compact.wgsl`: prefix sum over the keep mask and gather of the survivors.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    start: u32,
    carry: u32,
    _pad: u32,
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
            start: 0,
            carry: 0,
            _pad: 0,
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
            start: 0,
            carry: 1,
            _pad: 0,
        };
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

    /// Identity index map over `n` points and prune counters set to `start`.
    pub fn init(
        &self,
        rec: &mut Recorder,
        n: u32,
        ind: &wgpu::Buffer,
        prune: &wgpu::Buffer,
        start: u32,
    ) {
        let params = Params {
            n,
            start,
            carry: 0,
            _pad: 0,
        };
        rec.dispatch(
            &self.init,
            &params,
            &[write("ind_out", ind), write("prune", prune)],
            self.init.groups([n, 1, 1]),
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
