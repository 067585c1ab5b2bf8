//! `shaders/shared/topk.wgsl` recorded: the top k of a map's candidate keys in raster order
//! (a radix select of the k-th key, then a segmented compaction), for DISK's and ALIKED's
//! detections alike. Each detection shader imports the WGSL and names its own entry points.

use std::sync::Arc;

use bytemuck::Pod;

use crate::gpu::{read, write, Kernel, Recorder};

/// Pixels per row segment of `count` / `emit` (`SEG` in the shader).
pub const SEG: u32 = 64;
/// `u32`s of the selection state.
pub const STATE_LEN: usize = 8;
/// Index of the kept count in the state.
pub const STATE_COUNT: usize = 3;

/// The shared entry points, as compiled in one detection shader.
pub struct TopKKernels<'a> {
    /// `select_byte`.
    pub select: &'a Arc<Kernel>,
    /// `hist_byte`.
    pub hist: &'a Arc<Kernel>,
    /// `count`.
    pub count: &'a Arc<Kernel>,
    /// `scan`.
    pub scan: &'a Arc<Kernel>,
    /// `emit`.
    pub emit: &'a Arc<Kernel>,
}

/// The buffers the shared entry points bind, by their WGSL names.
pub struct TopKBuffers<'a> {
    /// The map the keys came from (`heat`).
    pub heat: &'a wgpu::Buffer,
    /// One key per pixel, 0 where there is no candidate.
    pub keys: &'a wgpu::Buffer,
    /// The candidates' keys.
    pub cand: &'a wgpu::Buffer,
    /// 256 bins.
    pub hist: &'a wgpu::Buffer,
    /// The selection state.
    pub state: &'a wgpu::Buffer,
    /// Two counts per row segment.
    pub seg: &'a wgpu::Buffer,
    /// Out: raster indices of the kept pixels.
    pub index: &'a wgpu::Buffer,
    /// Out: their values in the map.
    pub scores: &'a wgpu::Buffer,
}

/// Records the selection after the detection pass filled keys, candidates, histogram and
/// `state[0]`. `params(shift)` is the shader's uniform block for a radix pass; `cand_cap`
/// and `n_segs` are the values it holds.
pub fn record<P: Pod>(
    rec: &mut Recorder,
    k: &TopKKernels,
    b: &TopKBuffers,
    params: impl Fn(u32) -> P,
    cand_cap: u32,
    n_segs: u32,
) {
    for shift in [24u32, 16, 8, 0] {
        if shift < 24 {
            rec.dispatch(
                k.hist,
                &params(shift),
                &[
                    read("cand", b.cand),
                    write("hist", b.hist),
                    read("state", b.state),
                ],
                k.hist.groups([cand_cap, 1, 1]),
            );
        }
        // A single invocation walks the histogram.
        rec.dispatch(
            k.select,
            &params(shift),
            &[write("hist", b.hist), write("state", b.state)],
            [1, 1, 1],
        );
    }
    let p = params(0);
    rec.dispatch(
        k.count,
        &p,
        &[
            read("keys", b.keys),
            read("state", b.state),
            write("seg", b.seg),
        ],
        k.count.groups([n_segs, 1, 1]),
    );
    // One workgroup scans every segment.
    rec.dispatch(
        k.scan,
        &p,
        &[write("state", b.state), write("seg", b.seg)],
        [1, 1, 1],
    );
    rec.dispatch(
        k.emit,
        &p,
        &[
            read("heat", b.heat),
            read("keys", b.keys),
            read("state", b.state),
            read("seg", b.seg),
            write("index", b.index),
            write("scores", b.scores),
        ],
        k.emit.groups([n_segs, 1, 1]),
    );
}
