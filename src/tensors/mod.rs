//! Reading safetensors files: weights, fixtures and feature files share this reader.

pub(crate) mod convert;
pub(crate) mod pth;

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};

/// A dense f32 tensor in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A tensor, checking that `data` fits `shape`.
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "shape {shape:?}"
        );
        Self { shape, data }
    }
}

/// Element types we read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// 32-bit float.
    F32,
    /// 16-bit float (converted to f32 on read).
    F16,
    /// 32-bit signed integer.
    I32,
    /// 64-bit signed integer (converted to i32 on read).
    I64,
    /// 8-bit unsigned integer.
    U8,
    /// Anything else the format allows.
    Other,
}

#[derive(Clone, Debug)]
struct Entry {
    dtype: DType,
    dtype_name: String,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

/// All tensors of one safetensors file, by name.
#[derive(Clone, Debug)]
pub struct TensorFile {
    name: String,
    tensors: BTreeMap<String, Entry>,
    metadata: BTreeMap<String, String>,
}

impl TensorFile {
    /// Reads and parses `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses an in-memory file; `name` is used in error messages.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let parse_error = |message: String| Error::SafeTensors {
            path: name.to_string(),
            message,
        };
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| parse_error(e.to_string()))?;
        let st =
            safetensors::SafeTensors::deserialize(bytes).map_err(|e| parse_error(e.to_string()))?;
        let mut tensors = BTreeMap::new();
        for (tname, view) in st.tensors() {
            let dtype = match view.dtype() {
                safetensors::Dtype::F32 => DType::F32,
                safetensors::Dtype::F16 => DType::F16,
                safetensors::Dtype::I32 => DType::I32,
                safetensors::Dtype::I64 => DType::I64,
                safetensors::Dtype::U8 => DType::U8,
                _ => DType::Other,
            };
            tensors.insert(
                tname,
                Entry {
                    dtype,
                    dtype_name: format!("{:?}", view.dtype()),
                    shape: view.shape().to_vec(),
                    bytes: view.data().to_vec(),
                },
            );
        }
        let metadata = meta
            .metadata()
            .clone()
            .map(|m| m.into_iter().collect())
            .unwrap_or_default();
        Ok(Self {
            name: name.to_string(),
            tensors,
            metadata,
        })
    }

    /// The file's name as given when opened.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(|s| s.as_str())
    }

    /// Whether a tensor of that name exists.
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The file's `__metadata__` entry, if any.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(|s| s.as_str())
    }

    /// Shape of a tensor, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|e| &e.shape[..])
    }

    fn entry(&self, name: &str, expected: &str) -> Result<&Entry> {
        self.tensors.get(name).ok_or_else(|| Error::MissingTensor {
            name: name.to_string(),
            expected: expected.to_string(),
        })
    }

    /// A float tensor (F32, or F16 widened), any shape.
    pub fn f32(&self, name: &str) -> Result<Tensor> {
        let e = self.entry(name, "a float tensor")?;
        let data = match e.dtype {
            DType::F32 => bytemuck::pod_collect_to_vec::<u8, f32>(&e.bytes),
            DType::F16 => e
                .bytes
                .chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            _ => {
                return Err(Error::BadTensor {
                    name: name.into(),
                    found: format!("{} {:?}", e.dtype_name, e.shape),
                    expected: "F32 or F16".into(),
                })
            }
        };
        Ok(Tensor::new(e.shape.clone(), data))
    }

    /// A float tensor of exactly `shape` with finite values (the weight loaders' check): F32,
    /// or F16 widened (weights stored at half the size for a download, as the web page does;
    /// `tools/f16_weights.py`).
    pub fn f32_exact(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let expected = format!("F32 {shape:?}");
        let e = self.entry(name, &expected)?;
        if !matches!(e.dtype, DType::F32 | DType::F16) || e.shape != shape {
            return Err(Error::BadTensor {
                name: name.into(),
                found: format!("{} {:?}", e.dtype_name, e.shape),
                expected,
            });
        }
        let t = self.f32(name)?;
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::BadTensor {
                name: name.into(),
                found: format!("a non-finite value ({}) at flat index {i}", t.data[i]),
                expected: format!("{expected} of finite values"),
            });
        }
        Ok(t)
    }

    /// An integer tensor (I32, or I64 narrowed) with its shape.
    pub fn i32(&self, name: &str) -> Result<(Vec<usize>, Vec<i32>)> {
        let e = self.entry(name, "an integer tensor")?;
        let data = match e.dtype {
            DType::I32 => bytemuck::pod_collect_to_vec::<u8, i32>(&e.bytes),
            DType::I64 => bytemuck::pod_collect_to_vec::<u8, i64>(&e.bytes)
                .into_iter()
                .map(|v| v as i32)
                .collect(),
            _ => {
                return Err(Error::BadTensor {
                    name: name.into(),
                    found: format!("{} {:?}", e.dtype_name, e.shape),
                    expected: "I32 or I64".into(),
                })
            }
        };
        Ok((e.shape.clone(), data))
    }

    /// A U8 tensor with its shape (images).
    pub fn u8(&self, name: &str) -> Result<(Vec<usize>, Vec<u8>)> {
        let e = self.entry(name, "a U8 tensor")?;
        if e.dtype != DType::U8 {
            return Err(Error::BadTensor {
                name: name.into(),
                found: format!("{} {:?}", e.dtype_name, e.shape),
                expected: "U8".into(),
            });
        }
        Ok((e.shape.clone(), e.bytes.clone()))
    }
}

/// IEEE half to single precision.
pub(crate) fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: normalise.
            let shift = f.leading_zeros() - 21;
            sign | ((113 - shift) << 23) | ((f << shift) & 0x3ff) << 13
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 112) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::f16_to_f32;

    #[test]
    fn half_conversion() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
    }
}
