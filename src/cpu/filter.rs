//! Reference of `shaders/matcher/filter.wgsl`: lightglue.py `filter_matches` (mutual argmax of `P`,
//! kept when `exp(max) > threshold`) over the surviving points, scattered back to original
//! point indices through the index maps of pruning (official `ind0` / `ind1`).
//!
//! Semantics, with `arg0` / `arg1` the row / column argmaxes over the survivors and `max0`
//! image 0's row max of `P`:
//! - `mutual0[i] = arg1[arg0[i]] == i`, `scores0[i] = exp(max0[i])` if mutual, else 0;
//! - `matches0[i] = ind1[arg0[i]]` if mutual and `scores0[i] > th`, else −1;
//! - image 1 likewise through `arg1`, its score being its partner row's (`mscores0[m1]`):
//!   the official `valid1 = mutual1 & valid0[m1]` reduces to that same test.
//!
//! Scores are `exp` in f64, rounded to f32 as the outputs are stored.

/// Entry point `init`: every one of the `n_orig` original points unmatched (−1, score 0),
/// so pruned points, which no filter invocation visits, stay unmatched.
pub fn init(n_orig: usize) -> (Vec<i32>, Vec<f32>) {
    (vec![-1; n_orig], vec![0.0; n_orig])
}

/// The score `exp(max0)` the filter keeps for a mutual match.
fn exp_score(max0: f32) -> f64 {
    (max0 as f64).exp()
}

/// Entry point `filter` for image `side`'s `arg_self.len()` survivors: point `k`'s partner
/// is `arg_self[k]` (a survivor of the other image), mutual when `arg_other[partner] == k`;
/// its score is image 0's row max at the pair's image-0 point (`k` on side 0, the partner on
/// side 1). Writes `(matches, scores)` at the original index `ind_self[k]`; a match names
/// the partner's original index `ind_other[partner]`.
pub fn filter(
    side: usize,
    (arg_self, arg_other): (&[u32], &[u32]),
    max0: &[f32],
    (ind_self, ind_other): (&[u32], &[u32]),
    threshold: f32,
    (matches, scores): (&mut [i32], &mut [f32]),
) {
    assert!(side < 2);
    for (k, &other) in arg_self.iter().enumerate() {
        let other = other as usize;
        let mutual = arg_other[other] as usize == k;
        let row = if side == 0 { k } else { other };
        let s = if mutual { exp_score(max0[row]) } else { 0.0 };
        let o = ind_self[k] as usize;
        scores[o] = s as f32;
        matches[o] = if mutual && s > threshold as f64 {
            ind_other[other] as i32
        } else {
            -1
        };
    }
}
