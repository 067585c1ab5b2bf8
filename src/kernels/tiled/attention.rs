//! `shaders/tiled/attention.wgsl`: FlashAttention-style self- and cross-attention over both
//! images in one dispatch.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{read, write, Counts, GpuContext, GridRule, Kernel, Recorder};
use crate::model::Precision;
use crate::shader;
use crate::weights::HEADS;

/// Mirrors `Params` in `shaders/tiled/attention.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct Params {
    slot: u32,
    _pad: [u32; 3],
    cross: u32,
    stride4: u32,
    image4: u32,
    out_image4: u32,
    q_col4: u32,
    k_col4: u32,
    v_col4: u32,
    scale: f32,
}

/// Queries per workgroup (`QUERIES` in the shader).
const QUERIES: u32 = 32;

/// Where the projections are: both images' rows of one scratch buffer, image 1 `image`
/// elements (f32 or f16, the kernel's precision) after image 0, with q, k, v starting at
/// columns `q`, `k`, `v` (head h 64·h later).
#[derive(Clone, Copy, Debug)]
pub struct Heads<'a> {
    /// The projections.
    pub proj: &'a wgpu::Buffer,
    /// Elements between rows.
    pub stride: u32,
    /// Elements from image 0's rows to image 1's.
    pub image: u32,
    /// First column of q.
    pub q: u32,
    /// First column of k.
    pub k: u32,
    /// First column of v.
    pub v: u32,
}

/// The compiled attention kernel.
pub struct TiledAttention {
    kernel: Arc<Kernel>,
    bk: u32,
}

/// Loop iterations of one invocation over `keys` keys in tiles of `bk`, as Mesa 22.3.6's
/// lavapipe counts them against its loop budget (`gpu::measure_loops`, measured again by
/// `tests/lavapipe.rs`): with 16-key tiles LLVM unrolls every inner loop, with 32 it keeps
/// some. Other tiles get an upper bound that counts every loop of the shader as if none were
/// unrolled: the query load and the final sum over 8 invocations, then per tile the staging
/// loop, the scores (`bk / 8` keys of 16 vec4), the running max, the exps and the value update.
pub fn loop_iterations(bk: u32, keys: u32) -> u64 {
    let tiles = keys.div_ceil(bk.max(1)) as u64;
    let (per_tile, fixed) = match bk {
        16 => (3, 2),
        32 => (42, 4),
        _ => {
            let (bk, own, d4) = (bk as u64, bk as u64 / 8, 16);
            let per_tile = 1
                + (1 + (bk * d4).div_ceil(256))
                + (1 + own * (1 + d4))
                + (1 + bk)
                + (1 + own)
                + (1 + bk);
            (per_tile, (1 + d4) + (1 + 8))
        }
    };
    per_tile * tiles + fixed
}

impl TiledAttention {
    /// The grid: (blocks of queries, head, query image).
    pub const GRID: GridRule = GridRule::largest([0, HEADS as u32, 2], 0, QUERIES);

    /// Compiles the kernel with the largest key tile the device's workgroup memory holds:
    /// 32 keys need 25 KiB, 16 fit WebGPU's default 16 KiB.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Self::with_precision(gpu, Precision::F32)
    }

    /// [`Self::new`] with the projections and output stored at `precision` (the key tiles
    /// are staged as f32 either way, so the tile size does not change).
    pub fn with_precision(gpu: &GpuContext, precision: Precision) -> Result<Self> {
        super::check_precision(gpu, precision)?;
        let bk = if gpu.limits().max_compute_workgroup_storage_size >= 25 * 1024 {
            32
        } else {
            16
        };
        let mut consts = vec![("BK", bk)];
        consts.extend_from_slice(super::precision_consts(precision));
        Ok(Self {
            kernel: gpu
                .pipelines()
                .get::<Params>(&shader!("tiled/attention"), "main", &consts)?,
            bk,
        })
    }

    /// Loop iterations of one invocation over `keys` keys (see [`loop_iterations`]).
    pub fn loop_iterations(&self, keys: u32) -> u64 {
        loop_iterations(self.bk, keys)
    }

    /// `out[img] = softmax(q kᵀ / 8) v` per head for the live queries of each image, over the
    /// keys of the same image (self) or of the other one (cross). `out` holds both images'
    /// `[·, 256]` rows, image 1 `out_image` elements later.
    pub fn record(
        &self,
        rec: &mut Recorder,
        h: &Heads,
        cross: bool,
        out: (&wgpu::Buffer, u32),
        live: &Counts,
    ) {
        for v in [h.stride, h.image, h.q, h.k, h.v, out.1] {
            assert!(v.is_multiple_of(4), "{}: vec4 alignment", self.kernel.name);
        }
        let params = Params {
            slot: live.slot,
            _pad: [0; 3],
            cross: cross as u32,
            stride4: h.stride / 4,
            image4: h.image / 4,
            out_image4: out.1 / 4,
            q_col4: h.q / 4,
            k_col4: h.k / 4,
            v_col4: h.v / 4,
            scale: 0.125,
        };
        let binds = [
            read("proj", h.proj),
            write("out", out.0),
            read("live", live.buffer),
        ];
        rec.dispatch_on(&self.kernel, &params, &binds, live.grid(Self::GRID));
    }
}

#[cfg(test)]
mod tests {
    use super::loop_iterations;

    #[test]
    fn loops_grow_with_key_tiles() {
        assert_eq!(loop_iterations(16, 1000), 3 * 63 + 2);
        assert_eq!(loop_iterations(32, 2048), 42 * 64 + 4);
        assert_eq!(loop_iterations(32, 2049), 42 * 65 + 4);
        // Mesa 22.3.6's budget of 65,535 holds 49,920 keys in tiles of 32.
        assert!(loop_iterations(32, 49_920) <= 65_535);
        assert!(loop_iterations(32, 49_921) > 65_535);
        // Unmeasured tiles: every loop counted.
        assert_eq!(loop_iterations(8, 8), 26 + (1 + 2 + 18 + 9 + 2 + 9));
    }
}
