//! Matches that stay on the GPU: the list a render pass draws from, with no readback.

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::matcher::kernels::match_list::ListBuffers;

/// Usage of the list buffers: bound by kernels and shaders, read as vertices, copied out.
pub const MATCH_LIST_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::VERTEX)
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Usage of the draw block: bound by kernels and shaders, an indirect draw's arguments,
/// copied out.
pub const MATCH_DRAW_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::INDIRECT)
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Bytes of [`GpuMatches::draw`].
pub const MATCH_DRAW_BYTES: u64 = 32;

/// Buffers on the matcher's device that [`crate::Matcher::match_gpu_features_into`] writes
/// the matches into, so that a render pass (or a kernel of the caller's) reads them where they
/// are. The same matches, in the same order and with the same scores, as
/// [`crate::Matches::matches`] and [`crate::Matches::scores`] of the read-back calls.
///
/// Layouts (all little-endian 32-bit words):
/// - `pairs`: `[capacity]` × `vec2<u32>` (i, j): row i of image 0's keypoint buffer
///   ([`crate::GpuFeatures::keypoints`]) matches row j of image 1's, by increasing i.
/// - `scores`: `[capacity]` f32, the score of each pair.
/// - `draw`: 8 × u32: `[vertices_per_match, count, 0, 0]` (wgpu's `DrawIndirectArgs`: pass
///   it to `draw_indirect(&draw, 0)` to draw one instance of `vertices_per_match` vertices
///   per match, the instance index being the match), then `count` again and three zeros.
///
/// Only `count` entries of `pairs` and `scores` are written by a match; the rest keep what
/// they held. `pairs` and `scores` have [`MATCH_LIST_USAGE`], `draw` [`MATCH_DRAW_USAGE`].
/// The GPU orders the writes before any later submission on the queue, so a render pass
/// submitted after the match's future resolves reads this match; to draw frame t while frame
/// t + 1 is matched, keep one `GpuMatches` per frame in flight.
#[derive(Clone, Debug)]
pub struct GpuMatches {
    /// `[capacity]` index pairs (i, j) as `vec2<u32>`.
    pub pairs: wgpu::Buffer,
    /// `[capacity]` f32 scores.
    pub scores: wgpu::Buffer,
    /// The indirect draw arguments and the count (see the type's documentation).
    pub draw: wgpu::Buffer,
    capacity: u32,
    vertices: u32,
}

impl GpuMatches {
    /// Buffers for up to `capacity` matches (a pair of m and n points has at most min(m, n)),
    /// drawn with `vertices_per_match` vertices per match (2 for a line list, 6 for a quad of
    /// two triangles). The draw block starts with no match.
    pub fn new(gpu: &GpuContext, capacity: usize, vertices_per_match: u32) -> Result<Self> {
        let capacity = u32::try_from(capacity.max(1))
            .map_err(|_| Error::TooLarge(format!("{capacity} matches")))?;
        let n = capacity as u64;
        let out = Self {
            pairs: gpu.buffer("matches.pairs", n * 8, MATCH_LIST_USAGE)?,
            scores: gpu.buffer("matches.scores", n * 4, MATCH_LIST_USAGE)?,
            draw: gpu.buffer("matches.draw", MATCH_DRAW_BYTES, MATCH_DRAW_USAGE)?,
            capacity,
            vertices: vertices_per_match,
        };
        out.clear(gpu);
        Ok(out)
    }

    /// Entries `pairs` and `scores` hold.
    pub fn capacity(&self) -> usize {
        self.capacity as usize
    }

    /// The vertex count of the draw arguments.
    pub fn vertices_per_match(&self) -> u32 {
        self.vertices
    }

    /// Sets the count to zero (queue-ordered, as a match would).
    pub fn clear(&self, gpu: &GpuContext) {
        gpu.write(&self.draw, 0, &[self.vertices, 0, 0, 0, 0, 0, 0, 0]);
    }

    /// Reads the list back (for tests and tools; a render loop draws from the buffers):
    /// the pairs and their scores, blocking.
    pub fn read(&self, gpu: &GpuContext) -> Result<(Vec<[u32; 2]>, Vec<f32>)> {
        let draw: Vec<u32> = gpu.read(&self.draw, 0, 8)?;
        let count = draw[1] as usize;
        let flat: Vec<u32> = gpu.read(&self.pairs, 0, 2 * count)?;
        let scores = gpu.read(&self.scores, 0, count)?;
        Ok((flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect(), scores))
    }

    pub(crate) fn list(&self) -> ListBuffers<'_> {
        ListBuffers {
            pairs: &self.pairs,
            scores: &self.scores,
            draw: &self.draw,
            capacity: self.capacity,
            vertices: self.vertices,
        }
    }
}

/// What the host learns of a match written into [`GpuMatches`]: the matches themselves are
/// on the GPU.
#[derive(Clone, Debug)]
pub struct GpuMatchInfo {
    /// Layers run (as [`crate::Matches::stop_layer`]).
    pub stop_layer: usize,
    /// Points of (image 0, image 1).
    pub points: [usize; 2],
    /// The submission that writes the list: `device.poll` with it waits for the matches;
    /// later submissions on the queue see them.
    pub submission: Option<wgpu::SubmissionIndex>,
}
