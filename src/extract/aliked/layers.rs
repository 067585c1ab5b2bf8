//! `shaders/extract/aliked/{conv,deform,resample}.wgsl`: ALIKED's layers on the GPU, each a
//! dispatch on dense `[c][h][w]` planes: 3×3 and 1×1 convolutions with their epilogue, the
//! sampling of a deformable convolution, replicate padding, average pooling and the
//! aggregation of the upsampled levels (SuperPoint's VGG encoder runs on the same
//! convolutions, with ReLU, and max pooling).

use bytemuck::{Pod, Zeroable};

use std::sync::Arc;

use crate::error::Result;
use crate::gpu::{kernels, read, write, GpuContext, Kernel, Recorder};

use super::weights::ConvWeights;
use crate::extract::disk::act::Act as ImagePlanes;

/// What follows a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    /// Nothing.
    None = 0,
    /// SELU.
    Selu = 1,
    /// Sigmoid.
    Sigmoid = 2,
    /// ReLU (SuperPoint's).
    Relu = 3,
}

/// Mirrors `Params` in `conv.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct ConvParams {
    w: u32,
    h: u32,
    cin: u32,
    cout: u32,
    cout4: u32,
    tiles_x: u32,
    act: u32,
    residual: u32,
    planes: u32,
    _pad: [u32; 3],
}

/// Mirrors `Params` in `deform.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct DeformParams {
    w: u32,
    h: u32,
    cin: u32,
    max_offset: f32,
}

/// Mirrors `Level` in `shaders/shared/upsample.wgsl`: planes of one level inside a packed
/// buffer, read upsampled to the full resolution.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable, PartialEq)]
pub struct Level {
    /// Float index of the level's first plane.
    pub base: u32,
    /// Floats per plane.
    pub plane: u32,
    /// (w, h) of the level.
    pub size: [u32; 2],
    /// align_corners scale, (w − 1)/(W − 1) and (h − 1)/(H − 1), in f32 as torch has it.
    pub scale: [f32; 2],
    _pad: [u32; 2],
}

impl Level {
    /// A `w × h` level at float `base`, upsampled to `full`.
    pub fn new(base: u32, (w, h): (u32, u32), full: (u32, u32)) -> Self {
        let scale = |i: u32, o: u32| match o > 1 {
            true => (i - 1) as f32 / (o - 1) as f32,
            false => 0.0,
        };
        Self {
            base,
            plane: w * h,
            size: [w, h],
            scale: [scale(w, full.0), scale(h, full.1)],
            _pad: [0; 2],
        }
    }
}

/// Mirrors `Params` in `resample.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct ResampleParams {
    w: u32,
    h: u32,
    src_w: u32,
    src_h: u32,
    pad_x: u32,
    pad_y: u32,
    src_stride: u32,
    src_plane: u32,
    src_at: u32,
    factor: u32,
    channels: u32,
    act: u32,
    levels: [Level; 3],
}

kernels! {
    /// The convolutions.
    pub struct ConvKernels from "extract/aliked/conv" with ConvParams {
        conv3x3: "conv3x3",
        conv3x3_c4: "conv3x3_c4",
        conv3x3_x16: "conv3x3_x16",
        conv1x1: "conv1x1",
    }
}

kernels! {
    /// The deformable convolution's sampling.
    pub struct DeformKernels from "extract/aliked/deform" with DeformParams {
        sample: "sample",
    }
}

kernels! {
    /// Padding, pooling, aggregation.
    pub struct ResampleKernels from "extract/aliked/resample" with ResampleParams {
        pad: "pad",
        pool: "pool",
        max_pool: "max_pool",
        aggregate: "aggregate",
    }
}

/// A convolution's weights on the GPU, in the kernels' layout.
pub struct Conv {
    wts: wgpu::Buffer,
    bias: wgpu::Buffer,
    /// Input planes (cin · taps for a deformable conv's regular weights, read as a 1×1).
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// 9 (3×3) or 1.
    pub taps: u32,
}

impl Conv {
    /// Uploads `c`.
    pub fn new(gpu: &GpuContext, label: &str, c: &ConvWeights) -> Result<Self> {
        Ok(Self {
            wts: gpu.upload(&format!("{label}.w"), &c.gpu_layout())?,
            bias: gpu.upload(&format!("{label}.b"), &c.gpu_bias())?,
            cin: c.cin as u32,
            cout: c.cout as u32,
            taps: c.taps as u32,
        })
    }

    /// Uploads a deformable conv's regular weights, to run as a 1×1 over its columns.
    pub fn columns(gpu: &GpuContext, label: &str, c: &ConvWeights) -> Result<Self> {
        let mut conv = Self::new(gpu, label, c)?;
        conv.cin *= conv.taps;
        conv.taps = 1;
        Ok(conv)
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.wts.size() + self.bias.size()
    }
}

/// A `w × h` dense plane size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Size {
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

impl Size {
    /// Pixels.
    pub fn pixels(self) -> u64 {
        self.w as u64 * self.h as u64
    }

    /// Divided by `f` (pooling).
    pub fn scaled_down(self, f: u32) -> Self {
        Self {
            w: self.w / f,
            h: self.h / f,
        }
    }
}

/// The planes a convolution reads and writes.
#[derive(Clone, Copy)]
pub struct Io<'a> {
    /// Its input.
    pub inp: &'a wgpu::Buffer,
    /// Added before the activation (a ResBlock's identity), same layout as `out`.
    pub res: Option<&'a wgpu::Buffer>,
    /// Its output.
    pub out: &'a wgpu::Buffer,
    /// The input is `[h][w][c]` (else `[c][h][w]`).
    pub hwc_in: bool,
    /// The output is `[h][w][c]`.
    pub hwc_out: bool,
}

impl<'a> Io<'a> {
    /// `inp` to `out`, both `[c][h][w]`.
    pub fn new(inp: &'a wgpu::Buffer, out: &'a wgpu::Buffer) -> Self {
        Self {
            inp,
            res: None,
            out,
            hwc_in: false,
            hwc_out: false,
        }
    }
}

/// The buffers of a deformable conv's sampling.
#[derive(Clone, Copy)]
pub struct Columns<'a> {
    /// The layer's input.
    pub inp: &'a wgpu::Buffer,
    /// Its 18 offset planes.
    pub offsets: &'a wgpu::Buffer,
    /// Out: `[cin · 9][h][w]`.
    pub cols: &'a wgpu::Buffer,
}

/// InputPadder's geometry: the image inside the padded plane.
#[derive(Clone, Copy, Debug)]
pub struct Padding {
    /// The (resized) image.
    pub image: Size,
    /// The padded size (multiples of 32).
    pub padded: Size,
    /// Columns and rows before the image.
    pub before: (u32, u32),
}

/// The layers' kernels.
pub struct Layers {
    conv: ConvKernels,
    deform: DeformKernels,
    resample: ResampleKernels,
}

impl Layers {
    /// Compiles (or takes from the device's cache) the kernels.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            conv: ConvKernels::new(gpu)?,
            deform: DeformKernels::new(gpu)?,
            resample: ResampleKernels::new(gpu)?,
        })
    }

    /// `out = act(conv(inp) + bias [+ res])` at size `s` (zero padding for 3×3).
    pub fn conv(&self, rec: &mut Recorder, c: &Conv, s: Size, io: Io, act: Act) {
        // The 4-channel kernel where a second group of 4 would be all padding.
        let (kernel, per) = match (c.taps, c.cout <= 4) {
            (9, true) => (&self.conv.conv3x3_c4, 4),
            (9, false) => (&self.conv.conv3x3, 8),
            _ => (&self.conv.conv1x1, 8),
        };
        self.dispatch_conv(rec, kernel, (8, per), c, s, io, act);
    }

    /// [`Layers::conv`] with 16 pixels per invocation for a 3×3 of more than 4 channels
    /// (SuperPoint's wide layers, where the weight loads set the pace; the same sums).
    pub fn conv_wide(&self, rec: &mut Recorder, c: &Conv, s: Size, io: Io, act: Act) {
        match (c.taps, c.cout <= 4) {
            (9, false) => self.dispatch_conv(rec, &self.conv.conv3x3_x16, (16, 8), c, s, io, act),
            _ => self.conv(rec, c, s, io, act),
        }
    }

    /// Dispatches `kernel`, an invocation per `tile.0` pixels of a row × `tile.1` channels.
    #[allow(clippy::too_many_arguments)]
    fn dispatch_conv(
        &self,
        rec: &mut Recorder,
        kernel: &Arc<Kernel>,
        tile: (u32, u32),
        c: &Conv,
        s: Size,
        io: Io,
        act: Act,
    ) {
        let Io { inp, res, out, .. } = io;
        let params = ConvParams {
            w: s.w,
            h: s.h,
            cin: c.cin,
            cout: c.cout,
            cout4: c.cout.div_ceil(4),
            tiles_x: s.w.div_ceil(8),
            act: act as u32,
            residual: res.is_some() as u32,
            planes: io.hwc_in as u32 | (io.hwc_out as u32) << 1,
            _pad: [0; 3],
        };
        let groups = kernel.groups([s.w.div_ceil(tile.0), s.h, 1]);
        rec.dispatch(
            kernel,
            &params,
            &[
                read("inp", inp),
                read("wts", &c.wts),
                read("bias", &c.bias),
                read("res", res.unwrap_or(&c.bias)),
                write("out", out),
            ],
            [groups[0], groups[1], c.cout.div_ceil(tile.1)],
        );
    }

    /// The columns of a deformable 3×3 conv of `b.inp` (`cin` planes) moved by `b.offsets`
    /// (clamped to ±`max_offset`).
    pub fn deform_columns(
        &self,
        rec: &mut Recorder,
        s: Size,
        cin: u32,
        max_offset: f32,
        b: Columns,
    ) {
        let Columns { inp, offsets, cols } = b;
        let params = DeformParams {
            w: s.w,
            h: s.h,
            cin,
            max_offset,
        };
        rec.dispatch(
            &self.deform.sample,
            &params,
            &[
                read("inp", inp),
                read("offsets", offsets),
                write("cols", cols),
            ],
            self.deform.sample.groups([s.w, s.h, cin]),
        );
    }

    /// The padded input from the preprocessed planes `src` (DISK's layout).
    pub fn pad(&self, rec: &mut Recorder, src: &ImagePlanes, padding: Padding, dst: &wgpu::Buffer) {
        let Padding {
            image,
            padded,
            before: pad,
        } = padding;
        let geom = src.geom;
        let src = &src.chunks[0].buffer;
        let params = ResampleParams {
            w: padded.w,
            h: padded.h,
            src_w: image.w,
            src_h: image.h,
            pad_x: pad.0,
            pad_y: pad.1,
            src_stride: geom.stride,
            src_plane: geom.plane(),
            src_at: geom.index(0, 0) as u32,
            channels: 3,
            ..Default::default()
        };
        rec.dispatch(
            &self.resample.pad,
            &params,
            &[read("src", src), write("dst", dst)],
            self.resample.pad.groups([padded.w, padded.h, 3]),
        );
    }

    /// `dst = avg_pool2d(src, f)`; `s` is the source size.
    pub fn pool(
        &self,
        rec: &mut Recorder,
        s: Size,
        channels: u32,
        f: u32,
        src: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) {
        self.downsample(rec, &self.resample.pool, s, channels, f, [src, dst]);
    }

    /// `dst = max_pool2d(src, f)` (stride f, the remainder dropped); `s` is the source size.
    pub fn max_pool(
        &self,
        rec: &mut Recorder,
        s: Size,
        channels: u32,
        f: u32,
        src: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) {
        self.downsample(rec, &self.resample.max_pool, s, channels, f, [src, dst]);
    }

    /// One of resample.wgsl's f × f window reductions from `src` into `dst`.
    fn downsample(
        &self,
        rec: &mut Recorder,
        kernel: &Arc<Kernel>,
        s: Size,
        channels: u32,
        f: u32,
        [src, dst]: [&wgpu::Buffer; 2],
    ) {
        let o = s.scaled_down(f);
        let params = ResampleParams {
            w: o.w,
            h: o.h,
            src_w: s.w,
            src_h: s.h,
            factor: f,
            channels,
            ..Default::default()
        };
        rec.dispatch(
            kernel,
            &params,
            &[read("src", src), write("dst", dst)],
            kernel.groups([o.w, o.h, channels]),
        );
    }

    /// `dst += Σ levels upsampled`, then SELU, over `channels` full-size planes.
    pub fn aggregate(
        &self,
        rec: &mut Recorder,
        s: Size,
        channels: u32,
        levels: [Level; 3],
        packed: &wgpu::Buffer,
        dst: &wgpu::Buffer,
    ) {
        let params = ResampleParams {
            w: s.w,
            h: s.h,
            channels,
            act: 1,
            levels,
            ..Default::default()
        };
        rec.dispatch(
            &self.resample.aggregate,
            &params,
            &[read("levels", packed), write("dst", dst)],
            self.resample.aggregate.groups([s.w, s.h, 1]),
        );
    }
}
