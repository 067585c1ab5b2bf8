//! The U-Net (kornia `feature/disk/_unets/unet.py`) on the GPU: weights, activations and the
//! forward pass.
//!
//! ```text
//! d0 = conv(image)                                 3 → 16, full resolution, no norm
//! d_i = conv(prelu(norm(avg_pool(d_{i-1}))))       16 → 32 → 64 → 64 → 64, i = 1..4
//! e_{-1} = d4
//! e_j = conv(prelu(norm(cat[up(e_{j-1}), d_{3-j}])))  128 → 64, 128 → 64, 96 → 64, 80 → 129
//! ```
//!
//! Norm and PReLU are per channel, so a concatenation is a list of activations, each
//! normalised in place (the skips are not needed raw once the down path is done).
//! The last block's 128 descriptor channels are only computed at the keypoints
//! ([`Head::Sparse`]); [`Head::Dense`] computes all 129 channels everywhere (tests).

use crate::error::Result;
use crate::gpu::{GpuContext, Recorder};

use super::act::{Act, Geometry};
use super::blocks::Blocks;
use super::conv::{Conv, ConvSingle, ConvWeights, Describe, Tile};
use super::weights::{DiskWeights, DESC_DIM, DOWN, UP};

/// The U-Net's weights on the GPU.
pub struct UnetWeights {
    down: Vec<ConvWeights>,
    up: Vec<ConvWeights>,
    /// PReLU weights of down blocks 1..4 (index 0 unused) and of the up blocks.
    down_alpha: Vec<Option<wgpu::Buffer>>,
    up_alpha: Vec<wgpu::Buffer>,
}

impl UnetWeights {
    /// Uploads the weights.
    pub fn new(gpu: &GpuContext, w: &DiskWeights) -> Result<Self> {
        let mut down = Vec::new();
        let mut down_alpha = Vec::new();
        for (i, b) in w.down.iter().enumerate() {
            down.push(ConvWeights::new(
                gpu,
                &format!("disk.down{i}"),
                &b.weight,
                &b.bias,
                None,
            )?);
            down_alpha.push(match &b.prelu {
                Some(a) => Some(gpu.upload(&format!("disk.down{i}.prelu"), &a.data)?),
                None => None,
            });
        }
        let mut up = Vec::new();
        let mut up_alpha = Vec::new();
        for (j, b) in w.up.iter().enumerate() {
            let single = (j == 3).then_some(DESC_DIM as u32);
            up.push(ConvWeights::new(
                gpu,
                &format!("disk.up{j}"),
                &b.weight,
                &b.bias,
                single,
            )?);
            let a = b.prelu.as_ref().expect("up blocks have a PReLU");
            up_alpha.push(gpu.upload(&format!("disk.up{j}.prelu"), &a.data)?);
        }
        Ok(Self {
            down,
            up,
            down_alpha,
            up_alpha,
        })
    }

    /// The last block's weights (descriptors at keypoints).
    pub fn head(&self) -> &ConvWeights {
        &self.up[3]
    }
}

/// The kernels of the forward pass.
pub struct UnetKernels {
    conv: Conv,
    single: ConvSingle,
    /// Descriptors at keypoints.
    pub describe: Describe,
    blocks: Blocks,
}

/// Loop iterations of the worst invocation of the U-Net's kernels on a `w × h` (padded)
/// image: the instance-norm statistics of a full-resolution channel dominate (one workgroup
/// of 256 walks every row; Mesa 22.3.6's count, see `kernels::self_attention`), the
/// convolutions loop over at most 128 input channels of 5 rows, then store their tile in a
/// loop of at most 16 vec4s.
pub fn loop_iterations(w: u32, h: u32) -> u64 {
    let cols = (w as u64 + 5) / 4;
    let stats = h as u64 * (cols.div_ceil(256) + 2) + 11;
    let conv = 128 * 6 + 1 + 17;
    stats.max(conv)
}

impl UnetKernels {
    /// Compiles the kernels.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        let tile = Tile::for_adapter(gpu);
        Ok(Self {
            conv: Conv::new(gpu, tile)?,
            single: ConvSingle::new(gpu)?,
            describe: Describe::new(gpu)?,
            blocks: Blocks::new(gpu)?,
        })
    }
}

/// What the last block computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Head {
    /// The heatmap over the top-left `w × h` (the image); descriptors later, at keypoints.
    Sparse {
        /// Image width inside the padded planes.
        w: u32,
        /// Image height.
        h: u32,
    },
    /// All 129 channels over the padded planes.
    Dense,
}

/// Activations of one padded input size.
pub struct UnetActs {
    /// The padded input image (3 channels).
    pub image: Act,
    /// Down-path outputs d0..d4 (d0..d3 are the skips, normalised in place by the up path).
    down: Vec<Act>,
    /// Pooled inputs of down blocks 1..4 (index 0 unused: empty).
    pooled: Vec<Act>,
    /// Upsampled bottoms of up blocks 0..3.
    upsampled: Vec<Act>,
    /// Outputs of up blocks 0..2.
    up: Vec<Act>,
    /// The last block's output: channel 128 (sparse) or all 129 (dense).
    pub out: Act,
    moments: wgpu::Buffer,
    head: Head,
}

impl UnetActs {
    /// Activations for a `w × h` input (multiples of 16).
    pub fn new(gpu: &GpuContext, w: u32, h: u32, head: Head) -> Result<Self> {
        assert!(w.is_multiple_of(16) && h.is_multiple_of(16) && w > 0 && h > 0);
        let mut geoms = vec![Geometry::new(w, h)];
        for i in 1..5 {
            geoms.push(geoms[i - 1].half());
        }
        let image = Act::new(gpu, "disk.image", geoms[0], 3)?;
        let mut down = Vec::new();
        let mut pooled = Vec::new();
        for i in 0..5 {
            down.push(Act::new(
                gpu,
                &format!("disk.d{i}"),
                geoms[i],
                DOWN[i + 1] as u32,
            )?);
            let cin = if i == 0 { 0 } else { DOWN[i] as u32 };
            pooled.push(Act::new(gpu, &format!("disk.pooled{i}"), geoms[i], cin)?);
        }
        let mut upsampled = Vec::new();
        let mut up = Vec::new();
        let mut bottom = DOWN[5] as u32;
        for j in 0..4 {
            let g = geoms[3 - j];
            upsampled.push(Act::new(gpu, &format!("disk.upsampled{j}"), g, bottom)?);
            if j < 3 {
                up.push(Act::new(gpu, &format!("disk.e{j}"), g, UP[j] as u32)?);
            }
            bottom = UP[j] as u32;
        }
        let out = match head {
            Head::Sparse { .. } => Act::new(gpu, "disk.heatmap", geoms[0], 1)?,
            Head::Dense => Act::new(gpu, "disk.dense", geoms[0], UP[3] as u32)?,
        };
        Ok(Self {
            image,
            down,
            pooled,
            upsampled,
            up,
            out,
            moments: gpu.storage("disk.moments", 2 * 4 * 256)?,
            head,
        })
    }

    /// Bytes of GPU memory held.
    pub fn bytes(&self) -> u64 {
        [&self.image, &self.out]
            .into_iter()
            .chain(&self.down)
            .chain(&self.pooled)
            .chain(&self.upsampled)
            .chain(&self.up)
            .map(|a| a.bytes())
            .sum()
    }

    /// The normalised inputs of the last block (its descriptors are computed from them).
    pub fn head_inputs(&self) -> [&Act; 2] {
        [&self.upsampled[3], &self.down[0]]
    }

    /// Records the forward pass from `self.image` to `self.out`.
    pub fn record(&self, rec: &mut Recorder, k: &UnetKernels, w: &UnetWeights) {
        const DOWN_STAGES: [&str; 5] = [
            "disk.conv.down0",
            "disk.conv.down1",
            "disk.conv.down2",
            "disk.conv.down3",
            "disk.conv.down4",
        ];
        const UP_STAGES: [&str; 4] = [
            "disk.conv.up0",
            "disk.conv.up1",
            "disk.conv.up2",
            "disk.conv.up3",
        ];
        let b = &k.blocks;
        rec.stage(DOWN_STAGES[0]);
        k.conv.record(
            rec,
            &w.down[0],
            &[&self.image],
            &self.down[0],
            0,
            DOWN[1] as u32,
        );
        for i in 1..5 {
            b.pool(rec, &self.down[i - 1], &self.pooled[i]);
            let alpha = w.down_alpha[i].as_ref().expect("PReLU");
            b.norm(rec, &self.pooled[i], alpha, 0, &self.moments);
            rec.stage(DOWN_STAGES[i]);
            k.conv.record(
                rec,
                &w.down[i],
                &[&self.pooled[i]],
                &self.down[i],
                0,
                DOWN[i + 1] as u32,
            );
        }
        for j in 0..4 {
            let bottom = if j == 0 {
                &self.down[4]
            } else {
                &self.up[j - 1]
            };
            let (u, skip) = (&self.upsampled[j], &self.down[3 - j]);
            b.upsample(rec, bottom, u);
            b.norm(rec, u, &w.up_alpha[j], 0, &self.moments);
            b.norm(rec, skip, &w.up_alpha[j], u.channels, &self.moments);
            rec.stage(UP_STAGES[j]);
            let inputs = [u, skip];
            if j < 3 {
                k.conv
                    .record(rec, &w.up[j], &inputs, &self.up[j], 0, UP[j] as u32);
            } else {
                match self.head {
                    Head::Sparse { w: iw, h: ih } => {
                        k.single.record(rec, &w.up[3], &inputs, &self.out, iw, ih)
                    }
                    Head::Dense => {
                        k.conv
                            .record(rec, &w.up[3], &inputs, &self.out, 0, UP[3] as u32)
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn statistics_dominate_large_images() {
        assert_eq!(super::loop_iterations(1024, 512), 2059);
        assert_eq!(super::loop_iterations(2048, 1024), 5131);
        assert_eq!(super::loop_iterations(64, 64), 786);
        // Mesa 22.3.6's budget holds a 7,000-pixel square, not a 7,168 one.
        assert!(super::loop_iterations(7000, 7000) <= 65_535);
        assert!(super::loop_iterations(7168, 7168) > 65_535);
    }
}
