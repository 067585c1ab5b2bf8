//! `shaders/matcher/rotary.wgsl`: positional encoding of the keypoints and its rotary application.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};
use crate::weights::HEADS;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    pos_dims: u32,
    width: f32,
    height: f32,
    first: u32,
    _pad: [u32; 3],
}

kernels! {
    /// The `encode` kernel: the keypoints' positional encoding (eq. 4).
    pub struct Rotary from "matcher/rotary" with Params {
        encode: "encode",
    }
}

kernels! {
    /// The `split` kernel: the encoding applied to one image's q and k (the per-point set;
    /// the tiled set applies it in its projection).
    pub struct RotarySplit from "matcher/rotary" with Params {
        split: "split",
    }
}

/// The buffers and width of [`Rotary::encode`].
#[derive(Clone, Copy)]
pub struct Encode<'a> {
    /// Keypoints `[n, pos_dims]`.
    pub kpts: &'a wgpu::Buffer,
    /// The frequencies `[32, pos_dims]`.
    pub wr: &'a wgpu::Buffer,
    /// The encodings written, `[n, 32]` of (cos, sin).
    pub enc: &'a wgpu::Buffer,
    /// 2 for (x, y), 4 with (scale, orientation).
    pub pos_dims: u32,
    /// Row of the first point in `kpts` and `enc` (a pair of a batch; 0 alone).
    pub first: u32,
}

impl Rotary {
    /// `enc [n, 32] × (cos, sin)` from keypoints `[n, pos_dims]` in pixels of an image of
    /// `size` (W, H), with `wr` `[32, pos_dims]`; rows from `p.first`.
    pub fn encode(&self, rec: &mut Recorder, p: &Encode, n: u32, size: [f32; 2]) {
        let Encode {
            kpts,
            wr,
            enc,
            pos_dims,
            first,
        } = *p;
        let params = Params {
            n,
            pos_dims,
            width: size[0],
            height: size[1],
            first,
            _pad: [0; 3],
        };
        rec.dispatch(
            &self.encode,
            &params,
            &[read("kpts", kpts), read("wr", wr), write("enc", enc)],
            self.encode.groups([n, 1, 1]),
        );
    }
}

impl RotarySplit {
    /// De-interleaves `qkv [n, 768]` into rotated `q`, `k` and plain `v`, each `[n, 256]`.
    pub fn split(
        &self,
        rec: &mut Recorder,
        (qkv, enc): (&wgpu::Buffer, &wgpu::Buffer),
        [q, k, v]: [&wgpu::Buffer; 3],
        n: u32,
    ) {
        let params = Params {
            n,
            pos_dims: 0,
            width: 0.0,
            height: 0.0,
            first: 0,
            _pad: [0; 3],
        };
        rec.dispatch(
            &self.split,
            &params,
            &[
                read("qkv", qkv),
                read("enc_in", enc),
                write("q", q),
                write("k", k),
                write("v", v),
            ],
            self.split.groups([n, HEADS as u32, 1]),
        );
    }
}
