//! Reference of `shaders/matcher/per_point/self_attention.wgsl`: multi-head attention within one image
//! (lightglue.py `Attention`, i.e. `F.scaled_dot_product_attention`).
//!
//! The shader visits keys in blocks with an online softmax; the reference does the textbook
//! two-pass softmax (max first, then the normalized sum) in f64, so it checks the online
//! rescaling rather than repeating it.

/// Heads of the state.
const HEADS: usize = 4;
/// Width of one head.
const HEAD_DIM: usize = 64;

/// Entry point `main`: `out_i = Σ_j softmax_j(scale · q_i·k_j) v_j` per head, with `q`, `k`,
/// `v` and the result `[n, 256]` (head `h` at columns `h·64..`). LightGlue's scale is
/// `1/√64`; q and k come already rotated ([`super::rotary::split`]).
pub fn self_attention(q: &[f32], k: &[f32], v: &[f32], scale: f32) -> Vec<f32> {
    let w = HEADS * HEAD_DIM;
    assert_eq!(q.len() % w, 0);
    assert_eq!(q.len(), k.len());
    assert_eq!(q.len(), v.len());
    let n = q.len() / w;
    let mut out = vec![0f32; n * w];
    let mut s = vec![0f64; n];
    for h in 0..HEADS {
        let col = |x: &[f32], i: usize| -> Vec<f64> {
            x[i * w + h * HEAD_DIM..][..HEAD_DIM]
                .iter()
                .map(|&a| a as f64)
                .collect()
        };
        let keys: Vec<Vec<f64>> = (0..n).map(|j| col(k, j)).collect();
        let vals: Vec<Vec<f64>> = (0..n).map(|j| col(v, j)).collect();
        for i in 0..n {
            let qi = col(q, i);
            for (sj, kj) in s.iter_mut().zip(&keys) {
                *sj = scale as f64 * qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f64>();
            }
            // The maximum first, so exp never overflows (softmax is shift-invariant).
            let mx = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut acc = [0f64; HEAD_DIM];
            let mut l = 0f64;
            for (sj, vj) in s.iter().zip(&vals) {
                let e = (sj - mx).exp();
                l += e;
                for (a, b) in acc.iter_mut().zip(vj) {
                    *a += e * b;
                }
            }
            for (d, a) in acc.iter().enumerate() {
                out[i * w + h * HEAD_DIM + d] = (a / l) as f32;
            }
        }
    }
    out
}
