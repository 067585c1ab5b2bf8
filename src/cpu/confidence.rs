//! Reference of `shaders/matcher/confidence.wgsl`: lightglue.py `TokenConfidence` (eq. 9), the
//! matchability of the layer's assignment head (eq. 13), the pruning mask of
//! `get_pruning_mask` and the two counts behind `check_if_stop` and the pruning decision.
//!
//! Dot products and sigmoids in f64; the comparisons are then made on the f32 values the
//! shader stores, as those are what the official code compares.

/// State width.
const DIM: usize = 256;

/// The thresholds of one layer (the shader's `Params` without the counter index).
#[derive(Clone, Copy, Debug)]
pub struct Thresholds {
    /// Low-confidence points are kept too (early exit on), as `get_pruning_mask` does when
    /// token confidences exist.
    pub use_confidence: bool,
    /// λ_ℓ, the layer's confidence threshold.
    pub lambda: f32,
    /// Points are kept when σ(matchability) exceeds this (`1 − width_confidence`).
    pub keep_above: f32,
}

/// What the kernel writes for one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Confidence {
    /// `c_i = σ(w_c·x_i + b_c)`.
    pub conf: Vec<f32>,
    /// `s_i = σ(w_m·x_i + b_m)`.
    pub matchability: Vec<f32>,
    /// `s_i > keep_above`, or `c_i <= λ` when confidences are used; 1 kept, 0 pruned.
    pub keep: Vec<u32>,
    /// Points with `c_i < λ` (the exit test's unconfident count).
    pub unconfident: u32,
    /// Points kept.
    pub kept: u32,
}

/// `1 / (1 + e^−v)` in f64.
fn sigmoid(v: f64) -> f64 {
    1.0 / (1.0 + (-v).exp())
}

/// Entry point `main` over all `x.len() / 256` points of one image: `x` `[n, 256]`,
/// `w_conf` and `w_match` `[256]`, `biases` = (b_c, b_m).
pub fn confidence(
    x: &[f32],
    w_conf: &[f32],
    w_match: &[f32],
    biases: [f32; 2],
    t: Thresholds,
) -> Confidence {
    assert_eq!(x.len() % DIM, 0);
    assert_eq!(w_conf.len(), DIM);
    assert_eq!(w_match.len(), DIM);
    let n = x.len() / DIM;
    let dot = |row: &[f32], w: &[f32], b: f32| {
        row.iter()
            .zip(w)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum::<f64>()
            + b as f64
    };
    let mut out = Confidence {
        conf: Vec::with_capacity(n),
        matchability: Vec::with_capacity(n),
        keep: Vec::with_capacity(n),
        unconfident: 0,
        kept: 0,
    };
    for row in x.chunks_exact(DIM) {
        let c = sigmoid(dot(row, w_conf, biases[0])) as f32;
        let s = sigmoid(dot(row, w_match, biases[1])) as f32;
        let keep = s > t.keep_above || (t.use_confidence && c <= t.lambda);
        out.unconfident += (c < t.lambda) as u32;
        out.kept += keep as u32;
        out.conf.push(c);
        out.matchability.push(s);
        out.keep.push(keep as u32);
    }
    out
}
