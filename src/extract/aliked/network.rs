//! ALIKED's dense network (the official `extract_dense_map`) on the GPU: the four blocks at
//! full, 1/2, 1/8 and 1/32 resolution, the 1×1 aggregation convs, and the score head. What
//! SDDH needs of the feature map stays as levels (level 1 at full resolution, levels 2–4
//! packed in one buffer, read upsampled): the 128-channel map itself is never written.
//!
//! The score head's first 1×1 conv over the concatenated levels is split by level: a 1×1 of
//! an upsampled map is the upsampled 1×1 of the map (both are linear), so levels 2–4 each
//! go through their share of the weights at their own resolution, and only 8 channels are
//! upsampled.

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Recorder};

use super::layers::{Act, Columns, Conv, Io, Layers, Level, Size};
use super::weights::{AlikedWeights, Layer};

/// A block's 3×3 layer on the GPU.
enum GpuLayer {
    Conv(Conv),
    Deform { offset: Conv, conv: Conv },
}

impl GpuLayer {
    fn new(gpu: &GpuContext, label: &str, l: &Layer) -> Result<Self> {
        Ok(match l {
            Layer::Conv(c) => Self::Conv(Conv::new(gpu, label, c)?),
            Layer::Deform { offset, conv } => Self::Deform {
                offset: Conv::new(gpu, &format!("{label}.offset"), offset)?,
                conv: Conv::columns(gpu, label, conv)?,
            },
        })
    }
}

struct GpuBlock {
    conv1: GpuLayer,
    conv2: GpuLayer,
    downsample: Option<Conv>,
}

/// The dense network's weights on the GPU.
pub struct Network {
    blocks: Vec<GpuBlock>,
    aggregate: Vec<Conv>,
    /// The score head's first conv, by level (levels 2–4 without bias).
    head0: Vec<Conv>,
    head: Vec<Conv>,
    /// Channels of blocks 1–4.
    pub channels: [u32; 4],
    /// C / 4.
    pub quarter: u32,
}

/// Where a block's layer runs.
struct At {
    level: usize,
    size: Size,
    /// DeformableConv2d's clamp: max(h, w) / 4 of its input.
    max_offset: f32,
}

/// Pooling before blocks 2, 3 and 4.
const POOL: [u32; 4] = [1, 2, 4, 4];
/// Each level's resolution divisor.
pub const SCALE: [u32; 4] = [1, 2, 8, 32];

impl Network {
    /// Uploads the weights.
    pub fn new(gpu: &GpuContext, w: &AlikedWeights) -> Result<Self> {
        let mut blocks = Vec::new();
        for (i, b) in w.blocks.iter().enumerate() {
            let l = format!("aliked.block{}", i + 1);
            blocks.push(GpuBlock {
                conv1: GpuLayer::new(gpu, &format!("{l}.conv1"), &b.conv1)?,
                conv2: GpuLayer::new(gpu, &format!("{l}.conv2"), &b.conv2)?,
                downsample: match &b.downsample {
                    Some(d) => Some(Conv::new(gpu, &format!("{l}.downsample"), d)?),
                    None => None,
                },
            });
        }
        let quarter = w.aggregate[0].cout;
        let mut aggregate = Vec::new();
        let mut head0 = Vec::new();
        for (i, a) in w.aggregate.iter().enumerate() {
            aggregate.push(Conv::new(gpu, &format!("aliked.conv{}", i + 1), a)?);
            let part = w.score[0].inputs(i * quarter..(i + 1) * quarter, i == 0);
            head0.push(Conv::new(gpu, &format!("aliked.score_head.0[{i}]"), &part)?);
        }
        let mut head = Vec::new();
        for (i, s) in w.score[1..].iter().enumerate() {
            head.push(Conv::new(
                gpu,
                &format!("aliked.score_head.{}", 2 * i + 2),
                s,
            )?);
        }
        let widths = w.model.widths();
        Ok(Self {
            blocks,
            aggregate,
            head0,
            head,
            channels: widths.c,
            quarter: quarter as u32,
        })
    }
}

/// The activations of one padded size.
pub struct Activations {
    /// The padded size.
    pub size: Size,
    /// `[3][h][w]`, the padded input.
    pub input: wgpu::Buffer,
    /// Per level: the block's output, a scratch of the same size, the pooled input (levels
    /// 2–4), the identity (2–4), the offsets and columns (3–4).
    out: Vec<wgpu::Buffer>,
    mid: Vec<wgpu::Buffer>,
    pooled: Vec<Option<wgpu::Buffer>>,
    ident: Vec<Option<wgpu::Buffer>>,
    offsets: Vec<Option<wgpu::Buffer>>,
    cols: Vec<Option<wgpu::Buffer>>,
    /// Level 1's aggregated features, `[h][w][C/4]`.
    pub x1: wgpu::Buffer,
    /// Levels 2–4's aggregated features, packed (see [`Activations::levels`]).
    pub packed: wgpu::Buffer,
    /// Each lower level's share of the score head's first conv, packed alike.
    head_packed: wgpu::Buffer,
    /// Levels 2–4's own buffers (the 1×1 convs write from offset 0; copied into `packed`).
    x: Vec<wgpu::Buffer>,
    y: Vec<wgpu::Buffer>,
    /// The score head's 4-channel activations.
    h4: [wgpu::Buffer; 2],
    /// `[1][h][w]`, the score map (sigmoid), padded.
    pub score: wgpu::Buffer,
    /// Bytes held.
    pub bytes: u64,
}

impl Activations {
    /// Buffers for a padded `size` (a multiple of 32 both ways) and `net`'s widths; a
    /// buffer above the device's binding limit is an error naming the size.
    pub fn new(gpu: &GpuContext, net: &Network, size: Size) -> Result<Self> {
        let limits = gpu.limits();
        let max = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let mut bytes = 0u64;
        let mut alloc = |label: &str, floats: u64| -> Result<wgpu::Buffer> {
            let b = floats.max(1) * 4;
            if b > max {
                return Err(Error::TooLarge(format!(
                    "ALIKED's {label} for a {}×{} image needs {b} bytes in one buffer, this device binds at most {max} (resize the image)",
                    size.w, size.h
                )));
            }
            bytes += b;
            gpu.storage(&format!("aliked.{label}"), b)
        };
        let c = net.channels;
        let q = net.quarter as u64;
        let full = size.pixels();
        let input = alloc("input", 3 * full)?;
        let (mut out, mut mid) = (Vec::new(), Vec::new());
        let (mut pooled, mut ident, mut offsets, mut cols) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let cin = [3, c[0], c[1], c[2]];
        for i in 0..4 {
            let px = size.scaled_down(SCALE[i]).pixels();
            out.push(alloc(&format!("block{}", i + 1), c[i] as u64 * px)?);
            mid.push(alloc(&format!("block{}.mid", i + 1), c[i] as u64 * px)?);
            pooled.push(match i {
                0 => None,
                _ => Some(alloc(&format!("pool{}", i + 1), cin[i] as u64 * px)?),
            });
            ident.push(match i {
                0 => None,
                _ => Some(alloc(
                    &format!("block{}.identity", i + 1),
                    c[i] as u64 * px,
                )?),
            });
            offsets.push(match i {
                0 | 1 => None,
                _ => Some(alloc(&format!("block{}.offsets", i + 1), 18 * px)?),
            });
            cols.push(match i {
                0 | 1 => None,
                _ => Some(alloc(
                    &format!("block{}.columns", i + 1),
                    9 * cin[i].max(c[i]) as u64 * px,
                )?),
            });
        }
        let x1 = alloc("x1", q * full)?;
        let lower: u64 = (1..4).map(|i| size.scaled_down(SCALE[i]).pixels()).sum();
        let packed = alloc("levels", q * lower)?;
        let head_packed = alloc("head.levels", 8 * lower)?;
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (i, scale) in SCALE.iter().enumerate().skip(1) {
            let px = size.scaled_down(*scale).pixels();
            x.push(alloc(&format!("x{}", i + 1), q * px)?);
            y.push(alloc(&format!("head.y{}", i + 1), 8 * px)?);
        }
        let h4 = [alloc("head.h1", 4 * full)?, alloc("head.h2", 4 * full)?];
        let score = alloc("score", full)?;
        Ok(Self {
            size,
            input,
            out,
            mid,
            pooled,
            ident,
            offsets,
            cols,
            x1,
            packed,
            head_packed,
            x,
            y,
            h4,
            score,
            bytes,
        })
    }

    /// Levels 2–4 inside a packed buffer of `channels` planes per level.
    pub fn levels(&self, channels: u32) -> [Level; 3] {
        let full = (self.size.w, self.size.h);
        let mut base = 0u32;
        std::array::from_fn(|i| {
            let s = self.size.scaled_down(SCALE[i + 1]);
            let l = Level::new(base, (s.w, s.h), full);
            base += channels * s.w * s.h;
            l
        })
    }

    /// The 8-channel score-head input (reuses level 1's scratch, free by then).
    fn head_input(&self) -> &wgpu::Buffer {
        &self.mid[0]
    }

    /// Records the network on `self.input`: blocks, aggregation, score head.
    pub fn record(&self, rec: &mut Recorder, layers: &Layers, net: &Network) {
        let c = net.channels;
        let cin = [3, c[0], c[1], c[2]];
        for (i, b) in net.blocks.iter().enumerate() {
            let s = self.size.scaled_down(SCALE[i]);
            rec.stage(
                [
                    "aliked.block1",
                    "aliked.block2",
                    "aliked.block3",
                    "aliked.block4",
                ][i],
            );
            let x = match i {
                0 => &self.input,
                _ => {
                    let src = &self.out[i - 1];
                    let pooled = self.pooled[i].as_ref().expect("pooled");
                    let from = self.size.scaled_down(SCALE[i - 1]);
                    layers.pool(rec, from, cin[i], POOL[i], src, pooled);
                    pooled
                }
            };
            // ResBlock: gate(bn2(conv2(gate(bn1(conv1(x))))) + downsample(x)); ConvBlock
            // gates both without an identity.
            let at = At {
                level: i,
                size: s,
                max_offset: s.w.max(s.h) as f32 / 4.0,
            };
            let mid = &self.mid[i];
            self.layer(rec, layers, &b.conv1, &at, cin[i], Io::new(x, mid));
            let ident = match (&b.downsample, &self.ident[i]) {
                (Some(d), Some(buf)) => {
                    layers.conv(rec, d, s, Io::new(x, buf), Act::None);
                    Some(buf)
                }
                _ => None,
            };
            let io = Io {
                res: ident,
                ..Io::new(mid, &self.out[i])
            };
            self.layer(rec, layers, &b.conv2, &at, c[i], io);
        }
        // The levels are written [h][w][C/4], the layout SDDH reads as vec4; the score
        // head's shares read them so.
        rec.stage("aliked.aggregate");
        let full = self.size;
        let to_hwc = |inp, out| Io {
            hwc_out: true,
            ..Io::new(inp, out)
        };
        let from_hwc = |inp, out| Io {
            hwc_in: true,
            ..Io::new(inp, out)
        };
        let x1 = to_hwc(&self.out[0], &self.x1);
        layers.conv(rec, &net.aggregate[0], full, x1, Act::Selu);
        let xl = self.levels(net.quarter);
        let yl = self.levels(8);
        for i in 1..4 {
            let s = self.size.scaled_down(SCALE[i]);
            let (x, y) = (&self.x[i - 1], &self.y[i - 1]);
            let agg = &net.aggregate[i];
            layers.conv(rec, agg, s, to_hwc(&self.out[i], x), Act::Selu);
            layers.conv(rec, &net.head0[i], s, from_hwc(x, y), Act::None);
            rec.copy(x, 0, &self.packed, xl[i - 1].base as u64 * 4, x.size());
            rec.copy(y, 0, &self.head_packed, yl[i - 1].base as u64 * 4, y.size());
        }
        rec.stage("aliked.score_head");
        let s8 = self.head_input();
        let [h1, h2] = &self.h4;
        layers.conv(rec, &net.head0[0], full, from_hwc(&self.x1, s8), Act::None);
        layers.aggregate(rec, full, 8, yl, &self.head_packed, s8);
        layers.conv(rec, &net.head[0], full, Io::new(s8, h1), Act::Selu);
        layers.conv(rec, &net.head[1], full, Io::new(h1, h2), Act::Selu);
        layers.conv(
            rec,
            &net.head[2],
            full,
            Io::new(h2, &self.score),
            Act::Sigmoid,
        );
    }

    /// One 3×3 layer of block `at.level` (`cin` input channels), SELU after.
    fn layer(&self, rec: &mut Recorder, layers: &Layers, l: &GpuLayer, at: &At, cin: u32, io: Io) {
        let s = at.size;
        match l {
            GpuLayer::Conv(conv) => layers.conv(rec, conv, s, io, Act::Selu),
            GpuLayer::Deform { offset, conv } => {
                let off = self.offsets[at.level].as_ref().expect("offsets");
                let cols = self.cols[at.level].as_ref().expect("columns");
                layers.conv(rec, offset, s, Io::new(io.inp, off), Act::None);
                let b = Columns {
                    inp: io.inp,
                    offsets: off,
                    cols,
                };
                layers.deform_columns(rec, s, cin, at.max_offset, b);
                let on_cols = Io { inp: cols, ..io };
                layers.conv(rec, conv, s, on_cols, Act::Selu);
            }
        }
    }

    /// Block `i`'s output (tests).
    pub fn block(&self, i: usize) -> &wgpu::Buffer {
        &self.out[i]
    }

    /// Level `i`'s (2–4) aggregated features in their own buffer (tests).
    pub fn level(&self, i: usize) -> &wgpu::Buffer {
        &self.x[i - 2]
    }
}
