//! `shaders/matcher/per_point/self_attention.wgsl`: flash-style multi-head attention within one image.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{read, write, GpuContext, Kernel, Recorder};
use crate::shader;
use crate::weights::HEADS;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    scale: f32,
    _pad: [u32; 2],
}

/// The attention kernel, with its query tile chosen for the adapter.
pub struct SelfAttention {
    kernel: Arc<Kernel>,
    tq: u32,
    tk: u32,
}

impl SelfAttention {
    /// Compiles (or fetches) the variant for this adapter.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        // Four queries per invocation reuse each key and value load: 1.1-1.4x faster on
        // lavapipe (benches/attention.rs), which likes many FMAs per load. Drivers with a loop
        // budget run out of it at 1/9 of the keys that way (loop_iterations), and GPUs want
        // their own kernel, so everywhere else one query per invocation.
        let tq = if gpu.adapter().is_cpu() && gpu.loop_budget()?.is_none() {
            4
        } else {
            1
        };
        Self::with_tiles(gpu, tq, 8)
    }

    /// Specific tiles (queries per invocation, keys per online-softmax block), for tuning.
    pub fn with_tiles(gpu: &GpuContext, tq: u32, tk: u32) -> Result<Self> {
        Ok(Self {
            kernel: gpu.pipelines().get::<Params>(
                &shader!("matcher/per_point/self_attention"),
                "main",
                &[("TQ", tq), ("TK", tk)],
            )?,
            tq,
            tk,
        })
    }

    /// (queries per invocation, keys per block).
    pub fn tiles(&self) -> (u32, u32) {
        (self.tq, self.tk)
    }

    /// Loop iterations of one invocation over `n` keys (see [`loop_iterations`]).
    pub fn loop_iterations(&self, n: u32) -> u64 {
        loop_iterations(self.tq, self.tk, n)
    }

    /// `out = softmax(q kᵀ / √64) v` per head; all `[n, 256]`.
    pub fn record(
        &self,
        rec: &mut Recorder,
        q: &wgpu::Buffer,
        k: &wgpu::Buffer,
        v: &wgpu::Buffer,
        out: &wgpu::Buffer,
        n: u32,
    ) {
        let params = Params {
            n,
            scale: 0.125,
            _pad: [0; 2],
        };
        // An invocation owns TQ queries of one head.
        let groups = self.kernel.groups([n.div_ceil(self.tq), HEADS as u32, 1]);
        let binds = [read("q", q), read("k", k), read("v", v), write("out", out)];
        rec.dispatch(&self.kernel, &params, &binds, groups);
    }
}

/// Loop iterations one invocation takes over `n` keys with `tq` queries per invocation and
/// blocks of `tk` keys, as Mesa 22.3.6's lavapipe counts them against its loop budget
/// (`gpu::measure_loops`; `tests/lavapipe.rs` measures them again). Tiles that were not
/// measured get an upper bound that counts every loop of the shader as if none were unrolled.
pub fn loop_iterations(tq: u32, tk: u32, n: u32) -> u64 {
    let (tq, tk, blocks) = (tq as u64, tk as u64, n.div_ceil(tk.max(1)) as u64);
    let (per_block, fixed) = match (tq, tk) {
        (1, 8) => (19, 5),
        (4, 8) => (202, 16),
        (8, 8) => (238, 24),
        _ => {
            let d4 = 16;
            let per_block = 1
                + tk * (1 + d4 + tq * (1 + d4))
                + tq * (1 + 2 * tk + d4)
                + tk * (1 + d4 * (1 + tq));
            (per_block, tq * (1 + d4) + tq * (1 + d4) + 1)
        }
    };
    per_block * blocks + fixed
}

#[cfg(test)]
mod tests {
    use super::loop_iterations;

    #[test]
    fn loops_grow_with_key_blocks() {
        assert_eq!(loop_iterations(1, 8, 2048), 19 * 256 + 5);
        assert_eq!(loop_iterations(1, 8, 2049), 19 * 257 + 5);
        assert_eq!(loop_iterations(8, 8, 1024), 238 * 128 + 24);
        // The budget of Mesa 22.3.6 runs out after 27,584 keys with one query per invocation,
        // and at 2,200 with eight (the "wrong beyond ~2,100 keys" of the first round).
        assert!(loop_iterations(1, 8, 27_584) <= 65_535);
        assert!(loop_iterations(1, 8, 27_585) > 65_535);
        assert!(loop_iterations(8, 8, 2_200) <= 65_535);
        assert!(loop_iterations(8, 8, 2_208) > 65_535);
        // Unmeasured tiles are bounded from above by the measured ones' structure.
        assert!(loop_iterations(2, 8, 1024) > loop_iterations(1, 8, 1024));
        assert_eq!(loop_iterations(1, 8, 0), 5);
    }
}
