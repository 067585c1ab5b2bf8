//! DISK's U-Net weights (`weights/disk_depth.safetensors`), checked by name and shape.

use std::path::Path;

use crate::error::Result;
use crate::tensors::{Tensor, TensorFile};
use crate::weights::pretrained::Pretrained;

/// Input channels of the down blocks' convolutions; block i maps `DOWN[i]` to `DOWN[i + 1]`.
pub const DOWN: [usize; 6] = [3, 16, 32, 64, 64, 64];
/// Output channels of the up blocks.
pub const UP: [usize; 4] = [64, 64, 64, 129];
/// Descriptor width (channels 0..128 of the last block; channel 128 is the heatmap).
pub const DESC_DIM: usize = 128;

/// One conv block: PReLU weight (absent for the first block, which has no norm or gate),
/// conv weight `[cout, cin, 5, 5]` and bias.
#[derive(Clone, Debug)]
pub struct BlockWeights {
    /// `[cin]` PReLU weights.
    pub prelu: Option<Tensor>,
    /// `[cout, cin, 5, 5]`.
    pub weight: Tensor,
    /// `[cout]`.
    pub bias: Tensor,
}

/// The U-Net: `Unet(in_features=3, size=5, down=[16, 32, 64, 64, 64], up=[64, 64, 64, 129])`.
#[derive(Clone, Debug)]
pub struct DiskWeights {
    /// `unet.path_down.{0..4}.1.{1,3}.*`.
    pub down: Vec<BlockWeights>,
    /// `unet.path_up.{0..3}.conv.{1,3}.*`; up block j takes the upsampled bottom and the
    /// skip of level 3 − j, concatenated in that order.
    pub up: Vec<BlockWeights>,
}

impl DiskWeights {
    /// The DISK "depth" extractor weights from the cache (fetched first if needed).
    pub fn depth() -> Result<Self> {
        Self::from_file(Pretrained::DiskDepth.path()?)
    }

    /// Reads a safetensors file with kornia's tensor names.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_tensors(&TensorFile::open(path)?)
    }

    /// Takes the tensors from a parsed file, checking every shape.
    pub fn from_tensors(f: &TensorFile) -> Result<Self> {
        let block = |prefix: &str, cin: usize, cout: usize, gate: bool| -> Result<BlockWeights> {
            Ok(BlockWeights {
                prelu: if gate {
                    Some(f.f32_exact(&format!("{prefix}.1.weight"), &[cin])?)
                } else {
                    None
                },
                weight: f.f32_exact(&format!("{prefix}.3.weight"), &[cout, cin, 5, 5])?,
                bias: f.f32_exact(&format!("{prefix}.3.bias"), &[cout])?,
            })
        };
        let mut down = Vec::new();
        for i in 0..5 {
            down.push(block(
                &format!("unet.path_down.{i}.1"),
                DOWN[i],
                DOWN[i + 1],
                i > 0,
            )?);
        }
        let mut up = Vec::new();
        let mut bottom = DOWN[5];
        for j in 0..4 {
            let cin = bottom + DOWN[4 - j];
            up.push(block(&format!("unet.path_up.{j}.conv"), cin, UP[j], true)?);
            bottom = UP[j];
        }
        Ok(Self { down, up })
    }
}
