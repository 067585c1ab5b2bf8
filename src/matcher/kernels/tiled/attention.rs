//! `shaders/matcher/tiled/attention.wgsl`: FlashAttention-style self- and cross-attention over both
//! images in one dispatch.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::{read, write, Counts, GpuContext, Grid, GridRule, Kernel, Recorder};
use crate::matcher::kernels::pairs::Pairs;
use crate::matcher::Precision;
use crate::shader;
use crate::weights::HEADS;

/// Mirrors `Params` in `shaders/matcher/tiled/attention.wgsl`.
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

/// Invocations per query (`LANES`).
const LANES: u32 = 8;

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

/// How the kernel reduces a query's scores and sums over the 8 invocations that share it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduction {
    /// Through workgroup memory (`tiled/attention.wgsl`): any device.
    Workgroup,
    /// With subgroup shuffles (`tiled/attention_subgroups.wgsl`): devices with `SUBGROUP`
    /// whose subgroups have at least 8 invocations, as [`GpuContext::subgroup_shuffles`]
    /// finds.
    Subgroups,
}

/// The compiled attention kernel.
pub struct TiledAttention {
    kernel: Arc<Kernel>,
    bk: u32,
    reduction: Reduction,
}

/// Loop iterations of one invocation over `keys` keys in tiles of `bk`, as Mesa 22.3.6's
/// lavapipe counts them against its loop budget (`gpu::measure_loops`, measured again by
/// `tests/lavapipe.rs`; LLVM unrolls some loops, which then do not count). Unmeasured tiles
/// get an upper bound that counts every loop of the shader as if none were unrolled: the
/// query load and the final sum over 8 invocations, then per tile the staging loop, the
/// scores (`bk / 8` keys of 16 vec4), the row max over 8 partials, the exps and the value
/// update (the subgroup reductions loop over nothing).
pub fn loop_iterations(bk: u32, reduction: Reduction, keys: u32) -> u64 {
    let tiles = keys.div_ceil(bk.max(1)) as u64;
    let measured = match (bk, reduction) {
        (16, Reduction::Workgroup) => Some((3, 2)),
        (32, Reduction::Workgroup) => Some((42, 4)),
        (16, Reduction::Subgroups) => Some((3, 2)),
        (32, Reduction::Subgroups) => Some((42, 4)),
        _ => None,
    };
    let (per_tile, fixed) = measured.unwrap_or_else(|| {
        let (bk, own, d4) = (bk as u64, bk as u64 / 8, 16);
        let rows = match reduction {
            Reduction::Workgroup => 1 + 8,
            Reduction::Subgroups => 0,
        };
        let per_tile =
            1 + (1 + (bk * d4).div_ceil(256)) + (1 + own * (1 + d4)) + rows + (1 + own) + (1 + bk);
        (per_tile, (1 + d4) + rows)
    });
    per_tile * tiles + fixed
}

impl TiledAttention {
    /// The grid of a pair alone: (blocks of queries, head, query image).
    pub const GRID: GridRule = GridRule::largest([0, HEADS as u32, 2], 0, QUERIES);

    /// Compiles the kernel with the largest key tile the device's workgroup memory holds
    /// (32 keys need 21 KiB, 16 fit WebGPU's default 16 KiB) and subgroup reductions where
    /// they work.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Self::with_precision(gpu, Precision::F32)
    }

    /// [`Self::new`] with the projections and output stored at `precision` (the key tiles
    /// are staged as f32 either way, so the tile size does not change).
    pub fn with_precision(gpu: &GpuContext, precision: Precision) -> Result<Self> {
        let reduction = if gpu.subgroup_shuffles(LANES)? {
            Reduction::Subgroups
        } else {
            Reduction::Workgroup
        };
        Self::with(gpu, precision, reduction)
    }

    /// [`Self::with_precision`] with the reductions chosen; subgroups where they do not work
    /// are `Error::InvalidInput`.
    pub fn with(gpu: &GpuContext, precision: Precision, reduction: Reduction) -> Result<Self> {
        super::check_precision(gpu, precision)?;
        let src = match reduction {
            Reduction::Workgroup => shader!("matcher/tiled/attention"),
            Reduction::Subgroups if gpu.subgroup_shuffles(LANES)? => {
                shader!("matcher/tiled/attention_subgroups")
            }
            Reduction::Subgroups => {
                return Err(Error::InvalidInput(format!(
                    "{}: no subgroup shuffles over {LANES} invocations",
                    gpu.adapter().name
                )))
            }
        };
        let bk = if gpu.limits().max_compute_workgroup_storage_size >= 21 * 1024 {
            32
        } else {
            16
        };
        let mut consts = vec![("BK", bk)];
        consts.extend_from_slice(super::precision_consts(precision));
        Ok(Self {
            kernel: gpu.pipelines().get::<Params>(&src, "main", &consts)?,
            bk,
            reduction,
        })
    }

    /// How the compiled kernel reduces its rows.
    pub fn reduction(&self) -> Reduction {
        self.reduction
    }

    /// Loop iterations of one invocation over `keys` keys (see [`loop_iterations`]).
    pub fn loop_iterations(&self, keys: u32) -> u64 {
        loop_iterations(self.bk, self.reduction, keys)
    }

    /// `out[img] = softmax(q kᵀ / 8) v` per head for the live queries of each image, over the
    /// keys of the same image (self) or of the other one (cross). `out` holds both images'
    /// `[·, 256]` rows, image 1 `out_image` elements later. The keys of a query are those
    /// of its own pair of `pairs`.
    pub fn record(
        &self,
        rec: &mut Recorder,
        h: &Heads,
        cross: bool,
        out: (&wgpu::Buffer, u32),
        (live, pairs): (&Counts, &Pairs),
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
            read("pairs", pairs.buffer),
        ];
        let grid = if pairs.alone {
            live.grid(Self::GRID)
        } else {
            let most = pairs.most[0].max(pairs.most[1]);
            Grid::Groups([most.div_ceil(QUERIES), HEADS as u32, 2 * pairs.count])
        };
        rec.dispatch_on(&self.kernel, &params, &binds, grid);
    }
}

#[cfg(test)]
mod tests {
    use super::{loop_iterations, Reduction};

    #[test]
    fn loops_grow_with_key_tiles() {
        let w = Reduction::Workgroup;
        assert_eq!(loop_iterations(16, w, 1000), 3 * 63 + 2);
        assert_eq!(loop_iterations(32, w, 2048), 42 * 64 + 4);
        assert_eq!(loop_iterations(32, w, 2049), 42 * 65 + 4);
        // Mesa 22.3.6's budget of 65,535 holds 49,920 keys in tiles of 32.
        assert!(loop_iterations(32, w, 49_920) <= 65_535);
        assert!(loop_iterations(32, w, 49_921) > 65_535);
        // Unmeasured tiles: every loop counted.
        assert_eq!(loop_iterations(8, w, 8), 26 + (1 + 2 + 18 + 9 + 2 + 9));
        let s = Reduction::Subgroups;
        assert_eq!(loop_iterations(8, s, 8), 17 + (1 + 2 + 18 + 2 + 9));
    }
}
