//! Features a COLMAP database already holds (`colmap feature_extractor`), as LightGlue takes
//! them: the conversion of COLMAP 4's own SIFT_LIGHTGLUE and ALIKED_LIGHTGLUE matchers
//! (`src/colmap/feature/onnx_matchers.cc`, `FeaturesFromImage`).
//!
//! - Keypoints: COLMAP's pixel centres are at +0.5 of LightGlue's, so x − 0.5, y − 0.5.
//! - SIFT: the uint8 descriptors (COLMAP's extractor stores RootSIFT scaled by 512) as floats,
//!   L2-normalised, and not root-normalised again; scale `(‖(a11, a21)‖ + ‖(a12, a22)‖) / 2`
//!   and orientation `atan2(a21, a11)` (radians) from each keypoint's affine shape.
//! - ALIKED: the descriptors are f32 bytes, taken as they are; no scale or orientation.
//! - COLMAP stores keypoints with 2 columns (x, y: unit scale, no rotation), 4 (x, y, scale,
//!   orientation) or 6 (x, y, a11, a12, a21, a22); each is read as COLMAP reads it.

use crate::error::{Error, Result};
use crate::features::ImageFeatures;

/// COLMAP's `FeatureExtractorType`, the `type` column of its descriptors table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DescriptorType {
    /// `UNDEFINED` (-1): databases from before COLMAP 4 recorded no type; their uint8
    /// 128-D descriptors are SIFT's.
    Undefined,
    /// `SIFT` (0): uint8 RootSIFT × 512.
    Sift,
    /// `ALIKED_N16ROT` (1): f32.
    AlikedN16Rot,
    /// `ALIKED_N32` (2): f32.
    AlikedN32,
    /// A type this version does not know.
    Other(i64),
}

impl DescriptorType {
    /// The type of the column's value.
    pub fn from_column(v: i64) -> Self {
        match v {
            -1 => Self::Undefined,
            0 => Self::Sift,
            1 => Self::AlikedN16Rot,
            2 => Self::AlikedN32,
            o => Self::Other(o),
        }
    }

    /// COLMAP's name of the type.
    pub fn name(self) -> String {
        match self {
            Self::Undefined => "UNDEFINED".into(),
            Self::Sift => "SIFT".into(),
            Self::AlikedN16Rot => "ALIKED_N16ROT".into(),
            Self::AlikedN32 => "ALIKED_N32".into(),
            Self::Other(v) => format!("type {v}"),
        }
    }

    /// Whether the descriptors are SIFT's uint8 ones (also the untyped ones).
    pub fn is_sift(self) -> bool {
        matches!(self, Self::Sift | Self::Undefined)
    }
}

/// One image's rows of the keypoints and descriptors tables, as stored.
#[derive(Clone, Debug)]
pub struct StoredFeatures {
    /// `keypoints.cols`: 2, 4 or 6.
    pub keypoint_cols: usize,
    /// `keypoints.data` as f32, row-major.
    pub keypoints: Vec<f32>,
    /// `descriptors.type`.
    pub descriptor_type: DescriptorType,
    /// `descriptors.rows`.
    pub descriptor_rows: usize,
    /// `descriptors.cols`: bytes per descriptor.
    pub descriptor_cols: usize,
    /// `descriptors.data`.
    pub descriptors: Vec<u8>,
    /// The image's camera's (width, height).
    pub image_size: [u32; 2],
}

impl StoredFeatures {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len() / self.keypoint_cols.max(1)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the keypoints carry a scale and an orientation (4 or 6 columns).
    pub fn has_scale_orientation(&self) -> bool {
        self.keypoint_cols >= 4
    }

    /// The descriptors' width as LightGlue sees them.
    pub fn descriptor_dim(&self) -> usize {
        if self.descriptor_type.is_sift() {
            self.descriptor_cols
        } else {
            self.descriptor_cols / 4
        }
    }

    /// The features as LightGlue takes them (the module's conversion); `name` names the
    /// image in errors. Scale and orientation are kept for SIFT (sift and doghardnet
    /// matchers) and dropped for ALIKED, as COLMAP does.
    pub fn to_lightglue(&self, name: &str) -> Result<ImageFeatures> {
        let bad = |m: String| Error::InvalidInput(format!("{name}: {m}"));
        let cols = self.keypoint_cols;
        if ![2, 4, 6].contains(&cols) || !self.keypoints.len().is_multiple_of(cols) {
            return Err(bad(format!(
                "keypoints with {cols} columns ({} values); COLMAP stores 2, 4 or 6",
                self.keypoints.len()
            )));
        }
        let n = self.len();
        if self.descriptor_rows != n {
            return Err(bad(format!(
                "{n} keypoints but {} descriptors",
                self.descriptor_rows
            )));
        }
        if self.descriptors.len() != n * self.descriptor_cols {
            return Err(bad(format!(
                "descriptors blob of {} bytes for {n} × {}",
                self.descriptors.len(),
                self.descriptor_cols
            )));
        }
        let rows = self.keypoints.chunks_exact(cols);
        let keypoints: Vec<[f32; 2]> = rows.clone().map(|k| [k[0] - 0.5, k[1] - 0.5]).collect();
        if let Some(i) = self.keypoints.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("keypoint {} is not finite", i / cols)));
        }
        let (descriptors, scale_orientation) = match self.descriptor_type {
            t if t.is_sift() => (
                sift_descriptors(&self.descriptors, self.descriptor_cols),
                Some(rows.map(scale_orientation).collect()),
            ),
            DescriptorType::AlikedN16Rot | DescriptorType::AlikedN32 => {
                if !self.descriptor_cols.is_multiple_of(4) {
                    return Err(bad(format!(
                        "{} bytes per ALIKED descriptor is not a whole number of floats",
                        self.descriptor_cols
                    )));
                }
                let d = self
                    .descriptors
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                (d, None)
            }
            t => {
                return Err(bad(format!(
                    "descriptors of {}, which no LightGlue here takes",
                    t.name()
                )))
            }
        };
        Ok(ImageFeatures {
            keypoints,
            scores: vec![0.0; n],
            descriptors,
            descriptor_dim: self.descriptor_dim(),
            image_size: self.image_size,
            scale_orientation,
        })
    }
}

/// SIFT's uint8 descriptors as floats, each L2-normalised (COLMAP's
/// `L2NormalizeFeatureDescriptors`: a zero descriptor stays zero).
pub fn sift_descriptors(bytes: &[u8], dim: usize) -> Vec<f32> {
    let mut out: Vec<f32> = bytes.iter().map(|&b| f32::from(b)).collect();
    for d in out.chunks_exact_mut(dim.max(1)) {
        let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > 0.0 {
            d.iter_mut().for_each(|v| *v /= norm);
        }
    }
    out
}

/// (scale, orientation) of a keypoint row as COLMAP's `FeatureKeypoint` computes them.
fn scale_orientation(k: &[f32]) -> [f32; 2] {
    match k.len() {
        2 => [1.0, 0.0],
        4 => [k[2], k[3]],
        _ => {
            let [a11, a12, a21, a22] = [k[2], k[3], k[4], k[5]];
            let sx = (a11 * a11 + a21 * a21).sqrt();
            let sy = (a12 * a12 + a22 * a22).sqrt();
            [(sx + sy) / 2.0, a21.atan2(a11)]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sift(cols: usize, keypoints: Vec<f32>, descriptors: Vec<u8>) -> StoredFeatures {
        let n = keypoints.len() / cols;
        StoredFeatures {
            keypoint_cols: cols,
            keypoints,
            descriptor_type: DescriptorType::Sift,
            descriptor_rows: n,
            descriptor_cols: descriptors.len() / n.max(1),
            descriptors,
            image_size: [640, 480],
        }
    }

    #[test]
    fn affine_keypoints_give_colmaps_scale_and_orientation() {
        // A keypoint of scale 2 rotated by 30°: a = 2 R(30°).
        let (s, c) = 30f32.to_radians().sin_cos();
        let f = sift(
            6,
            vec![10.5, 20.5, 2.0 * c, -2.0 * s, 2.0 * s, 2.0 * c],
            vec![3, 4],
        );
        let g = f.to_lightglue("a.jpg").unwrap();
        assert_eq!(g.keypoints, [[10.0, 20.0]]);
        let [scale, ori] = g.scale_orientation.unwrap()[0];
        assert!((scale - 2.0).abs() < 1e-6 && (ori - 30f32.to_radians()).abs() < 1e-6);
        assert_eq!(g.descriptors, [0.6, 0.8]);
        assert_eq!(g.descriptor_dim, 2);
    }

    #[test]
    fn two_and_four_columns_read_as_colmap_reads_them() {
        let g = sift(2, vec![1.5, 2.5], vec![0, 0])
            .to_lightglue("a")
            .unwrap();
        assert_eq!(g.scale_orientation.unwrap(), [[1.0, 0.0]]);
        assert_eq!(g.descriptors, [0.0, 0.0], "a zero descriptor stays zero");
        let g = sift(4, vec![1.5, 2.5, 3.0, -1.0], vec![1, 0])
            .to_lightglue("a")
            .unwrap();
        assert_eq!(g.scale_orientation.unwrap(), [[3.0, -1.0]]);
    }

    #[test]
    fn aliked_descriptors_are_floats_without_scale() {
        let d: Vec<u8> = [0.5f32, -0.25]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let mut f = sift(2, vec![1.5, 2.5], d);
        f.descriptor_type = DescriptorType::AlikedN32;
        let g = f.to_lightglue("a").unwrap();
        assert_eq!((g.descriptors, g.descriptor_dim), (vec![0.5, -0.25], 2));
        assert!(g.scale_orientation.is_none());
    }

    #[test]
    fn inconsistent_rows_are_refused_naming_the_image() {
        let mut f = sift(6, vec![0.0; 12], vec![1; 4]);
        f.descriptor_rows = 3;
        let e = f.to_lightglue("b.jpg").unwrap_err().to_string();
        assert!(
            e.contains("b.jpg") && e.contains("2 keypoints but 3"),
            "{e}"
        );
        let e = sift(5, vec![0.0; 5], vec![1])
            .to_lightglue("c")
            .unwrap_err();
        assert!(e.to_string().contains("5 columns"), "{e}");
        let mut f = sift(2, vec![0.0; 2], vec![1]);
        f.descriptor_type = DescriptorType::Other(7);
        assert!(f
            .to_lightglue("d")
            .unwrap_err()
            .to_string()
            .contains("type 7"));
    }
}
