//! `shaders/extract/disk/preprocess.wgsl`: LightGlue's DISK preprocessing on the GPU. RGB bytes
//! become [0, 1] planes, resized so the long side has the configured length with
//! `kornia.geometry.transform.resize(img, side, side="long", antialias=True)`, and land in
//! the U-Net's zero-padded input.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

use super::act::Act;

/// Mirrors `Params` in `shaders/extract/disk/preprocess.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    ow: u32,
    oh: u32,
    stride: u32,
    offset: u32,
    cw: u32,
    ch: u32,
    channel: u32,
    taps: u32,
    tap0: u32,
    axis: u32,
    sx: f32,
    sy: f32,
    _pad1: [u32; 2],
}

/// The size (w, h) `kornia.geometry.transform.resize(img, side_len, side="long")` gives a
/// `w × h` image: the long side becomes `side_len`, the other is truncated, computed in f64 as
/// Python does.
pub fn resized_size(w: u32, h: u32, side_len: u32) -> (u32, u32) {
    let aspect = w as f64 / h as f64;
    if aspect < 1.0 {
        ((side_len as f64 * aspect) as u32, side_len)
    } else {
        (side_len, (side_len as f64 / aspect) as u32)
    }
}

/// kornia's antialiasing blur for an axis downscaled by `factor` (in / out): (sigma, odd
/// kernel size).
fn antialias_sigma(factor: f64) -> (f32, usize) {
    let sigma = ((factor - 1.0) / 2.0).max(0.001);
    let ks = ((2.0 * 2.0 * sigma).max(3.0)) as usize;
    (sigma as f32, ks | 1)
}

/// `kornia.filters.get_gaussian_kernel1d(ks, sigma)` in f32 (odd `ks`).
fn gaussian_kernel1d(ks: usize, sigma: f32) -> Vec<f32> {
    let mean = (ks / 2) as f32;
    let g: Vec<f32> = (0..ks)
        .map(|i| (-(i as f32 - mean).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = g.iter().sum();
    g.iter().map(|v| v / sum).collect()
}

/// How an image is resampled: sizes and kornia's antialiasing taps.
#[derive(Clone, Debug, PartialEq)]
pub struct Resampling {
    /// Source size (w, h).
    pub src: (u32, u32),
    /// Resized size (w, h).
    pub dst: (u32, u32),
    /// Vertical then horizontal blur taps, when kornia blurs (an axis is downscaled).
    pub blur: Option<(Vec<f32>, Vec<f32>)>,
}

impl Resampling {
    /// The resampling of a `src` image to `dst`, as kornia's `resize(..., antialias=True)`.
    pub fn new(src: (u32, u32), dst: (u32, u32)) -> Self {
        let fx = src.0 as f64 / dst.0 as f64;
        let fy = src.1 as f64 / dst.1 as f64;
        let blur = (fx.max(fy) > 1.0).then(|| {
            let (sy, ky) = antialias_sigma(fy);
            let (sx, kx) = antialias_sigma(fx);
            let ky = if src.1 == 1 { 1 } else { ky };
            let kx = if src.0 == 1 { 1 } else { kx };
            (gaussian_kernel1d(ky, sy), gaussian_kernel1d(kx, sx))
        });
        Self { src, dst, blur }
    }

    /// Whether the image is used as it is.
    pub fn is_identity(&self) -> bool {
        self.src == self.dst
    }

    /// The taps buffer's contents: vertical taps, then horizontal.
    pub fn taps(&self) -> Vec<f32> {
        match &self.blur {
            Some((ky, kx)) => ky.iter().chain(kx).copied().collect(),
            None => vec![0.0],
        }
    }
}

kernels! {
    /// The compiled kernels.
    pub struct Preprocess from "extract/disk/preprocess" with Params {
        unpack: "unpack",
        blur: "blur",
        resize: "resize",
    }
}

impl Preprocess {
    /// Records `image` (3 channels, the padded U-Net input) from packed RGB bytes `rgb`
    /// resampled by `r`. `planes` are two scratch planes of `src` size (unused for an
    /// identity), `taps` holds [`Resampling::taps`].
    pub fn record(
        &self,
        rec: &mut Recorder,
        r: &Resampling,
        rgb: &wgpu::Buffer,
        planes: &[wgpu::Buffer; 2],
        taps: &wgpu::Buffer,
        image: &Act,
    ) {
        let g = image.geom;
        let chunk = &image.chunks[0];
        assert!(image.channels == 3 && chunk.n == 3);
        let (w, h) = r.src;
        let (ow, oh) = r.dst;
        assert!(ow <= g.w && oh <= g.h);
        let into_image = |c: u32| Params {
            w,
            h,
            ow,
            oh,
            stride: g.stride,
            offset: c * g.plane() + g.index(0, 0) as u32,
            cw: g.w,
            ch: g.h,
            channel: c,
            sx: w as f32 / ow as f32,
            sy: h as f32 / oh as f32,
            ..Default::default()
        };
        // One invocation per pixel (all entry points have the same workgroup size).
        let groups = |x: u32, y: u32| self.unpack.groups([x, y, 1]);
        for c in 0..3 {
            if r.is_identity() {
                rec.dispatch(
                    &self.unpack,
                    &into_image(c),
                    &[read("rgb", rgb), write("dst", &chunk.buffer)],
                    groups(g.w, g.h),
                );
                continue;
            }
            let dense = Params {
                w,
                h,
                ow: w,
                oh: h,
                stride: w,
                cw: w,
                ch: h,
                channel: c,
                ..Default::default()
            };
            rec.dispatch(
                &self.unpack,
                &dense,
                &[read("rgb", rgb), write("dst", &planes[0])],
                groups(w, h),
            );
            if let Some((ky, kx)) = &r.blur {
                // Horizontal then vertical; ky's taps come first in the taps buffer.
                let passes = [(0, kx.len(), ky.len(), 0, 1), (1, ky.len(), 0, 1, 0)];
                for (axis, n, tap0, from, to) in passes {
                    let pass = Params {
                        taps: n as u32,
                        tap0: tap0 as u32,
                        axis,
                        ..dense
                    };
                    rec.dispatch(
                        &self.blur,
                        &pass,
                        &[
                            read("src", &planes[from]),
                            read("taps", taps),
                            write("dst", &planes[to]),
                        ],
                        groups(w, h),
                    );
                }
            }
            rec.dispatch(
                &self.resize,
                &into_image(c),
                &[read("src", &planes[0]), write("dst", &chunk.buffer)],
                groups(g.w, g.h),
            );
        }
    }
}
