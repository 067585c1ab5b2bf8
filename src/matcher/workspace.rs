//! GPU buffers for one size class of inputs, allocated once and reused across calls: those
//! of every kernel set, and the scratch of the one that runs.

use crate::error::Result;
use crate::gpu::{size_class, GpuContext, Readback, RecorderState};
use crate::matcher::buffers::{Buffers, ImageBuffers};
use crate::matcher::engine::{Engine, Scratch};
use crate::matcher::kernels::confidence::LayerCounts;

/// Everything one forward pass needs for inputs up to `cap` points per image.
pub(crate) struct Workspace<S> {
    pub cap: [u32; 2],
    pub bufs: Buffers<S>,
    /// The recorders' bind groups, kept across calls.
    pub binds: RecorderState,
    /// Layer counts, alternating: layer ℓ's copy goes to `[ℓ % 2]` while the host may still
    /// be reading layer ℓ − 1's.
    pub counts_rb: [Readback; 2],
    pub out_rb: Readback,
    /// Bytes of GPU memory held (sum of the buffers' sizes).
    pub bytes: u64,
}

impl<S: Scratch> Workspace<S> {
    /// The size class that holds `m` and `n` points.
    pub fn class_for(m: usize, n: usize) -> [u32; 2] {
        [size_class(m as u64) as u32, size_class(n as u64) as u32]
    }

    /// The buffers of size class `cap` for `engine`, for descriptors `input_dim` wide and
    /// `pos_dims` positional inputs per keypoint.
    pub fn new<E: Engine<Scratch = S>>(
        gpu: &GpuContext,
        engine: &E,
        cap: [u32; 2],
        (input_dim, pos_dims): (usize, usize),
        sim_budget: u64,
    ) -> Result<Self> {
        let dims = (input_dim as u64, pos_dims as u64);
        let img = [
            ImageBuffers::new(gpu, 0, cap[0] as u64, dims)?,
            ImageBuffers::new(gpu, 1, cap[1] as u64, dims)?,
        ];
        let counts_bytes = std::mem::size_of::<LayerCounts>() as u64;
        // matches (i32) + scores (f32) + prune (u32) per original point of both images.
        let out_bytes = 3 * 4 * (cap[0] as u64 + cap[1] as u64);
        let mut ws = Self {
            cap,
            bufs: Buffers {
                img,
                counts: gpu.storage("counts", counts_bytes)?,
                scratch: engine.scratch(gpu, cap, sim_budget)?,
            },
            binds: RecorderState::default(),
            counts_rb: [0, 1].map(|i| Readback::new(gpu, &format!("counts.{i}"), counts_bytes)),
            out_rb: Readback::new(gpu, "outputs", out_bytes),
            bytes: 0,
        };
        ws.bytes = ws.buffers().iter().map(|b| b.size()).sum::<u64>()
            + ws.counts_rb.iter().map(Readback::size).sum::<u64>()
            + ws.bufs.scratch.other_bytes()
            + ws.out_rb.size();
        Ok(ws)
    }

    /// Bytes of the largest buffer held.
    pub fn largest_buffer(&self) -> u64 {
        self.buffers().iter().map(|b| b.size()).max().unwrap_or(0)
    }

    /// Every storage buffer held.
    fn buffers(&self) -> Vec<&wgpu::Buffer> {
        let b = &self.bufs;
        let mut v = b.scratch.buffers();
        v.push(&b.counts);
        for i in &b.img {
            v.extend(i.buffers());
        }
        v
    }
}
