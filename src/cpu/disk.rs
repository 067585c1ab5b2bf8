//! References of `shaders/disk/*.wgsl`: DISK's U-Net operations, resize and detection,
//! following the PyTorch / kornia code they port. Tensors are planar `[C][H][W]`.

/// `torch.nn.functional.conv2d(x, weight, bias, padding="same")` for odd square kernels:
/// `x` `[cin][h][w]`, `weight` `[cout][cin][k][k]`, accumulated in f64.
pub fn conv2d_same(x: &[f32], cin: usize, h: usize, w: usize, weight: &[f32], bias: &[f32], k: usize) -> Vec<f32> {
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
                        let (x0, x1) = ((-dx).max(0) as usize, (w as isize - dx.max(0)) as usize);
                        for xx in x0..x1.min(w) {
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
