//! References of `shaders/extract/aliked/{deform,dkd,sddh}.wgsl`: ALIKED's deformable
//! convolution, keypoint detection (DKD) and descriptor head (SDDH), following the authors'
//! `aliked.py` (as LightGlue ships it) and torchvision's `deform_conv2d`. Tensors are planar
//! `[C][H][W]`; positions are computed in f32 where the official code rounds them (they
//! decide which pixels are read), sums and interpolation in f64.

use crate::extract::aliked::weights::SddhWeights;

/// torchvision's `bilinear_interpolate` (`ops/cpu/deform_conv2d_kernel.cpp`) of plane `p`
/// (`h × w`) at (y, x): 0 unless −1 < y < h and −1 < x < w, corners outside the plane read 0.
pub fn deform_bilinear(p: &[f32], h: usize, w: usize, y: f32, x: f32) -> f64 {
    let (hi, wi) = (h as f32, w as f32);
    if y <= -1.0 || hi <= y || x <= -1.0 || wi <= x {
        return 0.0;
    }
    let (y, x) = (y as f64, x as f64);
    let (y0, x0) = (y.floor(), x.floor());
    let (ly, lx) = (y - y0, x - x0);
    let at = |yy: f64, xx: f64| -> f64 {
        if yy < 0.0 || xx < 0.0 || yy > h as f64 - 1.0 || xx > w as f64 - 1.0 {
            0.0
        } else {
            p[yy as usize * w + xx as usize] as f64
        }
    };
    (1.0 - ly) * (1.0 - lx) * at(y0, x0)
        + (1.0 - ly) * lx * at(y0, x0 + 1.0)
        + ly * (1.0 - lx) * at(y0 + 1.0, x0)
        + ly * lx * at(y0 + 1.0, x0 + 1.0)
}

/// The column matrix of `torchvision.ops.deform_conv2d` (3×3, stride 1, padding 1, one
/// offset group, no mask) of `x` `[cin][h][w]` moved by `offset` `[18][h][w]` (tap
/// `t = 3·ky + kx` moves by (dy, dx) = channels (2t, 2t + 1)), each offset first clamped to
/// ±`max_offset` (`DeformableConv2d`'s clamp; `f32::INFINITY` for the bare operator):
/// `[cin · 9 + t][h][w]`, what `deform.wgsl`'s `sample` writes. The sampling position is
/// torchvision's `(y − 1 + ky) + dy` in f32.
pub fn deform_columns(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    offset: &[f32],
    max_offset: f32,
) -> Vec<f32> {
    assert_eq!(x.len(), cin * h * w);
    assert_eq!(offset.len(), 18 * h * w);
    let n = h * w;
    let mut cols = vec![0f32; cin * 9 * n];
    for c in 0..cin {
        let plane = &x[c * n..(c + 1) * n];
        for t in 0..9 {
            let (ky, kx) = (t / 3, t % 3);
            for y in 0..h {
                for xx in 0..w {
                    let px = y * w + xx;
                    let dy = offset[2 * t * n + px].clamp(-max_offset, max_offset);
                    let dx = offset[(2 * t + 1) * n + px].clamp(-max_offset, max_offset);
                    let sy = (y as f32 - 1.0 + ky as f32) + dy;
                    let sx = (xx as f32 - 1.0 + kx as f32) + dx;
                    cols[(c * 9 + t) * n + px] = deform_bilinear(plane, h, w, sy, sx) as f32;
                }
            }
        }
    }
    cols
}

/// `torchvision.ops.deform_conv2d(x, offset, weight, bias=None, padding=(1, 1))` of `x`
/// `[cin][h][w]` with 3×3 `weight` `[cout][cin][3][3]` and `offset` `[18][h][w]` (clamped
/// to ±`max_offset` first, see [`deform_columns`]): `[cout][h][w]`, sums in f64.
pub fn deform_conv2d(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    offset: &[f32],
    weight: &[f32],
    max_offset: f32,
) -> Vec<f32> {
    let cout = weight.len() / (cin * 9);
    assert_eq!(weight.len(), cout * cin * 9);
    let n = h * w;
    // Sampled in f64 here (the columns above round to f32, as the GPU's do).
    let mut out = vec![0f32; cout * n];
    for y in 0..h {
        for xx in 0..w {
            let px = y * w + xx;
            let mut cols = vec![0f64; cin * 9];
            for c in 0..cin {
                let plane = &x[c * n..(c + 1) * n];
                for t in 0..9 {
                    let dy = offset[2 * t * n + px].clamp(-max_offset, max_offset);
                    let dx = offset[(2 * t + 1) * n + px].clamp(-max_offset, max_offset);
                    let sy = (y as f32 - 1.0 + (t / 3) as f32) + dy;
                    let sx = (xx as f32 - 1.0 + (t % 3) as f32) + dx;
                    cols[c * 9 + t] = deform_bilinear(plane, h, w, sy, sx);
                }
            }
            for o in 0..cout {
                let row = &weight[o * cin * 9..(o + 1) * cin * 9];
                let s: f64 = row.iter().zip(&cols).map(|(&a, &b)| a as f64 * b).sum();
                out[o * n + px] = s as f32;
            }
        }
    }
    out
}

/// The official `DeformableConv2d` (kernel 3, padding 1, mask False, no bias) forward:
/// `offset_conv` (3×3, `offset_weight` `[18][cin][3][3]`, `offset_bias` `[18]`), its output
/// clamped to ±max(h, w)/4, then [`deform_conv2d`] with `weight`. Returns (the clamped
/// offsets, the output).
pub fn deformable_conv2d(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    offset_weight: &[f32],
    offset_bias: &[f32],
    weight: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let max_offset = h.max(w) as f32 / 4.0;
    let mut offset = super::disk::conv2d_same(x, cin, h, w, offset_weight, offset_bias, 3);
    offset
        .iter_mut()
        .for_each(|v| *v = v.clamp(-max_offset, max_offset));
    let out = deform_conv2d(x, cin, h, w, &offset, weight, f32::INFINITY);
    (offset, out)
}

/// `max_pool2d(m, 2r + 1, stride 1, padding r)` of `[h][w]` (−∞ padding: the window is
/// clipped to the map).
fn max_pool(m: &[f32], h: usize, w: usize, r: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for y in 0..h {
        for x in 0..w {
            let mut v = f32::NEG_INFINITY;
            for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                    v = v.max(m[yy * w + xx]);
                }
            }
            out[y * w + x] = v;
        }
    }
    out
}

/// The official `simple_nms(scores, r)` of `[h][w]`: maxima of the (2r + 1)² window (ties
/// all kept), then twice: zero every score within reach of a maximum and add the maxima of
/// what is left outside the suppressed area. Returns `where(max_mask, scores, 0)`.
pub fn simple_nms(scores: &[f32], h: usize, w: usize, r: usize) -> Vec<f32> {
    assert_eq!(scores.len(), h * w);
    let pooled = max_pool(scores, h, w, r);
    let mut max_mask: Vec<bool> = scores.iter().zip(&pooled).map(|(a, b)| a == b).collect();
    for _ in 0..2 {
        let as_f: Vec<f32> = max_mask.iter().map(|&m| m as u8 as f32).collect();
        let supp: Vec<bool> = max_pool(&as_f, h, w, r).iter().map(|&v| v > 0.0).collect();
        let supp_scores: Vec<f32> = scores
            .iter()
            .zip(&supp)
            .map(|(&s, &m)| if m { 0.0 } else { s })
            .collect();
        let pooled = max_pool(&supp_scores, h, w, r);
        for i in 0..h * w {
            let new_max = supp_scores[i] == pooled[i];
            max_mask[i] |= new_max && !supp[i];
        }
    }
    scores
        .iter()
        .zip(&max_mask)
        .map(|(&s, &m)| if m { s } else { 0.0 })
        .collect()
}

/// What [`dkd`] returns for one map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DkdOutput {
    /// The selected pixels (raster index `y·w + x`), in the official order.
    pub indices: Vec<usize>,
    /// Keypoints in the map's pixels, `[x, y]` = pixel + soft-argmax residual.
    pub keypoints: Vec<[f64; 2]>,
    /// Keypoints in [−1, 1]: `xy / (w − 1, h − 1) · 2 − 1`.
    pub kpts_norm: Vec<[f32; 2]>,
    /// The score map sampled at each keypoint (grid_sample, bilinear, align_corners=True,
    /// zeros).
    pub kptscores: Vec<f32>,
    /// The threshold used: `threshold`, or the map's mean when nothing passed it.
    pub threshold: f32,
}

/// The official `DKD(radius=r, top_k=-1, scores_th=threshold > 0, n_limit).forward` on a
/// `[h][w]` score map (sub_pixel, no image_size):
/// - [`simple_nms`], then the r-pixel border zeroed;
/// - candidates: NMS scores strictly above `threshold` (f32, as torch compares a float32
///   tensor with a Python float); when there is none, above the map's mean;
/// - more than `n_limit`: sorted by the raw score, highest first, the first `n_limit` kept
///   (ties in raster order: a stable sort; torch's does not promise one), else raster order;
/// - the soft-argmax over the (2r + 1)² window (`nn.Unfold` with zero padding),
///   temperature 0.1, residual `Σ e·(dx, dy) / Σ e`;
/// - the keypoint's score by `grid_sample(bilinear, align_corners=True)`, zeros outside.
pub fn dkd(
    scores: &[f32],
    h: usize,
    w: usize,
    r: usize,
    threshold: f32,
    n_limit: usize,
) -> DkdOutput {
    assert_eq!(scores.len(), h * w);
    let mut nms = simple_nms(scores, h, w, r);
    for y in 0..h {
        for x in 0..w {
            if y < r || x < r || y + r >= h || x + r >= w {
                nms[y * w + x] = 0.0;
            }
        }
    }
    let above = |th: f32| -> Vec<usize> { (0..h * w).filter(|&i| nms[i] > th).collect() };
    let mut th = threshold;
    let mut indices = above(th);
    if indices.is_empty() {
        let mean = scores.iter().map(|&v| v as f64).sum::<f64>() / (h * w) as f64;
        th = mean as f32;
        indices = above(th);
    }
    if indices.len() > n_limit {
        // Stable: equal scores stay in raster order.
        indices.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
        indices.truncate(n_limit);
    }
    let at = |x: isize, y: isize| -> f64 {
        match x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            true => scores[y as usize * w + x as usize] as f64,
            false => 0.0,
        }
    };
    let ri = r as isize;
    let wh = [(w - 1) as f64, (h - 1) as f64];
    let mut out = DkdOutput {
        threshold: th,
        ..Default::default()
    };
    for &i in &indices {
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        let mut m = f64::NEG_INFINITY;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                m = m.max(at(x + dx, y + dy));
            }
        }
        let (mut sum, mut sx, mut sy) = (0f64, 0f64, 0f64);
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let e = ((at(x + dx, y + dy) - m) / 0.1).exp();
                sum += e;
                sx += e * dx as f64;
                sy += e * dy as f64;
            }
        }
        let kp = [x as f64 + sx / sum, y as f64 + sy / sum];
        let kn = [kp[0] / wh[0] * 2.0 - 1.0, kp[1] / wh[1] * 2.0 - 1.0];
        out.indices.push(i);
        out.keypoints.push(kp);
        out.kpts_norm.push([kn[0] as f32, kn[1] as f32]);
        out.kptscores
            .push(grid_sample(scores, 1, h, w, kp[0], kp[1])[0] as f32);
    }
    out
}

/// `F.grid_sample(x[None], grid, mode="bilinear", padding_mode="zeros",
/// align_corners=True)` of `x` `[c][h][w]` at pixel (x, y) (the grid unnormalised): every
/// channel, corners outside the map read 0.
pub fn grid_sample(x: &[f32], c: usize, h: usize, w: usize, px: f64, py: f64) -> Vec<f64> {
    let (x0, y0) = (px.floor(), py.floor());
    let (fx, fy) = (px - x0, py - y0);
    let corners = [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x0 + 1.0, y0, fx * (1.0 - fy)),
        (x0, y0 + 1.0, (1.0 - fx) * fy),
        (x0 + 1.0, y0 + 1.0, fx * fy),
    ];
    let n = h * w;
    let mut out = vec![0f64; c];
    for (cx, cy, wt) in corners {
        if cx < 0.0 || cy < 0.0 || cx >= w as f64 || cy >= h as f64 {
            continue;
        }
        let at = cy as usize * w + cx as usize;
        for (ch, o) in out.iter_mut().enumerate() {
            *o += wt * x[ch * n + at] as f64;
        }
    }
    out
}

/// The official `get_patches(x, corners, ps)` of `x` `[c][h][w]` at integer keypoints
/// `(x, y)`: the patch's corner is `long(kp − ps/2 + 1)` (truncated toward zero, in f32),
/// clamped to `[0, w − 1 − ps]` × `[0, h − 1 − ps]` (the last row and column are never
/// reached). Returns `[n][c][ps][ps]`.
pub fn get_patches(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    kps: &[[i64; 2]],
    ps: usize,
) -> Vec<f32> {
    assert_eq!(x.len(), c * h * w);
    let mut out = Vec::with_capacity(kps.len() * c * ps * ps);
    for kp in kps {
        let corner = |v: i64, size: usize| -> usize {
            let v = (v as f32 - ps as f32 / 2.0 + 1.0) as i64;
            v.clamp(0, size as i64 - 1 - ps as i64) as usize
        };
        let (cx, cy) = (corner(kp[0], w), corner(kp[1], h));
        for ch in 0..c {
            for dy in 0..ps {
                for dx in 0..ps {
                    out.push(x[(ch * h + cy + dy) * w + cx + dx]);
                }
            }
        }
    }
    out
}

/// `torch.selu`.
pub fn selu(x: f64) -> f64 {
    const ALPHA: f64 = 1.673_263_242_354_377_3;
    const SCALE: f64 = 1.050_700_987_355_480_5;
    SCALE * if x > 0.0 { x } else { ALPHA * x.exp_m1() }
}

/// What [`sddh`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct SddhOutput {
    /// `[n][C]`, L2-normalised.
    pub descriptors: Vec<f32>,
    /// `[n][M][2]`: the clamped sampling offsets (x, y) in pixels.
    pub offsets: Vec<f32>,
}

/// The official `SDDH.forward` (K×K offset conv, M positions, no mask, not conv2D) on the
/// normalised feature map `x` `[c][h][w]` (as `extract_dense_map` returns it) at keypoints
/// `kpts_norm` in [−1, 1]:
/// - the keypoint in pixels, `(k / 2 + 0.5) · (w − 1, h − 1)` in f32, its K×K patch by
///   [`get_patches`] at the truncated position;
/// - `offset_conv`: the K×K conv (padding 0) to 2M channels, SELU, the 1×1 conv, clamped to
///   ±max(h, w)/4; offset s is (channel s, channel M + s);
/// - the map sampled at keypoint + offset through `2·pos/(w − 1, h − 1) − 1` (f32) by
///   [`grid_sample`];
/// - `sf_conv` (1×1, no bias) and SELU per sample; `einsum("ncp,pcd->nd", ·, agg_weights)`;
///   `F.normalize`.
pub fn sddh(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    kpts_norm: &[[f32; 2]],
    wts: &SddhWeights,
) -> SddhOutput {
    let k = (wts.offset0.taps as f64).sqrt() as usize;
    assert_eq!(k * k, wts.offset0.taps);
    let m2 = wts.offset0.cout;
    let m = m2 / 2;
    assert_eq!(wts.offset0.cin, c);
    assert_eq!(wts.sf.cout, c);
    assert_eq!(wts.agg.len(), m * c * c);
    let wh = [(w - 1) as f32, (h - 1) as f32];
    let max_offset = h.max(w) as f32 / 4.0;
    let mut descriptors = Vec::with_capacity(kpts_norm.len() * c);
    let mut offsets = Vec::with_capacity(kpts_norm.len() * m * 2);
    for kn in kpts_norm {
        let kp = [(kn[0] / 2.0 + 0.5) * wh[0], (kn[1] / 2.0 + 0.5) * wh[1]];
        let patch = get_patches(x, c, h, w, &[[kp[0] as i64, kp[1] as i64]], k);
        let hidden: Vec<f64> = (0..m2)
            .map(|j| {
                let row = &wts.offset0.weight[j * c * k * k..(j + 1) * c * k * k];
                let s: f64 = row
                    .iter()
                    .zip(&patch)
                    .map(|(&a, &b)| a as f64 * b as f64)
                    .sum();
                selu(s + wts.offset0.bias[j] as f64)
            })
            .collect();
        let off: Vec<f32> = (0..m2)
            .map(|j| {
                let row = &wts.offset1.weight[j * m2..(j + 1) * m2];
                let s: f64 = row.iter().zip(&hidden).map(|(&a, &b)| a as f64 * b).sum();
                ((s + wts.offset1.bias[j] as f64) as f32).clamp(-max_offset, max_offset)
            })
            .collect();
        let mut desc = vec![0f64; c];
        for s in 0..m {
            let (ox, oy) = (off[s], off[m + s]);
            offsets.extend_from_slice(&[ox, oy]);
            // pos = kp + offset; grid = 2·pos/wh − 1; grid_sample's ((g + 1)/2)·(size − 1).
            let g = [
                2.0 * (kp[0] + ox) / wh[0] - 1.0,
                2.0 * (kp[1] + oy) / wh[1] - 1.0,
            ];
            let at = [(g[0] + 1.0) / 2.0 * wh[0], (g[1] + 1.0) / 2.0 * wh[1]];
            let f = grid_sample(x, c, h, w, at[0] as f64, at[1] as f64);
            for o in 0..c {
                let row = &wts.sf.weight[o * c..(o + 1) * c];
                let v = selu(row.iter().zip(&f).map(|(&a, &b)| a as f64 * b).sum());
                // agg_weights[s][o][d]: this transformed channel's share of every output.
                let agg = &wts.agg[(s * c + o) * c..(s * c + o + 1) * c];
                for (d, &a) in desc.iter_mut().zip(agg) {
                    *d += v * a as f64;
                }
            }
        }
        let norm = desc.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
        descriptors.extend(desc.iter().map(|v| (v / norm) as f32));
    }
    SddhOutput {
        descriptors,
        offsets,
    }
}

/// `F.normalize(x, p=2, dim=0)` of `[c][h][w]`: each pixel's channels divided by
/// max(‖·‖, 1e-12).
pub fn normalize_channels(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let n = h * w;
    let mut out = x.to_vec();
    for px in 0..n {
        let norm = (0..c)
            .map(|ch| (x[ch * n + px] as f64).powi(2))
            .sum::<f64>()
            .sqrt()
            .max(1e-12);
        for ch in 0..c {
            out[ch * n + px] = (x[ch * n + px] as f64 / norm) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deform_bilinear_is_zero_outside_and_exact_on_pixels() {
        // 2×3 plane 1..6.
        let p = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(deform_bilinear(&p, 2, 3, 1.0, 2.0), 6.0);
        assert_eq!(deform_bilinear(&p, 2, 3, 0.0, 0.0), 1.0);
        for (y, x) in [(-1.0, 0.0), (2.0, 0.0), (0.0, -1.0), (0.0, 3.0)] {
            assert_eq!(deform_bilinear(&p, 2, 3, y, x), 0.0, "({y}, {x})");
        }
        // Half a pixel outside: half of the edge pixel.
        assert_eq!(deform_bilinear(&p, 2, 3, -0.5, 0.0), 0.5);
        assert_eq!(deform_bilinear(&p, 2, 3, 1.0, 2.5), 3.0);
        assert_eq!(deform_bilinear(&p, 2, 3, 0.5, 0.5), 3.0);
    }

    #[test]
    fn deform_conv_with_zero_offsets_is_the_padded_conv() {
        let (cin, h, w) = (2, 4, 5);
        let x: Vec<f32> = (0..cin * h * w).map(|i| (i as f32 * 0.37).sin()).collect();
        let wt: Vec<f32> = (0..3 * cin * 9).map(|i| (i as f32 * 0.11).cos()).collect();
        let got = deform_conv2d(&x, cin, h, w, &vec![0.0; 18 * h * w], &wt, f32::INFINITY);
        let want = super::super::disk::conv2d_same(&x, cin, h, w, &wt, &[0.0; 3], 3);
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        // An offset of one row moves every tap one row down.
        let mut off = vec![0.0; 18 * h * w];
        (0..9).for_each(|t| off[2 * t * h * w..(2 * t + 1) * h * w].fill(1.0));
        let moved = deform_conv2d(&x, cin, h, w, &off, &wt, f32::INFINITY);
        for y in 0..h - 1 {
            for xx in 0..w {
                let (a, b) = (moved[y * w + xx], want[(y + 1) * w + xx]);
                assert!((a - b).abs() < 1e-6, "({xx}, {y}): {a} vs {b}");
            }
        }
    }

    #[test]
    fn simple_nms_keeps_ties_and_recovers_suppressed_chains() {
        // 1×13 row, r = 2: a tie at 0, 1 (both kept); a chain 0.9, 0.8, 0.7 two apart at 5, 7,
        // 9: 0.8 and 0.7 are not maxima, 0.8 is suppressed, 0.7 comes back in the first
        // round; 0.08 at 12 is the maximum of its clipped window.
        let s = [
            0.5, 0.5, 0.01, 0.02, 0.03, 0.9, 0.04, 0.8, 0.05, 0.7, 0.06, 0.07, 0.08,
        ];
        let got = simple_nms(&s, 1, 13, 2);
        let want = [
            0.5, 0.5, 0.0, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 0.7, 0.0, 0.0, 0.08,
        ];
        assert_eq!(got, want);
    }

    #[test]
    fn dkd_falls_back_to_the_mean_and_sorts_past_the_limit() {
        let (h, w) = (7, 9);
        let mut s = vec![0.05f32; h * w];
        s[2 * w + 2] = 0.1;
        s[4 * w + 6] = 0.15;
        let d = dkd(&s, h, w, 2, 0.2, 100);
        assert_eq!(d.indices, [2 * w + 2, 4 * w + 6]);
        assert!(d.threshold > 0.05 && d.threshold < 0.1);
        let d = dkd(&s, h, w, 2, 0.2, 1);
        assert_eq!(d.indices, [4 * w + 6]);
        // A symmetric window: no residual.
        assert!((d.keypoints[0][0] - 6.0).abs() < 1e-12);
        assert!((d.keypoints[0][1] - 4.0).abs() < 1e-12);
        assert!((d.kptscores[0] - 0.15).abs() < 1e-7);
        assert!(dkd(&vec![0.0; h * w], h, w, 2, 0.2, 100).indices.is_empty());
    }

    #[test]
    fn get_patches_clamps_the_corner() {
        let (c, h, w) = (1, 5, 6);
        let x: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        // (0, 0) → corner (0, 0) (−0.5 truncates to 0); (5, 4) → (4, 3) clamped to (2, 1);
        // (2, 3) → (1, 2), y clamped to h − 1 − 3 = 1.
        let p = get_patches(&x, c, h, w, &[[0, 0], [5, 4], [2, 3]], 3);
        assert_eq!(&p[..3], &[0.0, 1.0, 2.0]);
        assert_eq!(&p[9..12], &[8.0, 9.0, 10.0]);
        assert_eq!(&p[18..21], &[7.0, 8.0, 9.0]);
    }
}
