//! `.pth` -> safetensors, by the rules of `tools/convert_weights.py`, written byte for byte as
//! `tools/stio.py` writes (so a conversion here reproduces the sums in `weights/README.md`).

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::tensors::pth::{Checkpoint, Value};

/// Which conversion rules apply to a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// A LightGlue matcher: only the official module's parameters, nested names made flat.
    LightGlue,
    /// A DISK extractor: the state dict under `extractor` (or `disk`), names kept.
    Disk,
    /// An ALIKED extractor (Shiaoming/ALIKED `models/aliked-*.pth`): the state dict at top
    /// level, names kept.
    Aliked,
    /// Magic Leap's SuperPoint (`superpoint_v1.pth`): the state dict at top level, the
    /// official names kept (`conv1a.weight` ... `convDb.bias`).
    SuperPoint,
}

impl Kind {
    fn as_str(self) -> &'static str {
        match self {
            Kind::LightGlue => "lightglue",
            Kind::Disk => "disk",
            Kind::Aliked => "aliked",
            Kind::SuperPoint => "superpoint",
        }
    }
}

/// One tensor to write: safetensors dtype, element size and little-endian bytes.
pub(crate) struct RawTensor {
    pub(crate) dtype: &'static str,
    pub(crate) itemsize: usize,
    pub(crate) shape: Vec<usize>,
    pub(crate) data: Vec<u8>,
}

/// Python's `json.dumps(s, ensure_ascii=True)` of a string.
fn json_str(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            '\u{8}' => out.push_str("\\b"),
            '\u{c}' => out.push_str("\\f"),
            ' '..='~' => out.push(c),
            _ => {
                let mut units = [0u16; 2];
                for u in c.encode_utf16(&mut units) {
                    out.push_str(&format!("\\u{u:04x}"));
                }
            }
        }
    }
    out.push('"');
    out
}

/// The bytes `tools/stio.py`'s `save` writes: sorted compact JSON header padded with spaces
/// to 8 bytes, tensors laid out by (itemsize descending, name).
pub(crate) fn safetensors_bytes(
    tensors: &BTreeMap<String, RawTensor>,
    metadata: &BTreeMap<String, String>,
) -> Vec<u8> {
    let mut order: Vec<&String> = tensors.keys().collect();
    order.sort_by_key(|k| std::cmp::Reverse(tensors[*k].itemsize));
    let mut entries = BTreeMap::new();
    let mut offset = 0;
    for k in &order {
        let t = &tensors[*k];
        let shape: Vec<String> = t.shape.iter().map(usize::to_string).collect();
        let end = offset + t.data.len();
        entries.insert(
            (*k).clone(),
            format!(
                r#"{{"data_offsets":[{offset},{end}],"dtype":"{}","shape":[{}]}}"#,
                t.dtype,
                shape.join(",")
            ),
        );
        offset = end;
    }
    if !metadata.is_empty() {
        let items: Vec<String> = metadata
            .iter()
            .map(|(k, v)| format!("{}:{}", json_str(k), json_str(v)))
            .collect();
        entries.insert("__metadata__".into(), format!("{{{}}}", items.join(",")));
    }
    let items: Vec<String> = entries
        .iter()
        .map(|(k, v)| format!("{}:{v}", json_str(k)))
        .collect();
    let mut header = format!("{{{}}}", items.join(",")).into_bytes();
    header.resize(header.len() + (8 - (8 + header.len()) % 8) % 8, b' ');
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend((header.len() as u64).to_le_bytes());
    out.extend(header);
    for k in order {
        out.extend(&tensors[k].data);
    }
    out
}

/// Hex sha256 of some bytes.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `transformers.{i}.{self,cross}_attn.X` -> (`{unit}.{i}.X`).
fn nested_to_flat(name: &str) -> Option<String> {
    let rest = name.strip_prefix("transformers.")?;
    let (layer, rest) = rest.split_once('.')?;
    let (unit, rest) = rest.split_once('.')?;
    let ok = !layer.is_empty()
        && layer.bytes().all(|b| b.is_ascii_digit())
        && (unit == "self_attn" || unit == "cross_attn");
    ok.then(|| format!("{unit}.{layer}.{rest}"))
}

/// `LIGHTGLUE_PARAM_RE` of the Python converter.
fn is_lightglue_param(name: &str) -> bool {
    let weight_or_bias = |p: &str| p == "weight" || p == "bias";
    if let Some(p) = name.strip_prefix("input_proj.") {
        return weight_or_bias(p);
    }
    if name == "posenc.Wr.weight" {
        return true;
    }
    let Some((unit, rest)) = name.split_once('.') else {
        return false;
    };
    let Some((layer, rest)) = rest.split_once('.') else {
        return false;
    };
    let Some((module, param)) = rest.rsplit_once('.') else {
        return false;
    };
    let ffn = matches!(module, "ffn.0" | "ffn.1" | "ffn.3");
    !layer.is_empty()
        && layer.bytes().all(|b| b.is_ascii_digit())
        && weight_or_bias(param)
        && match unit {
            "self_attn" => ffn || matches!(module, "Wqkv" | "out_proj"),
            "cross_attn" => ffn || matches!(module, "to_qk" | "to_v" | "to_out"),
            "log_assignment" => matches!(module, "matchability" | "final_proj"),
            "token_confidence" => module == "token.0",
            _ => false,
        }
}

fn str_keys(v: &Value) -> Vec<String> {
    match v {
        Value::Dict(d) => d
            .borrow()
            .items
            .iter()
            .filter_map(|(k, _)| match k {
                Value::Str(s) => Some(s.to_string()),
                _ => None,
            })
            .collect(),
        _ => Vec::new(),
    }
}

fn key_string(k: &Value) -> String {
    match k {
        Value::Str(s) => s.to_string(),
        Value::Int(i) => i.to_string(),
        other => format!("<{}>", other.type_name()),
    }
}

/// Python's `repr(list(shape))`.
fn shape_repr(shape: &[usize]) -> String {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    format!("[{}]", dims.join(", "))
}

/// Converts a checkpoint held in memory. `source_name` is recorded as `source` in the
/// metadata (the Python converter records the input's file name); `kind` None guesses.
pub(crate) fn convert(
    pth: &[u8],
    source_name: &str,
    kind: Option<Kind>,
    keep_names: bool,
) -> Result<Vec<u8>> {
    let ckpt = Checkpoint::from_bytes(pth, source_name)?;
    let fail = |message: String| Error::Checkpoint {
        path: source_name.to_string(),
        message,
    };
    let root = &ckpt.root;
    let top_keys = str_keys(root);
    let kind = kind.unwrap_or_else(|| {
        let has = |k: &str| top_keys.iter().any(|t| t == k);
        let prefixed = |p: &str| top_keys.iter().any(|k| k.starts_with(p));
        if has("extractor") || has("disk") || prefixed("unet.") {
            Kind::Disk
        } else if prefixed("block1.") && prefixed("desc_head.") {
            Kind::Aliked
        } else if prefixed("conv1a.") && prefixed("convDa.") {
            Kind::SuperPoint
        } else {
            Kind::LightGlue
        }
    });
    let nested_dict = |key: &str| match root {
        Value::Dict(d) => match d.borrow().get(key) {
            Some(v @ Value::Dict(_)) => Some(v.clone()),
            _ => None,
        },
        _ => None,
    };
    let candidates: &[&str] = match kind {
        Kind::Disk => &["extractor", "disk"],
        Kind::LightGlue => &["model"],
        Kind::Aliked | Kind::SuperPoint => &[],
    };
    let (sd, where_) = candidates
        .iter()
        .find_map(|k| nested_dict(k).map(|v| (v, format!("state dict under key '{k}'"))))
        .unwrap_or_else(|| (root.clone(), "state dict at top level".into()));
    let Value::Dict(sd) = sd else {
        return Err(fail(format!("the state dict is a {}", sd.type_name())));
    };

    let mut tensors = BTreeMap::new();
    let (mut skipped, mut renamed) = (Vec::new(), 0usize);
    let mut num_params = 0usize;
    for (key, value) in sd.borrow().items.iter() {
        let key = key_string(key);
        let Value::Tensor(t) = value else {
            skipped.push(format!("{key} (non-tensor {})", value.type_name()));
            continue;
        };
        let mut name = key.clone();
        match kind {
            Kind::LightGlue => {
                if key.ends_with("confidence_thresholds") {
                    skipped.push(format!("{key} (buffer, computed in code)"));
                    continue;
                }
                let flat = nested_to_flat(&key);
                if let (Some(flat), false) = (&flat, keep_names) {
                    name = flat.clone();
                    renamed += 1;
                }
                if !is_lightglue_param(flat.as_deref().unwrap_or(&name)) {
                    skipped.push(format!(
                        "{key} (not a parameter of the official LightGlue module; shape {}, \
                         ignored by its strict=False load)",
                        shape_repr(&t.shape)
                    ));
                    continue;
                }
            }
            Kind::Disk | Kind::Aliked | Kind::SuperPoint => {
                if key.ends_with("num_batches_tracked") {
                    skipped.push(format!("{key} (BatchNorm counter)"));
                    continue;
                }
            }
        }
        if !t.dtype().is_float() {
            skipped.push(format!(
                "{key} (non-float dtype {})",
                t.dtype().torch_name()
            ));
            continue;
        }
        if tensors.contains_key(&name) {
            return Err(fail(format!(
                "duplicate tensor name after renaming: {name}"
            )));
        }
        let data: Vec<u8> = ckpt
            .f32(t, source_name)?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        num_params += t.numel();
        tensors.insert(
            name,
            RawTensor {
                dtype: "F32",
                itemsize: 4,
                shape: t.shape.clone(),
                data,
            },
        );
    }
    if tensors.is_empty() {
        return Err(fail("no tensors found".into()));
    }
    let layout = match kind {
        Kind::LightGlue
            if keep_names
                && renamed == 0
                && tensors.keys().any(|k| nested_to_flat(k).is_some()) =>
        {
            "nested layout transformers.{i}.self_attn.* (kept, --keep-names)"
        }
        Kind::LightGlue => "released flat layout (self_attn.{i}.*, cross_attn.{i}.*, ...)",
        Kind::Disk => "as stored in the checkpoint (kornia / cvlab-epfl/disk U-Net)",
        Kind::Aliked => "as stored in the checkpoint (Shiaoming/ALIKED)",
        Kind::SuperPoint => "as stored in the checkpoint (Magic Leap SuperPoint)",
    };
    let skipped_json: Vec<String> = skipped.iter().map(|s| json_str(s)).collect();
    let meta: BTreeMap<String, String> = [
        ("source", source_name.to_string()),
        ("source_sha256", sha256_hex(pth)),
        ("kind", kind.as_str().into()),
        (
            "format",
            format!(
                "safetensors, float32, contiguous; converted by tools/convert_weights.py from \
                 the authors' PyTorch checkpoint; tensor names: {layout}"
            ),
        ),
        ("state_dict", where_),
        ("num_tensors", tensors.len().to_string()),
        ("num_params", num_params.to_string()),
        ("skipped", format!("[{}]", skipped_json.join(", "))),
        (
            "renamed",
            if renamed > 0 {
                format!(
                    "transformers.{{i}}.self_attn.X -> self_attn.{{i}}.X, \
                     transformers.{{i}}.cross_attn.X -> cross_attn.{{i}}.X \
                     ({renamed} tensors; inverse of the official loader's rename)"
                )
            } else {
                "none".into()
            },
        ),
        // The Python converter's name, so that both give the same bytes.
        ("converter", "tools/convert_weights.py".into()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    for s in &skipped {
        log::info!("{source_name}: skipped {s}");
    }
    Ok(safetensors_bytes(&tensors, &meta))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensors::pth::tests::{state_dict_pickle, zip_checkpoint};

    #[test]
    fn json_strings_match_python() {
        // json.dumps("a\"b\\c\n\x01\x7f é ☃ 😀 ~", ensure_ascii=True)
        assert_eq!(
            json_str("a\"b\\c\n\u{1}\u{7f} é ☃ 😀 ~"),
            r#""a\"b\\c\n\u0001\u007f \u00e9 \u2603 \ud83d\ude00 ~""#
        );
    }

    #[test]
    fn writer_matches_stio() {
        // tools/stio.py save({"b": np.float32 [[1, 2]], "a": np.uint8 [7]}, metadata={"k": "v"})
        let t = |dtype, itemsize, shape: Vec<usize>, data: Vec<u8>| RawTensor {
            dtype,
            itemsize,
            shape,
            data,
        };
        let tensors = BTreeMap::from([
            ("a".to_string(), t("U8", 1, vec![1], vec![7])),
            (
                "b".to_string(),
                t(
                    "F32",
                    4,
                    vec![1, 2],
                    [1f32, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect(),
                ),
            ),
        ]);
        let meta = BTreeMap::from([("k".to_string(), "v".to_string())]);
        let bytes = safetensors_bytes(&tensors, &meta);
        let header = r#"{"__metadata__":{"k":"v"},"a":{"data_offsets":[8,9],"dtype":"U8","shape":[1]},"b":{"data_offsets":[0,8],"dtype":"F32","shape":[1,2]}}"#;
        let padded = header.len() + (8 - (8 + header.len()) % 8) % 8;
        assert_eq!(&bytes[..8], (padded as u64).to_le_bytes());
        assert_eq!(&bytes[8..8 + header.len()], header.as_bytes());
        assert!(bytes[8 + header.len()..8 + padded]
            .iter()
            .all(|&b| b == b' '));
        assert_eq!(
            &bytes[8 + padded..8 + padded + 8],
            &[0, 0, 128, 63, 0, 0, 0, 64]
        );
        assert_eq!(bytes[8 + padded + 8], 7);
        let f = crate::tensors::TensorFile::from_bytes(&bytes, "x").unwrap();
        assert_eq!(f.metadata("k"), Some("v"));
    }

    #[test]
    fn names() {
        assert!(is_lightglue_param("self_attn.10.ffn.3.bias"));
        assert!(is_lightglue_param("token_confidence.0.token.0.weight"));
        assert!(is_lightglue_param("input_proj.bias"));
        assert!(!is_lightglue_param("log_assignment.0.r"));
        assert!(!is_lightglue_param("self_attn.x.Wqkv.weight"));
        assert!(!is_lightglue_param("cross_attn.0.Wqkv.weight"));
        assert_eq!(
            nested_to_flat("transformers.3.cross_attn.to_v.bias").as_deref(),
            Some("cross_attn.3.to_v.bias")
        );
        assert_eq!(nested_to_flat("transformers.a.self_attn.x"), None);
    }

    #[test]
    fn lightglue_rules() {
        let pickle = state_dict_pickle(
            &[
                (
                    "transformers.0.self_attn.Wqkv.bias",
                    "FloatStorage",
                    "0",
                    0,
                    &[2],
                    &[1],
                ),
                ("log_assignment.0.r", "FloatStorage", "0", 0, &[1], &[1]),
                ("posenc.Wr.weight", "HalfStorage", "1", 0, &[1, 2], &[2, 1]),
                ("confidence_thresholds", "FloatStorage", "0", 0, &[1], &[1]),
                ("input_proj.bias", "LongStorage", "2", 0, &[1], &[1]),
            ],
            false,
        );
        let pth = zip_checkpoint(
            &pickle,
            &[
                (
                    "0",
                    [1f32, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect(),
                ),
                ("1", vec![0, 0x3c, 0, 0xc0]),
                ("2", vec![0; 8]),
            ],
        );
        let out = convert(&pth, "x.pth", None, false).unwrap();
        let f = crate::tensors::TensorFile::from_bytes(&out, "x").unwrap();
        assert_eq!(
            f.names().collect::<Vec<_>>(),
            ["posenc.Wr.weight", "self_attn.0.Wqkv.bias"]
        );
        assert_eq!(f.f32("posenc.Wr.weight").unwrap().data, [1.0, -2.0]);
        assert_eq!(f.metadata("kind"), Some("lightglue"));
        assert_eq!(f.metadata("num_params"), Some("4"));
        assert_eq!(
            f.metadata("skipped"),
            Some(
                "[\"log_assignment.0.r (not a parameter of the official LightGlue module; \
                 shape [1], ignored by its strict=False load)\", \"confidence_thresholds \
                 (buffer, computed in code)\", \"input_proj.bias (non-float dtype torch.int64)\"]"
            )
        );
        assert!(f.metadata("renamed").unwrap().contains("(1 tensors;"));
        let e = convert(&pth[..100], "x.pth", None, false).unwrap_err();
        assert!(matches!(e, Error::Checkpoint { .. }), "{e}");
    }

    /// A small checkpoint laid out as Shiaoming/ALIKED saves one: the state dict at top level,
    /// with a BatchNorm counter.
    fn aliked_pth() -> Vec<u8> {
        // Every storage holds 6 elements, as the pickle's storage records say.
        let pickle = state_dict_pickle(
            &[
                (
                    "block1.conv1.weight",
                    "FloatStorage",
                    "0",
                    0,
                    &[2, 3],
                    &[1, 2],
                ),
                (
                    "block1.bn1.num_batches_tracked",
                    "LongStorage",
                    "1",
                    0,
                    &[],
                    &[],
                ),
                (
                    "desc_head.agg_weights",
                    "HalfStorage",
                    "2",
                    1,
                    &[2, 2],
                    &[2, 1],
                ),
            ],
            false,
        );
        zip_checkpoint(
            &pickle,
            &[
                (
                    "0",
                    [1f32, 2.0, 3.0, 4.0, 5.0, 6.0]
                        .iter()
                        .flat_map(|v| v.to_le_bytes())
                        .collect(),
                ),
                (
                    "1",
                    [7i64; 6].iter().flat_map(|v| v.to_le_bytes()).collect(),
                ),
                (
                    "2",
                    [0x3c00u16, 0x4000, 0x4200, 0x4400, 0x4500, 0x4600]
                        .iter()
                        .flat_map(|v| v.to_le_bytes())
                        .collect(),
                ),
            ],
        )
    }

    #[test]
    fn aliked_rules() {
        let pth = aliked_pth();
        let out = convert(&pth, "aliked-tiny.pth", None, false).unwrap();
        assert_eq!(
            out,
            convert(&pth, "aliked-tiny.pth", Some(Kind::Aliked), false).unwrap(),
            "the kind is guessed"
        );
        let f = crate::tensors::TensorFile::from_bytes(&out, "x").unwrap();
        assert_eq!(
            f.names().collect::<Vec<_>>(),
            ["block1.conv1.weight", "desc_head.agg_weights"]
        );
        assert_eq!(
            f.f32("block1.conv1.weight").unwrap().data,
            [1.0, 3.0, 5.0, 2.0, 4.0, 6.0]
        );
        assert_eq!(
            f.f32("desc_head.agg_weights").unwrap().data,
            [2.0, 3.0, 4.0, 5.0]
        );
        assert_eq!(f.metadata("kind"), Some("aliked"));
        assert_eq!(f.metadata("state_dict"), Some("state dict at top level"));
        assert_eq!(f.metadata("num_params"), Some("10"));
        assert_eq!(
            f.metadata("skipped"),
            Some("[\"block1.bn1.num_batches_tracked (BatchNorm counter)\"]")
        );
        // The bytes `python tools/convert_weights.py aliked-tiny.pth out.safetensors` writes
        // from this checkpoint (rerun it when the checkpoint changes).
        assert_eq!(
            sha256_hex(&pth),
            "85a7a9778f97262d2b8af81d77bea64b95d7759c80cfc5e2c43ae2e3fec19999",
            "the test checkpoint changed"
        );
        assert_eq!(
            sha256_hex(&out),
            "0cd99e8b7914680489a62c008bbea70d03fa9199b8804ce64e5be129aaa73af3"
        );
        // Without both prefixes it is not taken for ALIKED.
        let lonely = zip_checkpoint(
            &state_dict_pickle(
                &[("block1.conv1.weight", "FloatStorage", "0", 0, &[1], &[1])],
                false,
            ),
            &[("0", vec![0; 24])],
        );
        let e = convert(&lonely, "x.pth", None, false).unwrap_err();
        assert!(e.to_string().contains("no tensors found"), "{e}");
    }
}
