//! Reference of `shaders/matcher/rotary.wgsl`: the keypoints' Fourier encoding (`encode`) and its
//! rotary application to the self-attention projection (`split`).
//!
//! Follows lightglue.py: `normalize_keypoints`, `LearnableFourierPositionalEncoding`
//! (`Wr`, then `cos`/`sin` repeated in pairs) and `apply_cached_rotary_emb` with the
//! interleaved `rotate_half`. Angles and products are in f64 so the reference is an oracle
//! for the shader's f32.

/// Frequencies of the encoding (`F_dim / 2` = 32): one angle per pair of a 64-wide head.
pub const FREQS: usize = 32;

/// Heads of the self-attention projection.
const HEADS: usize = 4;
/// Width of one head.
const HEAD_DIM: usize = 64;

/// Entry point `encode`: `enc [n, 32, 2]` = (cos θ, sin θ) with `θ = Wr k'`, flattened as the
/// shader's `array<vec2<f32>>`.
///
/// `kpts` is `[n, pos_dims]` in pixels (x, y, then scale and orientation when `pos_dims` is 4),
/// `wr` is `Wr.weight` `[32, pos_dims]`, `size` the image's (W, H). Only x and y are
/// normalized, as `normalize_keypoints` sees only them: `k' = (k − size/2) / (max(W, H)/2)`.
pub fn encode(kpts: &[f32], pos_dims: usize, wr: &[f32], size: [f32; 2]) -> Vec<f32> {
    assert!((2..=4).contains(&pos_dims), "pos_dims is 2 or 4");
    assert_eq!(kpts.len() % pos_dims, 0);
    assert_eq!(wr.len(), FREQS * pos_dims);
    let (w, h) = (size[0] as f64, size[1] as f64);
    let scale = w.max(h) / 2.0;
    let n = kpts.len() / pos_dims;
    let mut enc = vec![0f32; n * FREQS * 2];
    for i in 0..n {
        let mut k: Vec<f64> = kpts[i * pos_dims..(i + 1) * pos_dims]
            .iter()
            .map(|&v| v as f64)
            .collect();
        k[0] = (k[0] - w / 2.0) / scale;
        k[1] = (k[1] - h / 2.0) / scale;
        for j in 0..FREQS {
            let theta: f64 = (0..pos_dims)
                .map(|c| wr[j * pos_dims + c] as f64 * k[c])
                .sum();
            enc[(i * FREQS + j) * 2] = theta.cos() as f32;
            enc[(i * FREQS + j) * 2 + 1] = theta.sin() as f32;
        }
    }
    enc
}

/// Entry point `split`: `(q, k, v)`, each `[n, 256]`, from the interleaved `qkv [n, 768]`
/// and `enc` (as [`encode`] returns it).
///
/// `Wqkv(x).unflatten(-1, (heads, -1, 3))` puts feature `(h, d, t)` at `h·192 + d·3 + t`
/// (t = 0 q, 1 k, 2 v); head `h` lands at columns `h·64..` of each output. q and k are
/// rotated as `t·cos + rotate_half(t)·sin` with `rotate_half(a, b) = (−b, a)` on the pairs
/// (2j, 2j+1), which all turn by θ_j (`repeat_interleave(2)`); v is copied unrotated.
pub fn split(qkv: &[f32], enc: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let w = HEADS * HEAD_DIM;
    assert_eq!(qkv.len() % (3 * w), 0);
    let n = qkv.len() / (3 * w);
    assert_eq!(enc.len(), n * FREQS * 2);
    let (mut q, mut k, mut v) = (vec![0f32; n * w], vec![0f32; n * w], vec![0f32; n * w]);
    for i in 0..n {
        for h in 0..HEADS {
            // Feature t of head dimension d of head h, in the official unflatten order.
            let at = |d: usize, t: usize| qkv[i * 3 * w + h * HEAD_DIM * 3 + d * 3 + t] as f64;
            for j in 0..HEAD_DIM / 2 {
                let (cos, sin) = (
                    enc[(i * FREQS + j) * 2] as f64,
                    enc[(i * FREQS + j) * 2 + 1] as f64,
                );
                let (a, b) = (2 * j, 2 * j + 1);
                let dst = i * w + h * HEAD_DIM;
                for (t, out) in [(0, &mut q), (1, &mut k)] {
                    out[dst + a] = (at(a, t) * cos - at(b, t) * sin) as f32;
                    out[dst + b] = (at(b, t) * cos + at(a, t) * sin) as f32;
                }
                v[dst + a] = at(a, 2) as f32;
                v[dst + b] = at(b, 2) as f32;
            }
        }
    }
    (q, k, v)
}
