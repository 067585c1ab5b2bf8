//! `shaders/shared/pairs.wgsl`: the table of a batch's pairs that the kernels working inside a
//! pair read (attention, counts, compaction, assignment, filter).

use bytemuck::{Pod, Zeroable};

/// Rows of a side that a pair starts on a multiple of: no 64-row tile (nor 32-query block)
/// spans two pairs.
pub const PAIR_ALIGN: u32 = 64;

/// What the compaction does with an image of a pair (`PAIR_*` in the shader).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum How {
    /// The pair stopped: its points go nowhere.
    Drop = 0,
    /// Every point moves, prune counters unchanged.
    Carry = 1,
    /// The kept points move, each prune counter up by one.
    Prune = 2,
}

/// One pair of a batch (mirrors `Pair` in the shader): image i has `n[i]` points from row
/// `start[i]` of its side; the compaction moves them to row `next[i]` as `how[i]` says.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Pair {
    /// First row of each image's points.
    pub start: [u32; 2],
    /// Points of each image.
    pub n: [u32; 2],
    /// First row of each image's points after the compaction.
    pub next: [u32; 2],
    /// [`How`] of each image, as u32.
    pub how: [u32; 2],
}

impl Pair {
    /// A pair alone: from row 0, as many points as the live counts on the GPU say.
    pub const ALONE: Pair = Pair {
        start: [0; 2],
        n: [u32::MAX; 2],
        next: [0; 2],
        how: [How::Carry as u32; 2],
    };

    /// A pair alone with `n` points per image, from row 0.
    pub fn sized(n: [u32; 2]) -> Self {
        Self { n, ..Self::ALONE }
    }

    /// This pair from rows `start`.
    pub fn at(self, start: [u32; 2]) -> Self {
        Self { start, ..self }
    }
}

/// A table of pairs on the GPU and how many entries it has.
#[derive(Clone, Copy, Debug)]
pub struct Pairs<'a> {
    /// `[count]` of [`Pair`].
    pub buffer: &'a wgpu::Buffer,
    /// Entries.
    pub count: u32,
    /// The most points of each image over the entries (for the grids).
    pub most: [u32; 2],
    /// One pair, [`Pair::ALONE`]: its points are the live counts on the GPU, and so are the
    /// grids of the kernels that follow them (`most` is then their upper bound).
    pub alone: bool,
}

impl<'a> Pairs<'a> {
    /// The table `buffer` of one [`Pair::ALONE`] entry, for at most `most` points.
    pub fn alone(buffer: &'a wgpu::Buffer, most: [u32; 2]) -> Self {
        Self {
            buffer,
            count: 1,
            most,
            alone: true,
        }
    }

    /// A table of `count` pairs the host sized, with at most `most` points per image.
    pub fn sized(buffer: &'a wgpu::Buffer, count: u32, most: [u32; 2]) -> Self {
        Self {
            buffer,
            count,
            most,
            alone: false,
        }
    }
}
