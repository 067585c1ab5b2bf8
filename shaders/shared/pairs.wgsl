// The pairs of a batch (src/matcher/layout.rs), one entry per pair, read by the kernels whose
// work stays inside a pair (attention, the counts, the compaction, the assignment, the filter).
// Each image side holds its pairs' points back to back, every pair from a row that is a
// multiple of 64, so that no tile of rows spans two pairs: image i of a pair has n[i] points
// from row start[i] of that side's buffers. One matching pair alone is entry 0 with start 0.
//
// The compaction between layers moves image i's points to row next[i] of the spare buffers:
// how[i] says whether they are all dropped (the pair stopped), moved whole, or pruned to the
// kept ones.
struct Pair {
    start: vec2<u32>,
    n: vec2<u32>,
    next: vec2<u32>,
    how: vec2<u32>,
}

const PAIR_DROP: u32 = 0u;
const PAIR_CARRY: u32 = 1u;
const PAIR_PRUNE: u32 = 2u;

// Points of image `img` of `pair` that a kernel with `live` points on that side may touch:
// a pair alone has n = 0xffffffff and the live count (on the GPU) decides.
fn pair_points(pair: Pair, img: u32, live: u32) -> u32 {
    return min(pair.n[img], live - min(pair.start[img], live));
}
