//! SuperPoint's network on the GPU, on ALIKED's layers (`aliked/layers.rs`: the 3×3 and 1×1
//! convolutions with ReLU, max pooling): the grayscale conversion, the VGG encoder (eight
//! 3×3 convs with ReLU, 2×2 max pooling after the 2nd, 4th and 6th), the detector head
//! (convPa + ReLU, convPb: 65 logits per 8×8 cell) and the descriptor head (convDa + ReLU,
//! convDb: 256 channels per cell). Planes are dense `[c][h][w]`; the full-resolution
//! levels are split in channel halves ([`HALF`]).

use std::ops::Range;

use crate::error::Result;
use crate::extract::aliked::layers::{Act, Conv, Io, Layers, Padding, Size};
use crate::extract::aliked::weights::ConvWeights;
use crate::extract::disk::act::Act as ImagePlanes;
use crate::gpu::{GpuContext, Recorder};

use super::weights::{SuperPointWeights, CELL_LOGITS, DESC_DIM, ENCODER};

/// kornia's `rgb_to_grayscale` weights (R, G, B), applied to the [0, 1] image as the
/// official forward does.
pub const GRAY: [f32; 3] = [0.299, 0.587, 0.114];

/// Channels per buffer at full resolution: conv1a's and conv1b's 64 channels are kept as two
/// halves, so that a 1024 × 1024 image's planes (128 MiB per half) fit the storage binding
/// of devices that bind at most 128 MiB (lavapipe, browsers).
pub const HALF: usize = 32;

/// The network's weights on the GPU.
pub struct Network {
    gray: Conv,
    /// conv1a, by output half.
    conv1a: [Conv; 2],
    /// conv1b, by output half, then input half (the first with the bias).
    conv1b: [[Conv; 2]; 2],
    /// conv2a, by input half (the first with the bias).
    conv2a: [Conv; 2],
    /// conv2b … conv4b.
    rest: Vec<Conv>,
    conv_pa: Conv,
    conv_pb: Conv,
    conv_da: Conv,
    conv_db: Conv,
}

/// Output channels `outs` of `c` over its input channels `ins` (the bias only with `bias`).
fn part(c: &ConvWeights, outs: Range<usize>, ins: Range<usize>, bias: bool) -> ConvWeights {
    let w = c.inputs(ins, bias);
    let per = w.cin * w.taps;
    ConvWeights {
        cout: outs.len(),
        cin: w.cin,
        taps: w.taps,
        weight: w.weight[outs.start * per..outs.end * per].to_vec(),
        bias: w.bias[outs].to_vec(),
    }
}

impl Network {
    /// Uploads `w`.
    pub fn new(gpu: &GpuContext, w: &SuperPointWeights) -> Result<Self> {
        let gray = ConvWeights {
            cout: 1,
            cin: 3,
            taps: 1,
            weight: GRAY.to_vec(),
            bias: vec![0.0],
        };
        let up = |label: &str, c: &ConvWeights| Conv::new(gpu, &format!("superpoint.{label}"), c);
        let e = &w.encoder;
        let halves = [0..HALF, HALF..2 * HALF];
        let [h0, h1] = halves.clone();
        Ok(Self {
            gray: up("gray", &gray)?,
            conv1a: [
                up("conv1a.0", &part(&e[0], h0.clone(), 0..1, true))?,
                up("conv1a.1", &part(&e[0], h1.clone(), 0..1, true))?,
            ],
            conv1b: [
                [
                    up("conv1b.00", &part(&e[1], h0.clone(), h0.clone(), true))?,
                    up("conv1b.01", &part(&e[1], h0.clone(), h1.clone(), false))?,
                ],
                [
                    up("conv1b.10", &part(&e[1], h1.clone(), h0.clone(), true))?,
                    up("conv1b.11", &part(&e[1], h1.clone(), h1.clone(), false))?,
                ],
            ],
            conv2a: [
                up("conv2a.0", &part(&e[2], 0..e[2].cout, h0, true))?,
                up("conv2a.1", &part(&e[2], 0..e[2].cout, h1, false))?,
            ],
            rest: e[3..]
                .iter()
                .zip(&ENCODER[3..])
                .map(|(c, (name, ..))| up(name, c))
                .collect::<Result<Vec<_>>>()?,
            conv_pa: up("convPa", &w.conv_pa)?,
            conv_pb: up("convPb", &w.conv_pb)?,
            conv_da: up("convDa", &w.conv_da)?,
            conv_db: up("convDb", &w.conv_db)?,
        })
    }

    /// Loop iterations of the worst invocation: a 3×3 over 128 input planes × 3 rows, or
    /// convDb's 1×1 over 256 planes.
    pub fn loop_iterations(&self) -> u64 {
        let c4 = ENCODER[7].2 as u64;
        (3 * c4 + 1).max(DESC_DIM as u64 + 1)
    }
}

/// The activations of one image size: five buffers of 32 full-resolution planes (the two
/// halves of conv1a's output, of conv1b's, and a partial sum), reused at the lower levels,
/// and the heads' outputs.
pub struct Activations {
    /// The (resized) image size.
    pub size: Size,
    /// The cells: the encoder's output size, 1/8 (floored thrice).
    pub cells: Size,
    a: [wgpu::Buffer; 2],
    b: [wgpu::Buffer; 2],
    tmp: wgpu::Buffer,
    /// convPb's output, `[65][cells]`.
    pub logits: wgpu::Buffer,
    /// convDb's output, `[256][cells]` (normalised in place by the descriptor stage).
    pub descriptors: wgpu::Buffer,
    /// Bytes held.
    pub bytes: u64,
}

impl Activations {
    /// Buffers for a `size` image.
    pub fn new(gpu: &GpuContext, size: Size) -> Result<Self> {
        let cells = size.scaled_down(2).scaled_down(2).scaled_down(2);
        let s = |label: &str, floats: u64| gpu.storage(&format!("superpoint.{label}"), floats * 4);
        let half = HALF as u64 * size.pixels();
        let a = [s("act.a0", half)?, s("act.a1", half)?];
        let b = [s("act.b0", half)?, s("act.b1", half)?];
        let tmp = s("act.partial", half)?;
        let logits = s("logits", CELL_LOGITS as u64 * cells.pixels())?;
        let descriptors = s("dense_descriptors", DESC_DIM as u64 * cells.pixels())?;
        let bytes = 5 * tmp.size() + logits.size() + descriptors.size();
        Ok(Self {
            size,
            cells,
            a,
            b,
            tmp,
            logits,
            descriptors,
            bytes,
        })
    }

    /// The encoder's output (conv4b after ReLU), `[128][cells]`, once recorded.
    pub fn encoder(&self) -> &wgpu::Buffer {
        &self.b[1]
    }

    /// Records the network on the preprocessed RGB `image` (DISK's plane layout).
    pub fn record(&self, rec: &mut Recorder, layers: &Layers, net: &Network, image: &ImagePlanes) {
        let ([a0, a1], [b0, b1], tmp) = (&self.a, &self.b, &self.tmp);
        let s = self.size;
        rec.stage("superpoint.encoder");
        let dense = Padding {
            image: s,
            padded: s,
            before: (0, 0),
        };
        layers.pad(rec, image, dense, tmp);
        layers.conv(rec, &net.gray, s, Io::new(tmp, b0), Act::None);
        layers.conv_wide(rec, &net.conv1a[0], s, Io::new(b0, a0), Act::Relu);
        layers.conv_wide(rec, &net.conv1a[1], s, Io::new(b0, a1), Act::Relu);
        // A conv over two input halves: the first half's sum (with the bias) is the
        // second's residual.
        let split = |rec: &mut Recorder, parts: &[Conv; 2], s: Size, out: &wgpu::Buffer| {
            layers.conv_wide(rec, &parts[0], s, Io::new(a0, tmp), Act::None);
            let io = Io {
                res: Some(tmp),
                ..Io::new(a1, out)
            };
            layers.conv_wide(rec, &parts[1], s, io, Act::Relu);
        };
        split(rec, &net.conv1b[0], s, b0);
        split(rec, &net.conv1b[1], s, b1);
        let c1 = HALF as u32;
        layers.max_pool(rec, s, c1, 2, b0, a0);
        layers.max_pool(rec, s, c1, 2, b1, a1);
        let s2 = s.scaled_down(2);
        split(rec, &net.conv2a, s2, b0);
        // conv2b b0→b1, pool b1→b0, conv3a b0→b1, conv3b b1→b0, pool b0→b1, conv4a b1→b0,
        // conv4b b0→b1.
        let mut size = s2;
        let (mut src, mut dst) = (b0, b1);
        for (i, conv) in net.rest.iter().enumerate() {
            layers.conv_wide(rec, conv, size, Io::new(src, dst), Act::Relu);
            std::mem::swap(&mut src, &mut dst);
            if i == 0 || i == 2 {
                layers.max_pool(rec, size, conv.cout, 2, src, dst);
                size = size.scaled_down(2);
                std::mem::swap(&mut src, &mut dst);
            }
        }
        debug_assert!(std::ptr::eq(src, self.encoder()));
        let c = self.cells;
        rec.stage("superpoint.detector");
        layers.conv_wide(rec, &net.conv_pa, c, Io::new(src, tmp), Act::Relu);
        layers.conv(rec, &net.conv_pb, c, Io::new(tmp, &self.logits), Act::None);
        rec.stage("superpoint.descriptor");
        layers.conv_wide(rec, &net.conv_da, c, Io::new(src, tmp), Act::Relu);
        layers.conv(
            rec,
            &net.conv_db,
            c,
            Io::new(tmp, &self.descriptors),
            Act::None,
        );
    }
}
