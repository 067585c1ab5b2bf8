//! SuperPoint's weights: a converted `superpoint_v1.pth` (the official state_dict names,
//! `conv1a.weight` … `convDb.bias`), every tensor checked by name and shape.

use std::path::Path;

use crate::error::Result;
use crate::extract::aliked::weights::ConvWeights;
use crate::tensors::TensorFile;

/// Descriptor width (the official `descriptor_dim`).
pub const DESC_DIM: usize = 256;
/// Logits per 8×8 cell: 64 pixels and the dustbin.
pub const CELL_LOGITS: usize = 65;

/// The encoder's convolutions, in order, with (cin, cout): each is followed by ReLU, and
/// every second one but the last by 2×2 max pooling.
pub const ENCODER: [(&str, usize, usize); 8] = [
    ("conv1a", 1, 64),
    ("conv1b", 64, 64),
    ("conv2a", 64, 64),
    ("conv2b", 64, 64),
    ("conv3a", 64, 128),
    ("conv3b", 128, 128),
    ("conv4a", 128, 128),
    ("conv4b", 128, 128),
];

/// The network's weights, as the official module holds them.
#[derive(Clone, Debug, PartialEq)]
pub struct SuperPointWeights {
    /// conv1a … conv4b (3×3).
    pub encoder: Vec<ConvWeights>,
    /// convPa (3×3, 128 → 256).
    pub conv_pa: ConvWeights,
    /// convPb (1×1, 256 → 65).
    pub conv_pb: ConvWeights,
    /// convDa (3×3, 128 → 256).
    pub conv_da: ConvWeights,
    /// convDb (1×1, 256 → 256).
    pub conv_db: ConvWeights,
}

impl SuperPointWeights {
    /// Reads a converted checkpoint.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_tensors(&TensorFile::open(path)?)
    }

    /// Takes the tensors from a parsed file (F32, or F16), checking every shape.
    pub fn from_tensors(f: &TensorFile) -> Result<Self> {
        let encoder = ENCODER
            .iter()
            .map(|&(name, cin, cout)| ConvWeights::read(f, name, cout, cin, 3, true))
            .collect::<Result<Vec<_>>>()?;
        let c4 = ENCODER[7].2;
        Ok(Self {
            encoder,
            conv_pa: ConvWeights::read(f, "convPa", 256, c4, 3, true)?,
            conv_pb: ConvWeights::read(f, "convPb", CELL_LOGITS, 256, 1, true)?,
            conv_da: ConvWeights::read(f, "convDa", 256, c4, 3, true)?,
            conv_db: ConvWeights::read(f, "convDb", DESC_DIM, 256, 1, true)?,
        })
    }
}
