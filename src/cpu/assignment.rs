//! Reference of `shaders/matcher/per_point/assignment.wgsl`: the double log-softmax assignment of lightglue.py
//! (`MatchAssignment`, `sigmoid_log_double_softmax`),
//!
//! `P_ij = log_softmax_j(S)_ij + log_softmax_i(S)_ij + logσ(z0_i) + logσ(z1_j)`,
//!
//! and the per-row and per-column max/argmax of `P` that `filter_matches` needs. The
//! similarity arrives, as in the shader, in chunks of `R` rows of image 0 (`[R, N]`), so the
//! column statistics (log-sum-exp, max/argmax) carry a state between chunks; calling the
//! column functions once with the whole `S` (first and last chunk) is the plain oracle.
//! Log-sum-exps and scores are in f64, with the max taken before the exponentials.

/// `logσ(x) = min(x, 0) − ln(1 + e^−|x|)`, torch's stable `logsigmoid`, in f64.
pub fn log_sigmoid(x: f64) -> f64 {
    x.min(0.0) - (-x.abs()).exp().ln_1p()
}

/// Entry point `row_lse_pass`: `ln Σ_j exp(S_ij)` of each of the chunk's `rows` rows
/// (`sim` `[rows, n]`); row `r` is row `i0 + r` of image 0. Complete per chunk.
pub fn row_lse(sim: &[f32], rows: usize, n: usize) -> Vec<f64> {
    assert_eq!(sim.len(), rows * n);
    (0..rows)
        .map(|r| {
            let s = &sim[r * n..(r + 1) * n];
            let mx = s
                .iter()
                .map(|&v| v as f64)
                .fold(f64::NEG_INFINITY, f64::max);
            mx + s.iter().map(|&v| (v as f64 - mx).exp()).sum::<f64>().ln()
        })
        .collect()
}

/// The column log-sum-exp carried between chunks: the shader's `col_lse` (running max while
/// chunks come) and `col_sum` (running `Σ exp(S − max)`).
#[derive(Clone, Debug)]
pub struct ColLse {
    /// Running max per column.
    pub max: Vec<f64>,
    /// Running sum of `exp(S − max)` per column.
    pub sum: Vec<f64>,
}

impl ColLse {
    /// The state before the first chunk of `n` columns.
    pub fn new(n: usize) -> Self {
        Self {
            max: vec![f64::NEG_INFINITY; n],
            sum: vec![0.0; n],
        }
    }
}

/// Entry point `col_lse_pass` for one chunk (`sim` `[rows, n]`): folds the chunk into
/// `state` (rescaling the carried sum once to the new max, as the shader) and on the `last`
/// chunk returns `ln Σ_i exp(S_ij)` per column.
pub fn col_lse(
    state: &mut ColLse,
    sim: &[f32],
    rows: usize,
    first: bool,
    last: bool,
) -> Option<Vec<f64>> {
    let n = state.max.len();
    assert_eq!(sim.len(), rows * n);
    if first {
        *state = ColLse::new(n);
    }
    for j in 0..n {
        let s = |r: usize| sim[r * n + j] as f64;
        let mb = (0..rows).map(s).fold(state.max[j], f64::max);
        let mut sum = state.sum[j] * (state.max[j] - mb).exp();
        sum += (0..rows).map(|r| (s(r) - mb).exp()).sum::<f64>();
        state.max[j] = mb;
        state.sum[j] = sum;
    }
    last.then(|| {
        state
            .max
            .iter()
            .zip(&state.sum)
            .map(|(m, s)| m + s.ln())
            .collect()
    })
}

/// `P_ij` from `S_ij`, the row and column log-sum-exps and the matchability logits, summed in
/// the official order: `(log_softmax rows + log_softmax cols) + (logσ z0 + logσ z1)`.
pub fn score(s: f32, row_lse: f64, col_lse: f64, z0: f32, z1: f32) -> f64 {
    let s = s as f64;
    ((s - row_lse) + (s - col_lse)) + (log_sigmoid(z0 as f64) + log_sigmoid(z1 as f64))
}

/// Entry point `row_max_pass` for one chunk: `(max_j P_ij, argmax_j)` of rows
/// `i0..i0 + rows`. Ties keep the lowest `j` (a strict `>` scan from j = 0), as torch's CPU
/// argmax and the shader. `row_lse` and `z0` are over all of image 0, `col_lse` and `z1`
/// over image 1. An empty row gives `(−∞, 0)` (the shader: `(−1e30, 0)`).
pub fn row_max(
    sim: &[f32],
    rows: usize,
    i0: usize,
    (row_lse, col_lse): (&[f64], &[f64]),
    (z0, z1): (&[f32], &[f32]),
) -> Vec<(f64, u32)> {
    let n = col_lse.len();
    assert_eq!(sim.len(), rows * n);
    (0..rows)
        .map(|r| {
            let i = i0 + r;
            let mut best = (f64::NEG_INFINITY, 0u32);
            for j in 0..n {
                let v = score(sim[r * n + j], row_lse[i], col_lse[j], z0[i], z1[j]);
                if v > best.0 {
                    best = (v, j as u32);
                }
            }
            best
        })
        .collect()
}

/// Entry point `col_max_pass` for one chunk: folds rows `i0..i0 + rows` into the running
/// `(max_i P_ij, argmax_i)` of every column (`best`, `[n]`; reset on the `first` chunk).
/// Ties keep the lowest `i`: within a chunk by the strict `>` scan, across chunks because a
/// later chunk must beat the carried max strictly.
pub fn col_max(
    best: &mut [(f64, u32)],
    sim: &[f32],
    (rows, i0): (usize, usize),
    (row_lse, col_lse): (&[f64], &[f64]),
    (z0, z1): (&[f32], &[f32]),
    first: bool,
) {
    let n = col_lse.len();
    assert_eq!(best.len(), n);
    assert_eq!(sim.len(), rows * n);
    if first {
        best.fill((f64::NEG_INFINITY, 0));
    }
    for (j, b) in best.iter_mut().enumerate() {
        for r in 0..rows {
            let i = i0 + r;
            let v = score(sim[r * n + j], row_lse[i], col_lse[j], z0[i], z1[j]);
            if v > b.0 {
                *b = (v, i as u32);
            }
        }
    }
}

/// Entry point `scores_pass` over the whole `S` (`[m, n]`): the official `[m+1, n+1]`
/// log-assignment, `P` with the dustbins: column `n` of row `i` is `logσ(−z0_i)`, row `m`
/// holds `logσ(−z1_j)`, the corner is 0.
pub fn scores(sim: &[f32], row_lse: &[f64], col_lse: &[f64], z0: &[f32], z1: &[f32]) -> Vec<f64> {
    let (m, n) = (row_lse.len(), col_lse.len());
    assert_eq!(sim.len(), m * n);
    let w = n + 1;
    let mut out = vec![0f64; (m + 1) * w];
    for i in 0..m {
        for j in 0..n {
            out[i * w + j] = score(sim[i * n + j], row_lse[i], col_lse[j], z0[i], z1[j]);
        }
        out[i * w + n] = log_sigmoid(-(z0[i] as f64));
    }
    for j in 0..n {
        out[m * w + j] = log_sigmoid(-(z1[j] as f64));
    }
    out
}
