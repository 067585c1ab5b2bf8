//! `shaders/extract/disk/conv.wgsl`: the U-Net's 5×5 "same" convolutions: dense over a plane
//! ([`Conv`]), for one output channel ([`ConvSingle`], the heatmap), or at a list of pixels
//! ([`Describe`], the descriptors at the keypoints).

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::{kernels, read, write, GpuContext, Kernel, Recorder};
use crate::shader;
use crate::tensors::Tensor;

use super::act::Act;

/// Kernel taps per side.
pub const K: usize = 5;
/// Output channels are padded to a multiple of this in the weight layout (the widest tile).
const COUT_ALIGN: usize = 16;

/// Mirrors `Params` in `shaders/extract/disk/conv.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    tiles_x: u32,
    tiles: u32,
    stride: u32,
    plane: u32,
    cin: u32,
    w_c0: u32,
    cout4: u32,
    co0: u32,
    co_end: u32,
    out_c0: u32,
    accumulate: u32,
    out_row: u32,
    co_lo: u32,
    _pad: u32,
}

/// One convolution's weights on the GPU: `[cin][25][cout padded]` with bias.
pub struct ConvWeights {
    weight: wgpu::Buffer,
    bias: wgpu::Buffer,
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    cout_padded: u32,
    /// `[cin][28]` weights of one output channel, for [`ConvSingle`].
    single: Option<(u32, wgpu::Buffer)>,
}

impl ConvWeights {
    /// Uploads a PyTorch `Conv2d` weight `[cout, cin, 5, 5]` and bias `[cout]`; `single`
    /// names an output channel [`ConvSingle`] will compute alone.
    pub fn new(
        gpu: &GpuContext,
        label: &str,
        weight: &Tensor,
        bias: &Tensor,
        single: Option<u32>,
    ) -> Result<Self> {
        let [cout, cin, kh, kw] = weight.shape[..] else {
            return Err(Error::InvalidInput(format!(
                "{label}: conv weight {:?} is not 4-D",
                weight.shape
            )));
        };
        if kh != K || kw != K || bias.shape != [cout] {
            return Err(Error::InvalidInput(format!(
                "{label}: weight {:?} and bias {:?}, expected [cout, cin, 5, 5] and [cout]",
                weight.shape, bias.shape
            )));
        }
        let cp = cout.next_multiple_of(COUT_ALIGN);
        let mut w = vec![0f32; cin * K * K * cp];
        for o in 0..cout {
            for c in 0..cin {
                for k in 0..K * K {
                    w[(c * K * K + k) * cp + o] = weight.data[(o * cin + c) * K * K + k];
                }
            }
        }
        let mut b = bias.data.clone();
        b.resize(cp, 0.0);
        let single = match single {
            Some(o) if o as usize >= cout => {
                return Err(Error::InvalidInput(format!(
                    "{label}: channel {o} of {cout}"
                )));
            }
            Some(o) => {
                let mut s = vec![0f32; cin * 28];
                for c in 0..cin {
                    s[c * 28..c * 28 + 25]
                        .copy_from_slice(&weight.data[(o as usize * cin + c) * 25..][..25]);
                }
                Some((o, gpu.upload(&format!("{label}.weight[{o}]"), &s)?))
            }
            None => None,
        };
        Ok(Self {
            weight: gpu.upload(&format!("{label}.weight"), &w)?,
            bias: gpu.upload(&format!("{label}.bias"), &b)?,
            cin: cin as u32,
            cout: cout as u32,
            cout_padded: cp as u32,
            single,
        })
    }
}

/// Register tile of one invocation of [`Conv`]: output channels × rows (× 8 columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    /// Output channels (8).
    pub channels: u32,
    /// Rows (4 or 8).
    pub rows: u32,
}

impl Tile {
    /// The tile for this adapter: 8 channels × 4 rows. Rows share only the weight loads,
    /// which are uniform across a workgroup (one load, not one per lane, on lavapipe), so 8
    /// rows ran no faster (DSC_0410 at 1024 px on lavapipe: 12.4–14.0 s against 11.6–13.6 s)
    /// and took 11–15 s to compile cold against 4.5–5.5 s.
    pub fn for_adapter(_gpu: &GpuContext) -> Self {
        Self {
            channels: 8,
            rows: 4,
        }
    }
}

/// Columns of every tile.
pub const TILE_COLS: u32 = 8;

fn tiles(w: u32, h: u32, rows: u32) -> (u32, u32) {
    let tiles_x = w.div_ceil(TILE_COLS);
    (tiles_x, tiles_x * h.div_ceil(rows))
}

/// Calls `f(chunk, first weight row, first)` for every input chunk of a concatenation.
fn for_each_input(inputs: &[&Act], mut f: impl FnMut(&super::act::ChannelBlock, u32, bool)) {
    let mut w_c0 = 0;
    let mut first = true;
    for act in inputs {
        for chunk in &act.chunks {
            f(chunk, w_c0 + chunk.c0, first);
            first = false;
        }
        w_c0 += act.channels;
    }
}

/// The compiled dense convolution.
pub struct Conv {
    kernel: Arc<Kernel>,
    tile: Tile,
}

impl Conv {
    /// Compiles the kernel for `tile`.
    pub fn new(gpu: &GpuContext, tile: Tile) -> Result<Self> {
        if tile.channels != 8 || !matches!(tile.rows, 4 | 8) {
            return Err(Error::InvalidInput(format!(
                "no convolution kernel for tile {tile:?}"
            )));
        }
        let kernel = gpu.pipelines().get::<Params>(
            &shader!("extract/disk/conv"),
            "conv_c8",
            &[("TY", tile.rows)],
        )?;
        Ok(Self { kernel, tile })
    }

    /// The tile.
    pub fn tile(&self) -> Tile {
        self.tile
    }

    /// Records `output[co_begin..co_end] = conv(concat(inputs))` over the whole interior:
    /// `inputs` are the conv's input channels in order (a concatenation is a list), `output`
    /// holds channels `co_begin..` of the conv's outputs. All share one geometry.
    pub fn record(
        &self,
        rec: &mut Recorder,
        weights: &ConvWeights,
        inputs: &[&Act],
        output: &Act,
        co_begin: u32,
        co_end: u32,
    ) {
        let g = output.geom;
        let cin: u32 = inputs.iter().map(|a| a.channels).sum();
        assert_eq!(
            cin, weights.cin,
            "{}: {} input channels for a conv taking {}",
            self.kernel.name, cin, weights.cin
        );
        assert!(
            co_begin.is_multiple_of(4)
                && co_end <= weights.cout
                && co_end - co_begin <= output.channels
        );
        assert!(
            inputs.iter().all(|a| a.geom == g),
            "{}: inputs and output differ in geometry",
            self.kernel.name
        );
        let t = self.tile;
        let (tiles_x, tiles) = tiles(g.w, g.h, t.rows);
        for out in &output.chunks {
            // The chunk's first channel; tiles start at a multiple of 4 below it.
            let lo = co_begin + out.c0;
            let co0 = lo / 4 * 4;
            let co1 = (lo + out.n).min(co_end);
            if lo >= co1 {
                continue;
            }
            for_each_input(inputs, |chunk, w_c0, first| {
                let params = Params {
                    w: g.w,
                    h: g.h,
                    tiles_x,
                    tiles,
                    stride: g.stride,
                    plane: g.plane(),
                    cin: chunk.n,
                    w_c0,
                    cout4: weights.cout_padded / 4,
                    co0,
                    co_lo: lo,
                    co_end: co1,
                    out_c0: lo,
                    accumulate: (!first) as u32,
                    ..Default::default()
                };
                rec.dispatch(
                    &self.kernel,
                    &params,
                    &[
                        read("inp", &chunk.buffer),
                        read("wts", &weights.weight),
                        read("bias", &weights.bias),
                        write("out", &out.buffer),
                    ],
                    // An invocation owns one tile of `t.channels` output channels.
                    self.kernel
                        .groups([tiles, (co1 - co0).div_ceil(t.channels), 1]),
                );
            });
        }
    }
}

/// The convolution for one output channel over the top-left `w × h` of the planes.
pub struct ConvSingle {
    kernel: Arc<Kernel>,
}

impl ConvSingle {
    /// Rows per invocation.
    const ROWS: u32 = 4;

    /// Compiles the kernel.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            kernel: gpu.pipelines().get::<Params>(
                &shader!("extract/disk/conv"),
                "conv_c1",
                &[("TY", Self::ROWS)],
            )?,
        })
    }

    /// Records `output[0] = conv(concat(inputs))[channel]` over the top-left `w × h` (the
    /// image inside the padded planes), `channel` as chosen in [`ConvWeights::new`].
    pub fn record(
        &self,
        rec: &mut Recorder,
        weights: &ConvWeights,
        inputs: &[&Act],
        output: &Act,
        w: u32,
        h: u32,
    ) {
        let g = output.geom;
        let (channel, single) = weights
            .single
            .as_ref()
            .expect("ConvWeights made without a single channel");
        assert!(w <= g.w && h <= g.h);
        let (tiles_x, tiles) = tiles(w, h, Self::ROWS);
        let out = &output.chunks[0];
        for_each_input(inputs, |chunk, w_c0, first| {
            let params = Params {
                w,
                h,
                tiles_x,
                tiles,
                stride: g.stride,
                plane: g.plane(),
                cin: chunk.n,
                w_c0,
                co0: *channel,
                co_lo: *channel,
                co_end: channel + 1,
                out_c0: *channel,
                accumulate: (!first) as u32,
                ..Default::default()
            };
            rec.dispatch(
                &self.kernel,
                &params,
                &[
                    read("inp", &chunk.buffer),
                    read("wts", single),
                    read("bias", &weights.bias),
                    write("out", &out.buffer),
                ],
                self.kernel.groups([tiles, 1, 1]),
            );
        });
    }
}

kernels! {
    /// The convolution at a list of pixels: output channels `0..dim` at each kept keypoint.
    pub struct Describe from "extract/disk/conv" with Params {
        kernel: "describe",
    }
}

/// Where [`Describe::record`] samples and what it writes.
#[derive(Clone, Copy)]
pub struct Sampled<'a> {
    /// Raster indices of the keypoints in a `w`-wide image.
    pub index: &'a wgpu::Buffer,
    /// The image's width.
    pub w: u32,
    /// The detection's state: word 3 is the number of keypoints.
    pub state: &'a wgpu::Buffer,
    /// `[cap, dim]` descriptors.
    pub desc: &'a wgpu::Buffer,
    /// Descriptor channels written.
    pub dim: u32,
    /// Keypoints at most (the dispatch's size).
    pub cap: u32,
}

impl Describe {
    /// Output channels per workgroup row.
    const CHANNELS: u32 = 16;
    /// Keypoints per invocation.
    const POINTS: u32 = 4;

    /// Records `desc[i][0..dim] = conv(concat(inputs))[0..dim]` at pixel `index[i]` (a raster
    /// index into a `w`-wide image) for `i < state[3]`, at most `cap` points.
    pub fn record(&self, rec: &mut Recorder, weights: &ConvWeights, inputs: &[&Act], at: &Sampled) {
        let Sampled {
            index,
            w,
            state,
            desc,
            dim,
            cap,
        } = *at;
        let g = inputs[0].geom;
        assert!(dim.is_multiple_of(Self::CHANNELS) && dim <= weights.cout);
        for_each_input(inputs, |chunk, w_c0, first| {
            let params = Params {
                w,
                stride: g.stride,
                plane: g.plane(),
                cin: chunk.n,
                w_c0,
                cout4: weights.cout_padded / 4,
                co0: 0,
                co_end: dim,
                accumulate: (!first) as u32,
                out_row: dim,
                ..Default::default()
            };
            rec.dispatch(
                &self.kernel,
                &params,
                &[
                    read("inp", &chunk.buffer),
                    read("wts", &weights.weight),
                    read("bias", &weights.bias),
                    write("out", desc),
                    read("index", index),
                    read("state", state),
                ],
                // An invocation owns POINTS keypoints and CHANNELS output channels.
                self.kernel
                    .groups([cap.div_ceil(Self::POINTS), dim / Self::CHANNELS, 1]),
            );
        });
    }
}
