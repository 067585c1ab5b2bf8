//! References of `shaders/extract/disk/*.wgsl`: DISK's U-Net operations, resize and detection,
//! following the PyTorch / kornia code they port. Tensors are planar `[C][H][W]`.

/// `torch.nn.functional.conv2d(x, weight, bias, padding="same")` for odd square kernels:
/// `x` `[cin][h][w]`, `weight` `[cout][cin][k][k]`, accumulated in f64.
pub fn conv2d_same(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    weight: &[f32],
    bias: &[f32],
    k: usize,
) -> Vec<f32> {
    let cout = bias.len();
    assert_eq!(x.len(), cin * h * w);
    assert_eq!(weight.len(), cout * cin * k * k);
    let r = (k / 2) as isize;
    let mut out = vec![0f32; cout * h * w];
    let mut acc = vec![0f64; h * w];
    for o in 0..cout {
        acc.iter_mut().for_each(|a| *a = bias[o] as f64);
        for c in 0..cin {
            let plane = &x[c * h * w..(c + 1) * h * w];
            for ky in 0..k {
                for kx in 0..k {
                    let wv = weight[((o * cin + c) * k + ky) * k + kx] as f64;
                    let (dy, dx) = (ky as isize - r, kx as isize - r);
                    for y in 0..h {
                        let sy = y as isize + dy;
                        if sy < 0 || sy >= h as isize {
                            continue;
                        }
                        let row = &plane[sy as usize * w..(sy as usize + 1) * w];
                        let a = &mut acc[y * w..(y + 1) * w];
                        let x0 = (-dx).max(0) as usize;
                        let x1 = (w as isize - dx.max(0)).max(0) as usize;
                        for xx in x0..x1 {
                            a[xx] += wv * row[(xx as isize + dx) as usize] as f64;
                        }
                    }
                }
            }
        }
        for (d, a) in out[o * h * w..(o + 1) * h * w].iter_mut().zip(&acc) {
            *d = *a as f32;
        }
    }
    out
}

/// `torch.nn.InstanceNorm2d(c)` (no affine, biased variance, eps) then `torch.nn.PReLU(c)`,
/// per channel of `x` `[c][h][w]`; statistics in f64.
pub fn instance_norm_prelu(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    alpha: &[f32],
    eps: f32,
) -> Vec<f32> {
    assert_eq!(x.len(), c * h * w);
    assert_eq!(alpha.len(), c);
    let n = h * w;
    let mut out = vec![0f32; x.len()];
    for ch in 0..c {
        let plane = &x[ch * n..(ch + 1) * n];
        let mean = plane.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let var = plane
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        let rstd = 1.0 / (var + eps as f64).sqrt();
        for (o, &v) in out[ch * n..(ch + 1) * n].iter_mut().zip(plane) {
            let y = ((v as f64 - mean) * rstd) as f32;
            *o = if y >= 0.0 { y } else { alpha[ch] * y };
        }
    }
    out
}

/// `torch.nn.functional.avg_pool2d(x, 2)` of `[c][h][w]` (h, w even) → `[c][h/2][w/2]`.
pub fn avg_pool2(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let (h2, w2) = (h / 2, w / 2);
    let mut out = vec![0f32; c * h2 * w2];
    for ch in 0..c {
        for y in 0..h2 {
            for xx in 0..w2 {
                let at = |dy: usize, dx: usize| x[(ch * h + 2 * y + dy) * w + 2 * xx + dx];
                out[(ch * h2 + y) * w2 + xx] = (at(0, 0) + at(0, 1) + at(1, 0) + at(1, 1)) * 0.25;
            }
        }
    }
    out
}

/// Source indices and weights of one output coordinate of PyTorch's bilinear interpolation
/// with `align_corners=False` (`area_pixel_compute_source_index`,
/// `compute_indices_weights_linear`), in f32 as PyTorch computes them for f32 tensors.
pub fn linear_source(dst: usize, scale: f32, input: usize) -> (usize, usize, f32, f32) {
    let src = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
    let i0 = (src as usize).min(input - 1);
    let i1 = if i0 < input - 1 { i0 + 1 } else { i0 };
    let l1 = (src - i0 as f32).clamp(0.0, 1.0);
    (i0, i1, 1.0 - l1, l1)
}

/// `torch.nn.functional.interpolate(x, size=(h1, w1), mode="bilinear", align_corners=False)`
/// of `[c][h][w]`. `scale` overrides the per-axis source/destination ratios (y, x), as
/// `scale_factor` does (the U-Net's ×2 upsampling passes 0.5).
pub fn bilinear(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    h1: usize,
    w1: usize,
    scale: Option<(f32, f32)>,
) -> Vec<f32> {
    let (sy, sx) = scale.unwrap_or((h as f32 / h1 as f32, w as f32 / w1 as f32));
    let cols: Vec<_> = (0..w1).map(|x1| linear_source(x1, sx, w)).collect();
    let mut out = vec![0f32; c * h1 * w1];
    for ch in 0..c {
        for y1 in 0..h1 {
            let (y0, y1s, hy0, hy1) = linear_source(y1, sy, h);
            let r0 = &x[(ch * h + y0) * w..][..w];
            let r1 = &x[(ch * h + y1s) * w..][..w];
            for (x1, &(x0, x1s, wx0, wx1)) in cols.iter().enumerate() {
                out[(ch * h1 + y1) * w1 + x1] =
                    hy0 * (wx0 * r0[x0] + wx1 * r0[x1s]) + hy1 * (wx0 * r1[x0] + wx1 * r1[x1s]);
            }
        }
    }
    out
}

/// The U-Net's `F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)`.
pub fn upsample2(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    bilinear(x, c, h, w, 2 * h, 2 * w, Some((0.5, 0.5)))
}

/// The size (w, h) `kornia.geometry.transform.resize(img, side_len, side="long")` gives a
/// `w × h` image: the long side becomes `side_len`, the other is truncated, computed in f64 as
/// Python does.
///
/// A literal port of kornia's `_side_to_image_size(side_size, aspect_ratio, side)` (which
/// returns (h, w), with `aspect_ratio = w / h`), kept independent of the production copy in
/// `src/extract/disk` so the DISK tests compare two implementations.
pub fn resized_size(w: u32, h: u32, side_len: u32) -> (u32, u32) {
    let aspect_ratio = w as f64 / h as f64;
    let side_size = side_len as f64;
    let short = false; // side == "long"
                       // `if (side == "short") ^ (aspect_ratio < 1.0): return side_size, int(side_size * aspect_ratio)`
    let (h1, w1) = if short ^ (aspect_ratio < 1.0) {
        (side_size, (side_size * aspect_ratio).trunc())
    } else {
        // `return int(side_size / aspect_ratio), side_size`
        ((side_size / aspect_ratio).trunc(), side_size)
    };
    (w1 as u32, h1 as u32)
}

/// kornia's antialiasing blur of one axis downscaled by `factor` (= in / out), as `resize`
/// computes it: `sigma = max((factor − 1) / 2, 0.001)`, kernel size
/// `int(max(2 · 2 · sigma, 3))` made odd. Returns `(sigma, kernel size)`.
pub fn antialias_sigma(factor: f64) -> (f32, usize) {
    let sigma = f64::max((factor - 1.0) / 2.0, 0.001);
    let mut ks = f64::max(2.0 * 2.0 * sigma, 3.0) as usize;
    // "Make sure it is odd".
    if ks.is_multiple_of(2) {
        ks += 1;
    }
    (sigma as f32, ks)
}

/// `kornia.filters.get_gaussian_kernel1d(ks, sigma)` in f32: kornia's `gaussian`,
/// `x = arange(ks) − ks // 2` (shifted by ½ for even `ks`), `exp(−x² / (2σ²))`, normalized to
/// sum 1.
pub fn gaussian_kernel1d(ks: usize, sigma: f32) -> Vec<f32> {
    let half = (ks / 2) as f32;
    let shift = if ks.is_multiple_of(2) { 0.5 } else { 0.0 };
    let gauss: Vec<f32> = (0..ks)
        .map(|i| i as f32 - half + shift)
        .map(|x| (-x.powi(2) / (2.0 * sigma.powi(2))).exp())
        .collect();
    let sum: f32 = gauss.iter().sum();
    gauss.iter().map(|g| g / sum).collect()
}

/// PyTorch's "reflect" padding index (the edge is not repeated).
pub fn reflect(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let mut i = i.rem_euclid(period);
    if i >= n as isize {
        i = period - i;
    }
    i as usize
}

/// Separable blur of `[c][h][w]` with reflect borders: rows with `kx`, then columns with `ky`.
pub fn blur(x: &[f32], c: usize, h: usize, w: usize, ky: &[f32], kx: &[f32]) -> Vec<f32> {
    let (rx, ry) = ((kx.len() / 2) as isize, (ky.len() / 2) as isize);
    let mut tmp = vec![0f32; x.len()];
    for ch in 0..c {
        for y in 0..h {
            for xx in 0..w {
                let mut s = 0f32;
                for (k, &wk) in kx.iter().enumerate() {
                    s += wk * x[(ch * h + y) * w + reflect(xx as isize + k as isize - rx, w)];
                }
                tmp[(ch * h + y) * w + xx] = s;
            }
        }
    }
    let mut out = vec![0f32; x.len()];
    for ch in 0..c {
        for y in 0..h {
            for xx in 0..w {
                let mut s = 0f32;
                for (k, &wk) in ky.iter().enumerate() {
                    s += wk * tmp[(ch * h + reflect(y as isize + k as isize - ry, h)) * w + xx];
                }
                out[(ch * h + y) * w + xx] = s;
            }
        }
    }
    out
}

/// `kornia.geometry.transform.resize(x, (h1, w1), antialias=True)` of `[c][h][w]`: a
/// Gaussian blur when an axis is downscaled, then bilinear interpolation.
pub fn resize(x: &[f32], c: usize, h: usize, w: usize, h1: usize, w1: usize) -> Vec<f32> {
    let (fy, fx) = (h as f64 / h1 as f64, w as f64 / w1 as f64);
    let blurred;
    let src = if fy.max(fx) > 1.0 {
        let (sy, ky) = antialias_sigma(fy);
        let (sx, kx) = antialias_sigma(fx);
        let ky = if h == 1 { 1 } else { ky };
        let kx = if w == 1 { 1 } else { kx };
        blurred = blur(
            x,
            c,
            h,
            w,
            &gaussian_kernel1d(ky, sy),
            &gaussian_kernel1d(kx, sx),
        );
        &blurred[..]
    } else {
        x
    };
    bilinear(src, c, h, w, h1, w1, None)
}

/// kornia's `nms2d(heatmap, (k, k), mask_only=True) & (heatmap > threshold)` on `[h][w]`
/// (with PyTorch's comparisons: a NaN is never greater):
/// strict maxima of the `k × k` window (which reaches `(k−1)/2` before and `k/2` after), never
/// within that distance of the border.
#[allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "NaN compares as PyTorch's `>` does"
)]
pub fn nms(heat: &[f32], h: usize, w: usize, k: usize, threshold: f32) -> Vec<bool> {
    let (before, after) = ((k - 1) / 2, k / 2);
    let mut keep = vec![false; h * w];
    for y in before..h.saturating_sub(after) {
        for x in before..w.saturating_sub(after) {
            let v = heat[y * w + x];
            if !(v > threshold) {
                continue;
            }
            let mut strict = true;
            'window: for yy in y - before..=y + after {
                for xx in x - before..=x + after {
                    if (yy, xx) != (y, x) && !(v > heat[yy * w + xx]) {
                        strict = false;
                        break 'window;
                    }
                }
            }
            keep[y * w + x] = strict;
        }
    }
    keep
}

/// kornia's `heatmap_to_keypoints` selection: the raster indices of the `n` largest maxima
/// (all when there are at most `n`), ties at the cut taken in raster order, listed in
/// raster order.
pub fn top_k(heat: &[f32], keep: &[bool], n: Option<usize>) -> Vec<usize> {
    let flat: Vec<usize> = (0..heat.len()).filter(|&i| keep[i]).collect();
    let Some(n) = n.filter(|&n| n < flat.len()) else {
        return flat;
    };
    if n == 0 {
        return Vec::new();
    }
    let mut scores: Vec<f32> = flat.iter().map(|&i| heat[i]).collect();
    scores.sort_by(|a, b| b.total_cmp(a));
    let threshold = scores[n - 1];
    let above = flat.iter().filter(|&&i| heat[i] > threshold).count();
    let mut ties = n - above;
    flat.into_iter()
        .filter(|&i| {
            let v = heat[i];
            if v > threshold {
                true
            } else if v == threshold && ties > 0 {
                ties -= 1;
                true
            } else {
                false
            }
        })
        .collect()
}

/// `F.normalize(v, dim=-1)` of each `dim`-wide row: `v / max(‖v‖, 1e-12)`.
pub fn l2_normalize_rows(v: &mut [f32], dim: usize) {
    for row in v.chunks_exact_mut(dim) {
        let norm = row
            .iter()
            .map(|&x| x as f64 * x as f64)
            .sum::<f64>()
            .sqrt()
            .max(1e-12);
        row.iter_mut().for_each(|x| *x = (*x as f64 / norm) as f32);
    }
}
