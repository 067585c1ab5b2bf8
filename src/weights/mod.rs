//! LightGlue matcher weights: every tensor the model needs, checked by name, dtype and shape.
//!
//! Names are those of the authors' released checkpoints (the flat layout of
//! `cvg/LightGlue` release v0.1_arxiv, converted by `tools/convert_weights.py`):
//! `self_attn.{i}.*`, `cross_attn.{i}.*`, `log_assignment.{i}.*`, `token_confidence.{i}.*`,
//! `posenc.Wr.weight` and, for 128-D descriptors, `input_proj.*`. The newer module layout
//! (`transformers.{i}.self_attn.*`) is accepted too and mapped to the flat one.
//!
//! Layout facts a port must honour, all from `lightglue.py`:
//! - `Wqkv` output is interleaved per head: feature `h·192 + d·3 + t` (t = 0 q, 1 k, 2 v).
//! - `posenc.Wr` is `[head_dim/2, M]`: one frequency per rotated pair of adjacent dims.
//! - cross-attention has one `to_qk`: the same projection is query and key.

pub mod pretrained;
pub mod record;
pub mod shapes;
pub mod wheel;

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::tensors::{Tensor, TensorFile};

/// State width of the transformer (the paper's d).
pub const DIM: usize = 256;
/// Attention heads per unit.
pub const HEADS: usize = 4;
/// Width of one head.
pub const HEAD_DIM: usize = DIM / HEADS;

/// The shape of a LightGlue model, inferred from its tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// Descriptor width the model takes (128 for DISK/ALIKED/SIFT, 256 for SuperPoint).
    pub input_dim: usize,
    /// Whether descriptors go through `input_proj` (iff `input_dim != 256`).
    pub has_input_proj: bool,
    /// Inputs of the positional encoding: 2 (x, y) or 4 (x, y, scale, orientation).
    pub pos_dims: usize,
    /// Transformer layers (9 in every released model).
    pub n_layers: usize,
}

/// The weights of one attention-unit update MLP: Linear(2d,2d) → LayerNorm → GELU → Linear(2d,d).
#[derive(Clone, Debug)]
pub struct FfnWeights {
    /// `ffn.0`: `[512, 512]` and `[512]`.
    pub fc0: (Tensor, Tensor),
    /// `ffn.1` (LayerNorm): weight and bias, `[512]` each.
    pub norm: (Tensor, Tensor),
    /// `ffn.3`: `[256, 512]` and `[256]`.
    pub fc1: (Tensor, Tensor),
}

/// Self-attention unit weights (shared by both images).
#[derive(Clone, Debug)]
pub struct SelfWeights {
    /// `Wqkv`: `[768, 256]`, `[768]`, head-interleaved.
    pub wqkv: (Tensor, Tensor),
    /// `out_proj`: `[256, 256]`, `[256]`.
    pub out_proj: (Tensor, Tensor),
    /// The update MLP.
    pub ffn: FfnWeights,
}

/// Cross-attention unit weights (shared by both images).
#[derive(Clone, Debug)]
pub struct CrossWeights {
    /// `to_qk`: `[256, 256]`, `[256]`.
    pub to_qk: (Tensor, Tensor),
    /// `to_v`: `[256, 256]`, `[256]`.
    pub to_v: (Tensor, Tensor),
    /// `to_out`: `[256, 256]`, `[256]`.
    pub to_out: (Tensor, Tensor),
    /// The update MLP.
    pub ffn: FfnWeights,
}

/// Assignment head of one layer.
#[derive(Clone, Debug)]
pub struct AssignmentWeights {
    /// `final_proj`: `[256, 256]`, `[256]`.
    pub final_proj: (Tensor, Tensor),
    /// `matchability`: `[1, 256]`, `[1]`.
    pub matchability: (Tensor, Tensor),
}

/// All weights of a LightGlue matcher. The tensors are public for the kernel tests but are not
/// a stable API (hidden from the docs); [`Weights::variant`] and
/// [`Weights::parameter_count`] describe the model.
#[derive(Clone, Debug)]
pub struct Weights {
    /// What kind of model this is.
    pub variant: Variant,
    /// `input_proj` [256, input_dim], `[256]`, when present.
    #[doc(hidden)]
    pub input_proj: Option<(Tensor, Tensor)>,
    /// `posenc.Wr.weight` [32, pos_dims].
    #[doc(hidden)]
    pub posenc: Tensor,
    /// One per layer.
    #[doc(hidden)]
    pub self_attn: Vec<SelfWeights>,
    /// One per layer.
    #[doc(hidden)]
    pub cross_attn: Vec<CrossWeights>,
    /// One per layer.
    #[doc(hidden)]
    pub assignment: Vec<AssignmentWeights>,
    /// `token_confidence.{i}.token.0`: `[1, 256]`, `[1]`; one per layer but the last.
    #[doc(hidden)]
    pub confidence: Vec<(Tensor, Tensor)>,
    /// Tensors in the file that the model does not use.
    pub unused: Vec<String>,
}

struct Reader<'a> {
    file: &'a TensorFile,
    aliases: BTreeMap<String, String>,
    used: std::cell::RefCell<Vec<String>>,
}

impl Reader<'_> {
    fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let stored = self.aliases.get(name).map(String::as_str).unwrap_or(name);
        self.used.borrow_mut().push(stored.to_string());
        self.file.f32_exact(stored, shape).map_err(|e| match e {
            // Report the name the model asked for, with the file's spelling if it differs.
            Error::BadTensor {
                found, expected, ..
            } if stored != name => Error::BadTensor {
                name: format!("{name} (stored as {stored})"),
                found,
                expected,
            },
            e => e,
        })
    }

    fn linear(&self, prefix: &str, out: usize, inp: usize) -> Result<(Tensor, Tensor)> {
        Ok((
            self.get(&format!("{prefix}.weight"), &[out, inp])?,
            self.get(&format!("{prefix}.bias"), &[out])?,
        ))
    }

    fn ffn(&self, prefix: &str) -> Result<FfnWeights> {
        Ok(FfnWeights {
            fc0: self.linear(&format!("{prefix}.ffn.0"), 2 * DIM, 2 * DIM)?,
            norm: (
                self.get(&format!("{prefix}.ffn.1.weight"), &[2 * DIM])?,
                self.get(&format!("{prefix}.ffn.1.bias"), &[2 * DIM])?,
            ),
            fc1: self.linear(&format!("{prefix}.ffn.3"), DIM, 2 * DIM)?,
        })
    }
}

/// Maps `transformers.{i}.self_attn.X` to `self_attn.{i}.X` (and cross likewise).
fn flat_name(name: &str) -> Option<String> {
    let rest = name.strip_prefix("transformers.")?;
    let (layer, rest) = rest.split_once('.')?;
    let (unit, rest) = rest.split_once('.')?;
    (unit == "self_attn" || unit == "cross_attn").then(|| format!("{unit}.{layer}.{rest}"))
}

impl Weights {
    /// Loads and checks a safetensors file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_tensors(&TensorFile::open(path)?)
    }

    /// Loads and checks an in-memory safetensors file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        Self::from_tensors(&TensorFile::from_bytes(bytes, "<memory>")?)
    }

    /// Checks and extracts the model's tensors from a parsed file.
    pub fn from_tensors(file: &TensorFile) -> Result<Self> {
        let aliases: BTreeMap<String, String> = file
            .names()
            .filter_map(|n| flat_name(n).map(|flat| (flat, n.to_string())))
            .collect();
        let r = Reader {
            file,
            aliases,
            used: Default::default(),
        };
        let shape_of = |name: &str| {
            let stored = r.aliases.get(name).map(String::as_str).unwrap_or(name);
            file.shape(stored).map(|s| s.to_vec())
        };
        let n_layers = (0..)
            .take_while(|i| shape_of(&format!("self_attn.{i}.Wqkv.weight")).is_some())
            .count();
        if n_layers == 0 {
            return Err(Error::MissingTensor {
                name: "self_attn.0.Wqkv.weight".into(),
                expected: format!("F32 [{}, {DIM}]", 3 * DIM),
            });
        }
        let input_dim = match shape_of("input_proj.weight") {
            Some(s) if s.len() == 2 => s[1],
            Some(s) => {
                return Err(Error::BadTensor {
                    name: "input_proj.weight".into(),
                    found: format!("{s:?}"),
                    expected: format!("F32 [{DIM}, input_dim]"),
                })
            }
            None => DIM,
        };
        let pos_dims = match shape_of("posenc.Wr.weight") {
            Some(s) if s.len() == 2 && (s[1] == 2 || s[1] == 4) => s[1],
            Some(s) => {
                return Err(Error::BadTensor {
                    name: "posenc.Wr.weight".into(),
                    found: format!("{s:?}"),
                    expected: format!("F32 [{}, 2] or [{}, 4]", HEAD_DIM / 2, HEAD_DIM / 2),
                })
            }
            None => {
                return Err(Error::MissingTensor {
                    name: "posenc.Wr.weight".into(),
                    expected: format!("F32 [{}, 2]", HEAD_DIM / 2),
                })
            }
        };
        let has_input_proj = shape_of("input_proj.weight").is_some();
        let variant = Variant {
            input_dim,
            has_input_proj,
            pos_dims,
            n_layers,
        };
        let input_proj = if has_input_proj {
            Some(r.linear("input_proj", DIM, input_dim)?)
        } else {
            None
        };
        let posenc = r.get("posenc.Wr.weight", &[HEAD_DIM / 2, pos_dims])?;
        let mut self_attn = Vec::new();
        let mut cross_attn = Vec::new();
        let mut assignment = Vec::new();
        let mut confidence = Vec::new();
        for i in 0..n_layers {
            let s = format!("self_attn.{i}");
            self_attn.push(SelfWeights {
                wqkv: r.linear(&format!("{s}.Wqkv"), 3 * DIM, DIM)?,
                out_proj: r.linear(&format!("{s}.out_proj"), DIM, DIM)?,
                ffn: r.ffn(&s)?,
            });
            let c = format!("cross_attn.{i}");
            cross_attn.push(CrossWeights {
                to_qk: r.linear(&format!("{c}.to_qk"), DIM, DIM)?,
                to_v: r.linear(&format!("{c}.to_v"), DIM, DIM)?,
                to_out: r.linear(&format!("{c}.to_out"), DIM, DIM)?,
                ffn: r.ffn(&c)?,
            });
            let a = format!("log_assignment.{i}");
            assignment.push(AssignmentWeights {
                final_proj: r.linear(&format!("{a}.final_proj"), DIM, DIM)?,
                matchability: r.linear(&format!("{a}.matchability"), 1, DIM)?,
            });
            if i + 1 < n_layers {
                confidence.push(r.linear(&format!("token_confidence.{i}.token.0"), 1, DIM)?);
            }
        }
        let used = r.used.into_inner();
        let unused: Vec<String> = file
            .names()
            .filter(|n| !used.iter().any(|u| u == n))
            .map(String::from)
            .collect();
        for n in &unused {
            log::debug!("{}: ignoring tensor `{n}`", file.name());
        }
        Ok(Self {
            variant,
            input_proj,
            posenc,
            self_attn,
            cross_attn,
            assignment,
            confidence,
            unused,
        })
    }

    /// Number of parameters the model uses.
    pub fn parameter_count(&self) -> usize {
        let lin = |t: &(Tensor, Tensor)| t.0.data.len() + t.1.data.len();
        let ffn = |f: &FfnWeights| lin(&f.fc0) + lin(&f.norm) + lin(&f.fc1);
        self.input_proj.as_ref().map_or(0, lin)
            + self.posenc.data.len()
            + self
                .self_attn
                .iter()
                .map(|s| lin(&s.wqkv) + lin(&s.out_proj) + ffn(&s.ffn))
                .sum::<usize>()
            + self
                .cross_attn
                .iter()
                .map(|c| lin(&c.to_qk) + lin(&c.to_v) + lin(&c.to_out) + ffn(&c.ffn))
                .sum::<usize>()
            + self
                .assignment
                .iter()
                .map(|a| lin(&a.final_proj) + lin(&a.matchability))
                .sum::<usize>()
            + self.confidence.iter().map(lin).sum::<usize>()
    }
}

#[cfg(test)]
mod tests {
    use super::flat_name;

    #[test]
    fn module_layout_maps_to_flat_names() {
        assert_eq!(
            flat_name("transformers.3.self_attn.Wqkv.weight").as_deref(),
            Some("self_attn.3.Wqkv.weight")
        );
        assert_eq!(flat_name("self_attn.3.Wqkv.weight"), None);
        assert_eq!(flat_name("transformers.3.other.x"), None);
    }
}
