//! Reference of `shaders/matcher/mlp.wgsl`: the middle of the update MLP (lightglue.py
//! `SelfBlock.ffn` / `CrossBlock.ffn`), `LayerNorm(512, eps, affine)` then the exact GELU
//! `x · Φ(x) = x/2 · (1 + erf(x/√2))` (torch's default, not the tanh approximation).
//!
//! In f64 with an erf good to ~1e-15, so the shader's own erf (Abramowitz & Stegun 7.1.26,
//! |error| < 1.5e-7) is checked against the exact function rather than against itself.

/// Width of the hidden layer.
pub const HIDDEN: usize = 512;

/// `erf(x)` in f64: the Maclaurin series for |x| < 1.5 (its terms stay below 4, so little
/// cancels) and the continued fraction of `erfc` beyond, which 120 levels deep is exact to
/// f64 rounding there; |error| < 1e-15 (checked against Python's `math.erf`).
pub fn erf(x: f64) -> f64 {
    let a = x.abs();
    let r = if a < 1.5 {
        // erf(a) = 2/√π Σ_k (−1)^k a^(2k+1) / (k! (2k+1)).
        let (mut term, mut sum) = (a, a);
        for k in 1..200 {
            term *= -a * a / k as f64;
            let t = term / (2 * k + 1) as f64;
            sum += t;
            if t.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum * std::f64::consts::FRAC_2_SQRT_PI
    } else if a < 6.0 {
        // erfc(a) = e^(−a²)/√π · 1/(a + (1/2)/(a + 1/(a + (3/2)/(a + 2/(a + …))))),
        // evaluated from a deep enough tail.
        let mut t = a;
        for k in (1..=120).rev() {
            t = a + (k as f64 / 2.0) / t;
        }
        1.0 - (-a * a).exp() / (std::f64::consts::PI.sqrt() * t)
    } else {
        // erfc(6) < 2.2e-17: below f64's resolution next to 1.
        1.0
    };
    r.copysign(x)
}

/// The exact GELU, `x/2 · (1 + erf(x/√2))`.
pub fn gelu(x: f64) -> f64 {
    0.5 * x * (1.0 + erf(x * std::f64::consts::FRAC_1_SQRT_2))
}

/// Entry point `layernorm_gelu`: each 512-wide row of `h` becomes
/// `GELU((h − mean) / √(var + eps) · γ + β)` with the biased variance (as
/// `torch.nn.LayerNorm`); statistics in f64. Returns the new rows (the shader works in place).
pub fn layernorm_gelu(h: &[f32], gamma: &[f32], beta: &[f32], eps: f32) -> Vec<f32> {
    assert_eq!(h.len() % HIDDEN, 0);
    assert_eq!(gamma.len(), HIDDEN);
    assert_eq!(beta.len(), HIDDEN);
    let mut out = vec![0f32; h.len()];
    for (row, o) in h.chunks_exact(HIDDEN).zip(out.chunks_exact_mut(HIDDEN)) {
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / HIDDEN as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / HIDDEN as f64;
        let inv = 1.0 / (var + eps as f64).sqrt();
        for c in 0..HIDDEN {
            let y = (row[c] as f64 - mean) * inv * gamma[c] as f64 + beta[c] as f64;
            o[c] = gelu(y) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::erf;

    #[test]
    fn erf_matches_known_values() {
        // From Python's math.erf (correctly rounded to ~1 ulp).
        let known = [
            (0.0, 0.0),
            (0.1, 0.1124629160182849),
            (0.5, 0.5204998778130465),
            (1.4999, 0.9660932516622953),
            (1.5, 0.9661051464753108),
            (1.0, 0.8427007929497149),
            (2.0, 0.9953222650189527),
            (2.4999, 0.9995928300996666),
            (2.5, 0.999593047982555),
            (3.0, 0.9999779095030014),
            (4.0, 0.9999999845827421),
            (5.9, 0.9999999999999999),
        ];
        for (x, want) in known {
            for s in [1.0, -1.0] {
                let got = erf(s * x);
                assert!(
                    (got - s * want).abs() < 2e-15,
                    "erf({}) = {got}, want {}",
                    s * x,
                    s * want
                );
            }
        }
    }
}
