//! ALIKED's weights (a converted `aliked-*.pth`, the official parameter names), checked by name
//! and shape, with each BatchNorm folded into the convolution before it.

use std::path::Path;

use crate::error::Result;
use crate::tensors::TensorFile;

use super::{AlikedModel, Widths};

/// BatchNorm2d's eps.
pub const BN_EPS: f64 = 1e-5;

/// One convolution: `[cout][cin][taps]` weights and a bias (zeros where the module has
/// none), taps = K² in row-major (ky, kx) order.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvWeights {
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// K².
    pub taps: usize,
    /// `[cout][cin][taps]`.
    pub weight: Vec<f32>,
    /// `[cout]`.
    pub bias: Vec<f32>,
}

impl ConvWeights {
    /// `{name}.weight` `[cout, cin, k, k]` and `{name}.bias` (zeros when `bias` is false),
    /// checked by shape.
    pub(crate) fn read(
        f: &TensorFile,
        name: &str,
        cout: usize,
        cin: usize,
        k: usize,
        bias: bool,
    ) -> Result<Self> {
        let w = f.f32_exact(&format!("{name}.weight"), &[cout, cin, k, k])?;
        let bias = match bias {
            true => f.f32_exact(&format!("{name}.bias"), &[cout])?.data,
            false => vec![0.0; cout],
        };
        Ok(Self {
            cout,
            cin,
            taps: k * k,
            weight: w.data,
            bias,
        })
    }

    /// `bn(conv(x))` as one convolution: weights scaled by γ/√(σ² + eps), bias
    /// β − μ·γ/√(σ² + eps) (+ the conv's own bias, scaled).
    fn fold(mut self, f: &TensorFile, bn: &str) -> Result<Self> {
        let get = |n: &str| {
            f.f32_exact(&format!("{bn}.{n}"), &[self.cout])
                .map(|t| t.data)
        };
        let (gamma, beta) = (get("weight")?, get("bias")?);
        let (mean, var) = (get("running_mean")?, get("running_var")?);
        let per = self.cin * self.taps;
        for co in 0..self.cout {
            let s = gamma[co] as f64 / (var[co] as f64 + BN_EPS).sqrt();
            for w in &mut self.weight[co * per..(co + 1) * per] {
                *w = (*w as f64 * s) as f32;
            }
            self.bias[co] = ((self.bias[co] as f64 - mean[co] as f64) * s + beta[co] as f64) as f32;
        }
        Ok(self)
    }

    /// Input channels `range` only (the score head's first 1×1 conv, split by level).
    pub fn inputs(&self, range: std::ops::Range<usize>, with_bias: bool) -> Self {
        let n = range.len();
        let mut weight = Vec::with_capacity(self.cout * n * self.taps);
        for co in 0..self.cout {
            let row = &self.weight[co * self.cin * self.taps..][..self.cin * self.taps];
            weight.extend_from_slice(&row[range.start * self.taps..range.end * self.taps]);
        }
        Self {
            cout: self.cout,
            cin: n,
            taps: self.taps,
            weight,
            bias: match with_bias {
                true => self.bias.clone(),
                false => vec![0.0; self.cout],
            },
        }
    }

    /// The kernels' layout: `[cin][taps][cout4 · 4]`, output channels innermost, zero-padded.
    pub fn gpu_layout(&self) -> Vec<f32> {
        let c4 = self.cout.div_ceil(4) * 4;
        let mut out = vec![0.0; self.cin * self.taps * c4];
        for co in 0..self.cout {
            for ci in 0..self.cin {
                for t in 0..self.taps {
                    out[(ci * self.taps + t) * c4 + co] =
                        self.weight[(co * self.cin + ci) * self.taps + t];
                }
            }
        }
        out
    }

    /// The bias padded to whole vec4s.
    pub fn gpu_bias(&self) -> Vec<f32> {
        let mut b = self.bias.clone();
        b.resize(self.cout.div_ceil(4) * 4, 0.0);
        b
    }
}

/// A 3×3 layer of a block: a convolution, or a deformable one with its offset convolution.
#[derive(Clone, Debug, PartialEq)]
pub enum Layer {
    /// `nn.Conv2d(3×3, padding 1)` (BatchNorm folded).
    Conv(ConvWeights),
    /// `DeformableConv2d`: `offset_conv` (3×3 to 18 channels, with bias) and the regular
    /// weights (BatchNorm folded).
    Deform {
        /// 18 offset channels, (dy, dx) per tap.
        offset: ConvWeights,
        /// The regular conv.
        conv: ConvWeights,
    },
}

/// Block 1 (`ConvBlock`) or 2–4 (`ResBlock`, with its 1×1 downsample of the identity).
#[derive(Clone, Debug, PartialEq)]
pub struct BlockWeights {
    /// conv1 · bn1.
    pub conv1: Layer,
    /// conv2 · bn2.
    pub conv2: Layer,
    /// The identity's 1×1 conv (with bias); `None` for block 1, which adds none.
    pub downsample: Option<ConvWeights>,
}

/// SDDH, the descriptor head.
#[derive(Clone, Debug, PartialEq)]
pub struct SddhWeights {
    /// `offset_conv.0`: K×K, C → 2M, with bias.
    pub offset0: ConvWeights,
    /// `offset_conv.2`: 1×1, 2M → 2M, with bias.
    pub offset1: ConvWeights,
    /// `sf_conv`: 1×1, C → C, no bias.
    pub sf: ConvWeights,
    /// `agg_weights` `[M][C][C]`.
    pub agg: Vec<f32>,
}

/// One ALIKED model's weights.
#[derive(Clone, Debug, PartialEq)]
pub struct AlikedWeights {
    /// Which model.
    pub model: AlikedModel,
    /// Blocks 1–4.
    pub blocks: [BlockWeights; 4],
    /// `conv1`..`conv4`: 1×1 to C/4 channels (no bias), each followed by SELU.
    pub aggregate: [ConvWeights; 4],
    /// `score_head.{0,2,4,6}`: 1×1 C → 8, then 3×3 8 → 4, 4 → 4, 4 → 1 (no biases).
    pub score: [ConvWeights; 4],
    /// The descriptor head.
    pub sddh: SddhWeights,
}

impl AlikedWeights {
    /// `model`'s released weights from the cache (fetched first if needed).
    pub fn pretrained(model: AlikedModel) -> Result<Self> {
        Self::from_file(model, model.weights().path()?)
    }

    /// Reads a converted checkpoint of `model`.
    pub fn from_file(model: AlikedModel, path: impl AsRef<Path>) -> Result<Self> {
        Self::from_tensors(model, &TensorFile::open(path)?)
    }

    /// Takes the tensors from a parsed file, checking every shape against `model`'s widths.
    pub fn from_tensors(model: AlikedModel, f: &TensorFile) -> Result<Self> {
        let Widths { c, dim, k, m } = model.widths();
        let (c, dim, k, m) = (c.map(|v| v as usize), dim as usize, k as usize, m as usize);
        let cins = [3, c[0], c[1], c[2]];
        let layer = |name: &str,
                     cin: usize,
                     cout: usize,
                     bn: &str,
                     deform: bool|
         -> Result<Layer> {
            Ok(match deform {
                false => Layer::Conv(ConvWeights::read(f, name, cout, cin, 3, false)?.fold(f, bn)?),
                true => Layer::Deform {
                    offset: ConvWeights::read(f, &format!("{name}.offset_conv"), 18, cin, 3, true)?,
                    conv: ConvWeights::read(
                        f,
                        &format!("{name}.regular_conv"),
                        cout,
                        cin,
                        3,
                        false,
                    )?
                    .fold(f, bn)?,
                },
            })
        };
        let block = |i: usize| -> Result<BlockWeights> {
            let b = format!("block{}", i + 1);
            let deform = i >= 2;
            Ok(BlockWeights {
                conv1: layer(
                    &format!("{b}.conv1"),
                    cins[i],
                    c[i],
                    &format!("{b}.bn1"),
                    deform,
                )?,
                conv2: layer(
                    &format!("{b}.conv2"),
                    c[i],
                    c[i],
                    &format!("{b}.bn2"),
                    deform,
                )?,
                downsample: match i {
                    0 => None,
                    _ => Some(ConvWeights::read(
                        f,
                        &format!("{b}.downsample"),
                        c[i],
                        cins[i],
                        1,
                        true,
                    )?),
                },
            })
        };
        let agg =
            |i: usize| ConvWeights::read(f, &format!("conv{}", i + 1), dim / 4, c[i], 1, false);
        let score = [
            ConvWeights::read(f, "score_head.0", 8, dim, 1, false)?,
            ConvWeights::read(f, "score_head.2", 4, 8, 3, false)?,
            ConvWeights::read(f, "score_head.4", 4, 4, 3, false)?,
            ConvWeights::read(f, "score_head.6", 1, 4, 3, false)?,
        ];
        let sddh = SddhWeights {
            offset0: ConvWeights::read(f, "desc_head.offset_conv.0", 2 * m, dim, k, true)?,
            offset1: ConvWeights::read(f, "desc_head.offset_conv.2", 2 * m, 2 * m, 1, true)?,
            sf: ConvWeights::read(f, "desc_head.sf_conv", dim, dim, 1, false)?,
            agg: f.f32_exact("desc_head.agg_weights", &[m, dim, dim])?.data,
        };
        Ok(Self {
            model,
            blocks: [block(0)?, block(1)?, block(2)?, block(3)?],
            aggregate: [agg(0)?, agg(1)?, agg(2)?, agg(3)?],
            score,
            sddh,
        })
    }
}
