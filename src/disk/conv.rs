//! `shaders/disk/conv.wgsl`: the U-Net's 5×5 "same" convolutions, dense over a plane.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Kernel, Recorder};
use crate::shader;
use crate::tensors::Tensor;

use super::act::Act;

/// Kernel taps per side.
pub const K: usize = 5;
/// Output channels are padded to a multiple of this in the weight layout (the widest tile).
const COUT_ALIGN: usize = 16;

/// Mirrors `Params` in `shaders/disk/conv.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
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
    _pad: [u32; 3],
}

/// One convolution's weights on the GPU, `[cin][25][cout padded]` with bias.
pub struct ConvWeights {
    weight: wgpu::Buffer,
    bias: wgpu::Buffer,
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    cout_padded: u32,
}

impl ConvWeights {
    /// Uploads a PyTorch `Conv2d` weight `[cout, cin, 5, 5]` and bias `[cout]`.
    pub fn new(gpu: &GpuContext, label: &str, weight: &Tensor, bias: &Tensor) -> Result<Self> {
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
        Ok(Self {
            weight: gpu.upload(&format!("{label}.weight"), &w)?,
            bias: gpu.upload(&format!("{label}.bias"), &b)?,
            cin: cin as u32,
            cout: cout as u32,
            cout_padded: cp as u32,
        })
    }
}

/// Register tile of one invocation: output channels, rows, columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    /// Output channels (multiple of 4, at most 16).
    pub channels: u32,
    /// Rows (at most [`super::act::TILE_Y_MAX`]).
    pub rows: u32,
    /// Columns (multiple of 4, at most [`super::act::TILE_X_MAX`]).
    pub cols: u32,
}

/// The compiled dense convolution.
pub struct Conv {
    kernel: Arc<Kernel>,
    tile: Tile,
}

impl Conv {
    /// Compiles the kernel for `tile`.
    pub fn new(gpu: &GpuContext, tile: Tile) -> Result<Self> {
        assert!(tile.channels % 4 == 0 && tile.channels as usize <= COUT_ALIGN);
        assert!(tile.cols % 4 == 0 && tile.cols <= super::act::TILE_X_MAX);
        assert!(tile.rows <= super::act::TILE_Y_MAX);
        let entry = match (tile.channels, tile.rows, tile.cols) {
            (8, 4, 8) => "conv_c8_r4",
            (8, 8, 8) => "conv_c8_r8",
            (16, 4, 8) => "conv_c16_r4",
            _ => {
                return Err(Error::InvalidInput(format!(
                    "no convolution kernel for tile {tile:?}"
                )))
            }
        };
        let kernel = gpu
            .pipelines()
            .get(&shader!("disk/conv"), entry, &[("TY", tile.rows)])?;
        Ok(Self { kernel, tile })
    }

    /// The tile.
    pub fn tile(&self) -> Tile {
        self.tile
    }

    /// Records `output[co_begin..co_end] = conv(concat(inputs))`: `inputs` are the conv's
    /// input channels in order (a concatenation is a list), `output` holds channels
    /// `co_begin..` of the conv's outputs. All share one geometry.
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
            co_begin % 4 == 0 && co_end <= weights.cout && co_end - co_begin <= output.channels
        );
        let t = self.tile;
        let tiles_x = g.w.div_ceil(t.cols);
        let tiles = tiles_x * g.h.div_ceil(t.rows);
        for out in &output.chunks {
            let co0 = co_begin + out.c0;
            let co1 = (co0 + out.n).min(co_end);
            if co0 >= co1 {
                continue;
            }
            let mut first = true;
            let mut w_c0 = 0;
            for act in inputs {
                assert_eq!(
                    act.geom, g,
                    "{}: inputs and output differ in geometry",
                    self.kernel.name
                );
                for chunk in &act.chunks {
                    let params = Params {
                        w: g.w,
                        h: g.h,
                        tiles_x,
                        tiles,
                        stride: g.stride,
                        plane: g.plane(),
                        cin: chunk.n,
                        w_c0: w_c0 + chunk.c0,
                        cout4: weights.cout_padded / 4,
                        co0,
                        co_end: co1,
                        out_c0: co_begin + out.c0,
                        accumulate: (!first) as u32,
                        _pad: [0; 3],
                    };
                    rec.dispatch(
                        &self.kernel,
                        &params,
                        &[&chunk.buffer, &weights.weight, &weights.bias, &out.buffer],
                        [tiles.div_ceil(64), (co1 - co0).div_ceil(t.channels), 1],
                    );
                    first = false;
                }
                w_c0 += act.channels;
            }
        }
    }
}
