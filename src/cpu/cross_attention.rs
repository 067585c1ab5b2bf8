//! Reference of `shaders/matcher/per_point/cross_attention.wgsl`: both messages of bidirectional
//! cross-attention (lightglue.py `CrossBlock`) from one similarity `S [4, M, N]`, taken, as the
//! shader takes it, one chunk of `R` rows of image 0 at a time (`S` chunk `[4, R, N]`).
//!
//! `rows` is complete per chunk (a row sees all of image 1). `cols` is a softmax over image
//! 0, i.e. over all chunks, so it carries a running state between chunks exactly as the
//! shader's `col_stats` / `col_acc` do: the running max, the sum of `exp(S − max)` and the
//! weighted sum of `v0`, rescaled when a chunk raises the max. Everything is in f64: calling
//! [`cols`] once with the whole `S` (one chunk, first and last) is the plain two-pass softmax,
//! the oracle for any chunking.

/// Heads of the state.
pub const HEADS: usize = 4;
/// Width of one head.
pub const HEAD_DIM: usize = 64;
const W: usize = HEADS * HEAD_DIM;

/// `S[h, i, j] = scale · qk0_i·qk1_j` over head `h`'s 64 columns (the product
/// `linear.wgsl` computes; LightGlue's scale is `1/8`), as `[4, M, N]`, accumulated in f64.
pub fn similarity(qk0: &[f32], qk1: &[f32], scale: f32) -> Vec<f32> {
    let (m, n) = (qk0.len() / W, qk1.len() / W);
    let mut s = vec![0f32; HEADS * m * n];
    for h in 0..HEADS {
        for i in 0..m {
            let a = &qk0[i * W + h * HEAD_DIM..][..HEAD_DIM];
            for j in 0..n {
                let b = &qk1[j * W + h * HEAD_DIM..][..HEAD_DIM];
                let d: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
                s[(h * m + i) * n + j] = (scale as f64 * d) as f32;
            }
        }
    }
    s
}

/// Rows `i0..i0 + rows` of the full `[4, M, N]` similarity, as the chunk `[4, rows, N]`
/// the kernels read.
pub fn chunk(sim: &[f32], m: usize, n: usize, i0: usize, rows: usize) -> Vec<f32> {
    assert_eq!(sim.len(), HEADS * m * n);
    let mut c = Vec::with_capacity(HEADS * rows * n);
    for h in 0..HEADS {
        c.extend_from_slice(&sim[(h * m + i0) * n..][..rows * n]);
    }
    c
}

/// Entry point `rows` (image 0 ← 1): `m0_i = Σ_j softmax_j(S_ij) v1_j` per head for the
/// chunk's `rows` rows; `sim` is the chunk `[4, rows, n]`, `v1` `[n, 256]`. Returns the
/// chunk's rows of `m0`, `[rows, 256]` (the shader writes them at row `i0`).
pub fn rows(sim: &[f32], rows: usize, n: usize, v1: &[f32]) -> Vec<f32> {
    assert_eq!(sim.len(), HEADS * rows * n);
    assert_eq!(v1.len(), n * W);
    let mut out = vec![0f32; rows * W];
    for h in 0..HEADS {
        for r in 0..rows {
            let s = &sim[(h * rows + r) * n..][..n];
            // The max first: softmax is shift-invariant and exp cannot overflow then.
            let mx = s
                .iter()
                .map(|&v| v as f64)
                .fold(f64::NEG_INFINITY, f64::max);
            let mut acc = [0f64; HEAD_DIM];
            let mut l = 0f64;
            for (j, &sj) in s.iter().enumerate() {
                let e = (sj as f64 - mx).exp();
                l += e;
                for (d, a) in acc.iter_mut().enumerate() {
                    *a += e * v1[j * W + h * HEAD_DIM + d] as f64;
                }
            }
            for (d, a) in acc.iter().enumerate() {
                out[r * W + h * HEAD_DIM + d] = (a / l) as f32;
            }
        }
    }
    out
}

/// The column softmax carried between chunks: the shader's `col_stats [4, N]` (running max,
/// running sum) and `col_acc [4, N, 64]` (running `Σ_i exp(S_ij − max) v0_i`), in f64.
#[derive(Clone, Debug)]
pub struct ColState {
    /// Points of image 1.
    pub n: usize,
    /// `(max, sum)` per head and column, `[4, n]`.
    pub stats: Vec<(f64, f64)>,
    /// Unnormalized message per head and column, `[4, n, 64]`.
    pub acc: Vec<f64>,
}

impl ColState {
    /// The state before the first chunk: max −∞ (nothing seen), sum and message 0.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            stats: vec![(f64::NEG_INFINITY, 0.0); HEADS * n],
            acc: vec![0.0; HEADS * n * HEAD_DIM],
        }
    }
}

/// Entry point `cols` (image 1 ← 0) for one chunk: folds rows `i0..i0 + rows` of image 0
/// into `state` and, on the `last` chunk, returns `m1 = softmax_i(S)ᵀ v0`, `[n, 256]`.
///
/// As the shader: `first` restarts the state; the chunk's column max `mb` is taken over the
/// carried max and the chunk first, the carried sum and message are rescaled once by
/// `exp(max − mb)`, then the chunk's `exp(S − mb)` are added. `sim` is the chunk
/// `[4, rows, n]`, `v0` all of image 0 `[M, 256]`.
pub fn cols(
    state: &mut ColState,
    sim: &[f32],
    rows: usize,
    i0: usize,
    v0: &[f32],
    first: bool,
    last: bool,
) -> Option<Vec<f32>> {
    let n = state.n;
    assert_eq!(sim.len(), HEADS * rows * n);
    assert!(v0.len() >= (i0 + rows) * W);
    if first {
        *state = ColState::new(n);
    }
    for h in 0..HEADS {
        for j in 0..n {
            let s = |r: usize| sim[(h * rows + r) * n + j] as f64;
            let (m, mut l) = state.stats[h * n + j];
            let acc = &mut state.acc[(h * n + j) * HEAD_DIM..][..HEAD_DIM];
            let mb = (0..rows).map(s).fold(m, f64::max);
            // exp(−∞) = 0 clears nothing on the first chunk: l and acc are 0 there.
            let corr = (m - mb).exp();
            l *= corr;
            acc.iter_mut().for_each(|a| *a *= corr);
            for r in 0..rows {
                let e = (s(r) - mb).exp();
                l += e;
                for (d, a) in acc.iter_mut().enumerate() {
                    *a += e * v0[(i0 + r) * W + h * HEAD_DIM + d] as f64;
                }
            }
            state.stats[h * n + j] = (mb, l);
        }
    }
    last.then(|| {
        let mut out = vec![0f32; n * W];
        for h in 0..HEADS {
            for j in 0..n {
                let l = state.stats[h * n + j].1;
                for d in 0..HEAD_DIM {
                    out[j * W + h * HEAD_DIM + d] =
                        (state.acc[(h * n + j) * HEAD_DIM + d] / l) as f32;
                }
            }
        }
        out
    })
}
