//! `shaders/extract/disk/unet.wgsl`: what the U-Net's blocks do around their convolutions
//! (kornia `feature/disk/_unets/blocks.py`): 2×2 average pooling, ×2 bilinear upsampling,
//! and InstanceNorm → PReLU in place.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Kernel, Recorder};

use super::act::{Act, ChannelBlock};

/// `InstanceNorm2d`'s eps.
pub const EPS: f32 = 1e-5;

/// Mirrors `Params` in `shaders/extract/disk/unet.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    stride: u32,
    plane: u32,
    src_w: u32,
    src_h: u32,
    src_stride: u32,
    src_plane: u32,
    src_c0: u32,
    dst_c0: u32,
    stat_c0: u32,
    eps: f32,
}

kernels! {
    /// The compiled kernels.
    pub struct Blocks from "extract/disk/unet" with Params {
        pool: "pool",
        upsample: "upsample",
        stats: "stats",
        normalize: "normalize",
    }
}

/// Calls `f(src chunk, dst chunk, first channel in src, in dst, count)` over the channel
/// ranges two activations with the same channels share chunk by chunk.
fn overlaps(src: &Act, dst: &Act, mut f: impl FnMut(&ChannelBlock, &ChannelBlock, u32, u32, u32)) {
    assert_eq!(src.channels, dst.channels, "channel counts differ");
    for d in &dst.chunks {
        for s in &src.chunks {
            let lo = d.c0.max(s.c0);
            let hi = (d.c0 + d.n).min(s.c0 + s.n);
            if lo < hi {
                f(s, d, lo - s.c0, lo - d.c0, hi - lo);
            }
        }
    }
}

impl Blocks {
    fn resample(
        &self,
        kernel: &Arc<Kernel>,
        rec: &mut Recorder,
        src: &Act,
        dst: &Act,
        grid: (u32, u32),
    ) {
        let (s, g) = (src.geom, dst.geom);
        overlaps(src, dst, |sc, dc, s0, d0, n| {
            let params = Params {
                w: g.w,
                h: g.h,
                stride: g.stride,
                plane: g.plane(),
                src_w: s.w,
                src_h: s.h,
                src_stride: s.stride,
                src_plane: s.plane(),
                src_c0: s0,
                dst_c0: d0,
                ..Default::default()
            };
            rec.dispatch(
                kernel,
                &params,
                &[read("src", &sc.buffer), write("dst", &dc.buffer)],
                kernel.groups([grid.0, grid.1, n]),
            );
        });
    }

    /// `dst = avg_pool2d(src, 2)`.
    pub fn pool(&self, rec: &mut Recorder, src: &Act, dst: &Act) {
        assert_eq!((src.geom.w / 2, src.geom.h / 2), (dst.geom.w, dst.geom.h));
        rec.stage("disk.pool");
        self.resample(&self.pool, rec, src, dst, (dst.geom.w, dst.geom.h));
    }

    /// `dst = interpolate(src, scale_factor=2, mode="bilinear", align_corners=False)`.
    pub fn upsample(&self, rec: &mut Recorder, src: &Act, dst: &Act) {
        assert_eq!((src.geom.w * 2, src.geom.h * 2), (dst.geom.w, dst.geom.h));
        rec.stage("disk.upsample");
        self.resample(&self.upsample, rec, src, dst, (src.geom.w, src.geom.h));
    }

    /// `act = prelu(instance_norm(act))` in place; `alpha[slot0 + c]` is channel c's PReLU
    /// weight, and `moments` (2 floats per slot) receives its mean and 1/std.
    pub fn norm(
        &self,
        rec: &mut Recorder,
        act: &Act,
        alpha: &wgpu::Buffer,
        slot0: u32,
        moments: &wgpu::Buffer,
    ) {
        rec.stage("disk.norm");
        let g = act.geom;
        for chunk in &act.chunks {
            let params = Params {
                w: g.w,
                h: g.h,
                stride: g.stride,
                plane: g.plane(),
                stat_c0: slot0 + chunk.c0,
                eps: EPS,
                ..Default::default()
            };
            // One workgroup per channel.
            rec.dispatch(
                &self.stats,
                &params,
                &[write("moments", moments), read("dst4", &chunk.buffer)],
                [1, 1, chunk.n],
            );
            // An invocation normalises one vec4 column of 8 rows.
            let cols4 = (g.w + 2).div_ceil(4);
            rec.dispatch(
                &self.normalize,
                &params,
                &[
                    read("alpha", alpha),
                    read("moments", moments),
                    write("dst4", &chunk.buffer),
                ],
                self.normalize.groups([cols4, g.h.div_ceil(8), chunk.n]),
            );
        }
    }
}
