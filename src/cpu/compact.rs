//! Reference of `shaders/matcher/compact.wgsl`: point pruning as lightglue.py `_forward` does it with
//! `index_select` on the states, the encodings and the index map, and the official
//! `prune0` / `prune1` counters (the number of layers each original point took part in).
//!
//! The shader packs survivors by an exclusive prefix sum (`scan`) and a scatter (`gather`);
//! the reference is the plain sequential loop, whose order (survivors in their original
//! order) is what `index_select` with a sorted mask gives.

/// State width (floats per point).
pub const STATE: usize = 256;
/// Encoding width (floats per point: 32 × (cos, sin)).
pub const ENC: usize = 64;

/// `pos` of a point the pruning drops (`DROPPED` in the shader).
pub const DROPPED: u32 = u32::MAX;

/// Entry point `scan`: the exclusive prefix sum of the keep mask (`pos[i]` = survivors
/// before `i`), i.e. where survivor `i` lands, and [`DROPPED`] for the others.
pub fn scan(keep: &[u32]) -> Vec<u32> {
    let mut acc = 0;
    keep.iter()
        .map(|&k| {
            let p = if k != 0 { acc } else { DROPPED };
            acc += k;
            p
        })
        .collect()
}

/// The survivors of one compaction, packed to the front in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Gathered {
    /// States `[kept, 256]`.
    pub x: Vec<f32>,
    /// Encodings `[kept, 64]`.
    pub enc: Vec<f32>,
    /// Original index of each survivor.
    pub ind: Vec<u32>,
}

/// Entry point `gather`: copies each kept point's state, encoding and original index to
/// its slot, and adds one to the prune counter of its original index (`prune`, over the
/// original points). `x` `[n, 256]`, `enc` `[n, 64]`, `ind` `[n]`, `keep` `[n]`.
pub fn gather(keep: &[u32], x: &[f32], enc: &[f32], ind: &[u32], prune: &mut [u32]) -> Gathered {
    let n = keep.len();
    assert_eq!(x.len(), n * STATE);
    assert_eq!(enc.len(), n * ENC);
    assert_eq!(ind.len(), n);
    let mut g = Gathered {
        x: Vec::new(),
        enc: Vec::new(),
        ind: Vec::new(),
    };
    for i in (0..n).filter(|&i| keep[i] != 0) {
        g.x.extend_from_slice(&x[i * STATE..(i + 1) * STATE]);
        g.enc.extend_from_slice(&enc[i * ENC..(i + 1) * ENC]);
        g.ind.push(ind[i]);
        prune[ind[i] as usize] += 1;
    }
    g
}

/// Entry point `init`: the identity index map over `n` points and every prune counter at
/// `start` (the official counters start at 1).
pub fn init(n: usize, start: u32) -> (Vec<u32>, Vec<u32>) {
    ((0..n as u32).collect(), vec![start; n])
}
