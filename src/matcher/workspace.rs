//! GPU buffers for one size class of inputs, allocated once and reused across calls: those
//! of every kernel set, and the scratch of the one that runs.

use crate::error::Result;
use crate::gpu::{GpuContext, Readback, RecorderState};
use crate::matcher::engine::{Engine, Scratch};
use crate::matcher::kernels::confidence::LayerCounts;
use crate::weights::DIM;

pub(crate) use crate::gpu::size_class;

/// Buffers of one image that every kernel set uses.
pub(crate) struct ImageBuffers {
    pub kpts: wgpu::Buffer,
    pub desc: wgpu::Buffer,
    /// States, positional encodings and original indices, in two sets: one live, the other
    /// the target of the next compaction ([`ImageBuffers::flip`]).
    x: [wgpu::Buffer; 2],
    enc: [wgpu::Buffer; 2],
    ind: [wgpu::Buffer; 2],
    cur: usize,
    pub keep: wgpu::Buffer,
    pub pos: wgpu::Buffer,
    pub prune: wgpu::Buffer,
    pub conf: wgpu::Buffer,
    pub matchability: wgpu::Buffer,
    /// Matchability logits z of the assignment head.
    pub logits: wgpu::Buffer,
    /// The assignment's log-sum-exps and best matches (rows for image 0, columns for 1).
    pub lse: wgpu::Buffer,
    pub best: wgpu::Buffer,
    pub arg: wgpu::Buffer,
    /// Outputs over original indices.
    pub matches: wgpu::Buffer,
    pub scores: wgpu::Buffer,
}

impl ImageBuffers {
    fn new(
        gpu: &GpuContext,
        img: usize,
        cap: u64,
        (input_dim, pos_dims): (u64, u64),
    ) -> Result<Self> {
        let f = |name: &str, floats: u64| gpu.storage(&format!("image{img}.{name}"), floats * 4);
        let d = DIM as u64;
        Ok(Self {
            kpts: f("kpts", cap * pos_dims)?,
            desc: f("desc", cap * input_dim)?,
            x: [f("x.a", cap * d)?, f("x.b", cap * d)?],
            enc: [f("enc.a", cap * 64)?, f("enc.b", cap * 64)?],
            ind: [f("ind.a", cap)?, f("ind.b", cap)?],
            cur: 0,
            keep: f("keep", cap)?,
            pos: f("pos", cap)?,
            prune: f("prune", cap)?,
            conf: f("conf", cap)?,
            matchability: f("matchability", cap)?,
            logits: f("logits", cap)?,
            lse: f("lse", cap)?,
            best: f("best", cap)?,
            arg: f("arg", cap)?,
            matches: f("matches", cap)?,
            scores: f("scores", cap)?,
        })
    }

    /// The live states, encodings and index map.
    pub fn live(&self) -> (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) {
        (&self.x[self.cur], &self.enc[self.cur], &self.ind[self.cur])
    }

    /// The spare set, target of a compaction.
    pub fn spare(&self) -> (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) {
        let o = 1 - self.cur;
        (&self.x[o], &self.enc[o], &self.ind[o])
    }

    /// The spare set becomes the live one (after a compaction into it, or to undo one).
    pub fn flip(&mut self) {
        self.cur = 1 - self.cur;
    }

    fn buffers(&self) -> Vec<&wgpu::Buffer> {
        let mut v = vec![&self.kpts, &self.desc];
        v.extend(self.x.iter().chain(&self.enc).chain(&self.ind));
        v.extend([
            &self.keep,
            &self.pos,
            &self.prune,
            &self.conf,
            &self.matchability,
            &self.logits,
            &self.lse,
            &self.best,
            &self.arg,
            &self.matches,
            &self.scores,
        ]);
        v
    }
}

/// The buffers a forward pass records into.
pub(crate) struct Buffers<S> {
    pub img: [ImageBuffers; 2],
    /// The confidence kernel's (unconfident, kept) counts of both images.
    pub counts: wgpu::Buffer,
    /// The kernel set's own buffers.
    pub scratch: S,
}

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
