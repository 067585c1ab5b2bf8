//! Reference of `shaders/matcher/linear.wgsl`.

/// `y[r, o] = Σ_k x[r, k] w[o, k] + b[o]`, accumulated in f64.
pub fn linear(x: &[f32], w: &[f32], b: Option<&[f32]>, inp: usize, out: usize) -> Vec<f32> {
    assert_eq!(w.len(), inp * out);
    let rows = x.len() / inp;
    let mut y = vec![0f32; rows * out];
    for r in 0..rows {
        let xr = &x[r * inp..(r + 1) * inp];
        for o in 0..out {
            let wr = &w[o * inp..(o + 1) * inp];
            let s: f64 = xr.iter().zip(wr).map(|(a, b)| *a as f64 * *b as f64).sum();
            y[r * out + o] = (s + b.map_or(0.0, |b| b[o] as f64)) as f32;
        }
    }
    y
}
