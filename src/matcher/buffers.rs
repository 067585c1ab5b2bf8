//! The buffers of the points every kernel set uses: each image's inputs, states, pruning,
//! head statistics and outputs; the tables of pairs; and the shape that sizes them all.

use crate::error::Result;
use crate::gpu::{size_class, GpuContext};
use crate::matcher::kernels::pairs::PAIR_ALIGN;
use crate::weights::DIM;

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
    pub fn new(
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

    pub(crate) fn buffers(&self) -> Vec<&wgpu::Buffer> {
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
    /// The confidence kernel's (unconfident, kept) counts of both images of each pair.
    pub counts: wgpu::Buffer,
    /// The tables of pairs.
    pub tables: PairTables,
    /// The kernel set's own buffers.
    pub scratch: S,
}

/// What a workspace holds: `cap` rows per side, pairs of at most `most` points per image, and
/// up to `pairs` pairs. One pair alone has `cap == most`, both its size class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Shape {
    pub cap: [u32; 2],
    pub most: [u32; 2],
    pub pairs: u32,
}

impl Shape {
    /// The size class that holds one pair of `m` and `n` points.
    pub fn alone(m: usize, n: usize) -> Self {
        let cap = [size_class(m as u64) as u32, size_class(n as u64) as u32];
        Self {
            cap,
            most: cap,
            pairs: 1,
        }
    }

    /// The size class of a batch whose sides take `rows` rows, of pairs of at most `most`
    /// points, `pairs` of them.
    pub fn batch(rows: [u32; 2], most: [u32; 2], pairs: u32) -> Self {
        let class = |v: u32| size_class(v as u64) as u32;
        let cap = rows.map(|r| class(r).next_multiple_of(PAIR_ALIGN));
        Self {
            cap,
            most: most.map(class),
            pairs: class(pairs),
        }
    }
}

/// The tables of pairs that a submission reads (shared/pairs.wgsl): written by the host before
/// it, each kind once per submission.
pub(crate) struct PairTables {
    /// One [`Pair::ALONE`]: a pair alone, sized by the live counts.
    pub alone: wgpu::Buffer,
    /// The pairs of the layer recorded.
    pub layer: wgpu::Buffer,
    /// The pairs whose assignment head runs (those that stop).
    pub head: wgpu::Buffer,
    /// The pairs as the compaction before the layer moves them.
    pub moves: wgpu::Buffer,
}
