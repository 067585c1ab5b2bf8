//! GPU buffers for one size class of inputs, allocated once and reused across calls: those
//! of every kernel set, and the scratch of the one that runs.

use crate::error::Result;
use crate::gpu::{GpuContext, Readback, RecorderState};
use crate::matcher::buffers::{Buffers, ImageBuffers, PairTables, Shape};
use crate::matcher::engine::{Engine, Scratch};
use crate::matcher::kernels::confidence::ImageCounts;
use crate::matcher::kernels::pairs::Pair;

/// Everything one forward pass needs for inputs of one [`Shape`].
pub(crate) struct Workspace<S> {
    pub shape: Shape,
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
    /// The buffers of `shape` for `engine`, for descriptors `input_dim` wide and `pos_dims`
    /// positional inputs per keypoint.
    pub fn new<E: Engine<Scratch = S>>(
        gpu: &GpuContext,
        engine: &E,
        shape: Shape,
        (input_dim, pos_dims): (usize, usize),
        sim_budget: u64,
    ) -> Result<Self> {
        let dims = (input_dim as u64, pos_dims as u64);
        let cap = shape.cap;
        let img = [
            ImageBuffers::new(gpu, 0, cap[0] as u64, dims)?,
            ImageBuffers::new(gpu, 1, cap[1] as u64, dims)?,
        ];
        let counts_bytes = Self::counts_bytes(shape.pairs);
        // matches (i32) + scores (f32) + prune (u32) per original point of both images.
        let out_bytes = 3 * 4 * (cap[0] as u64 + cap[1] as u64);
        let table = |name: &str| {
            let bytes = shape.pairs as u64 * std::mem::size_of::<Pair>() as u64;
            gpu.storage(&format!("pairs.{name}"), bytes)
        };
        let mut ws = Self {
            shape,
            bufs: Buffers {
                img,
                counts: gpu.storage("counts", counts_bytes)?,
                tables: PairTables {
                    alone: gpu.upload("pairs.alone", &[Pair::ALONE])?,
                    layer: table("layer")?,
                    head: table("head")?,
                    moves: table("moves")?,
                },
                scratch: engine.scratch(gpu, &shape, sim_budget)?,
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

    /// Bytes of the counts of `pairs` pairs (both images of each).
    pub fn counts_bytes(pairs: u32) -> u64 {
        2 * pairs as u64 * std::mem::size_of::<ImageCounts>() as u64
    }

    /// Bytes of the largest buffer a workspace of `shape` would hold, without making it.
    pub fn largest_for<E: Engine<Scratch = S>>(
        engine: &E,
        shape: &Shape,
        (input_dim, _): (usize, usize),
        sim_budget: u64,
    ) -> u64 {
        let rows = shape.cap[0].max(shape.cap[1]) as u64;
        // ImageBuffers' widest: the states (256) or the descriptors.
        let image = rows * 4 * (crate::weights::DIM.max(input_dim)) as u64;
        image.max(engine.largest_scratch(shape, sim_budget))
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
        let t = &b.tables;
        v.extend([&t.alone, &t.layer, &t.head, &t.moves]);
        for i in &b.img {
            v.extend(i.buffers());
        }
        v
    }
}
