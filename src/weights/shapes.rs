//! The tensors (names and shapes) of the released checkpoints that have no published sha256,
//! as their converted files must hold them: what a download of one is checked against.
//!
//! The shapes are those of the official modules: `lightglue.py`'s `LightGlue` for the matchers
//! (its `features` table: superpoint `input_dim` 256, so no `input_proj`; sift and doghardnet
//! 128 with `input_proj` and `add_scale_ori`, so `posenc.Wr` `[32, 4]`) and `superpoint.py`'s
//! `SuperPoint` for Magic Leap's extractor.

use crate::error::{Error, Result};
use crate::tensors::TensorFile;
use crate::weights::{DIM, HEAD_DIM};

/// A converted file's expected tensors: (name, shape), every one of them and no other.
pub type Expected = Vec<(String, Vec<usize>)>;

/// The released LightGlue's tensors (9 layers) for descriptors `input_dim` wide (an
/// `input_proj` unless 256) and `pos_dims` positional inputs (2, or 4 with scale and
/// orientation).
pub fn lightglue(input_dim: usize, pos_dims: usize) -> Expected {
    const LAYERS: usize = 9;
    let mut t: Expected = Vec::new();
    fn linear(t: &mut Expected, prefix: String, out: usize, inp: usize) {
        t.push((format!("{prefix}.weight"), vec![out, inp]));
        t.push((format!("{prefix}.bias"), vec![out]));
    }
    if input_dim != DIM {
        linear(&mut t, "input_proj".into(), DIM, input_dim);
    }
    t.push(("posenc.Wr.weight".into(), vec![HEAD_DIM / 2, pos_dims]));
    for i in 0..LAYERS {
        let s = format!("self_attn.{i}");
        linear(&mut t, format!("{s}.Wqkv"), 3 * DIM, DIM);
        linear(&mut t, format!("{s}.out_proj"), DIM, DIM);
        let c = format!("cross_attn.{i}");
        for m in ["to_qk", "to_v", "to_out"] {
            linear(&mut t, format!("{c}.{m}"), DIM, DIM);
        }
        for unit in [&s, &c] {
            linear(&mut t, format!("{unit}.ffn.0"), 2 * DIM, 2 * DIM);
            t.push((format!("{unit}.ffn.1.weight"), vec![2 * DIM]));
            t.push((format!("{unit}.ffn.1.bias"), vec![2 * DIM]));
            linear(&mut t, format!("{unit}.ffn.3"), DIM, 2 * DIM);
        }
        let a = format!("log_assignment.{i}");
        linear(&mut t, format!("{a}.matchability"), 1, DIM);
        linear(&mut t, format!("{a}.final_proj"), DIM, DIM);
        if i + 1 < LAYERS {
            linear(&mut t, format!("token_confidence.{i}.token.0"), 1, DIM);
        }
    }
    t
}

/// Magic Leap's SuperPoint (`superpoint_v1.pth`): the VGG encoder, the detector head
/// (65 = 64 cells + dustbin) and the 256-D descriptor head, 24 tensors.
pub fn superpoint() -> Expected {
    let convs: [(&str, usize, usize, usize); 12] = [
        ("conv1a", 64, 1, 3),
        ("conv1b", 64, 64, 3),
        ("conv2a", 64, 64, 3),
        ("conv2b", 64, 64, 3),
        ("conv3a", 128, 64, 3),
        ("conv3b", 128, 128, 3),
        ("conv4a", 128, 128, 3),
        ("conv4b", 128, 128, 3),
        ("convPa", 256, 128, 3),
        ("convPb", 65, 256, 1),
        ("convDa", 256, 128, 3),
        ("convDb", 256, 256, 1),
    ];
    convs
        .iter()
        .flat_map(|&(name, out, inp, k)| {
            [
                (format!("{name}.weight"), vec![out, inp, k, k]),
                (format!("{name}.bias"), vec![out]),
            ]
        })
        .collect()
}

/// Checks that a converted file holds exactly `expected`; the error
/// ([`Error::InvalidInput`]) names the tensors that are missing, have another shape or are
/// not expected, the first five of them (`file`: the checkpoint's name, `origin` where it
/// came from).
pub fn check(converted: &[u8], expected: &Expected, file: &str, origin: &str) -> Result<()> {
    let f = TensorFile::from_bytes(converted, file)?;
    let mut problems = Vec::new();
    for (name, shape) in expected {
        match f.shape(name) {
            None => problems.push(format!("tensor `{name}` {shape:?} is missing")),
            Some(found) if found != shape.as_slice() => {
                problems.push(format!("tensor `{name}` is {found:?}, expected {shape:?}"))
            }
            Some(_) => {}
        }
    }
    for name in f.names() {
        if !expected.iter().any(|(n, _)| n == name) {
            let shape = f.shape(name).unwrap_or_default();
            problems.push(format!(
                "tensor `{name}` {shape:?} is not in the released model"
            ));
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    let shown = problems.len().min(5);
    let more = match problems.len() - shown {
        0 => String::new(),
        n => format!("; and {n} more"),
    };
    Err(Error::InvalidInput(format!(
        "{origin}: not the released {file} (it has no published sha256, so its {} tensors \
         are checked by name and shape): {}{more}",
        expected.len(),
        problems[..shown].join("; ")
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_follow_the_official_modules() {
        // 9 layers × (self 10 + cross 12 + assignment 4) + 8 × 2 confidence + posenc.
        assert_eq!(lightglue(256, 2).len(), 9 * 26 + 16 + 1);
        assert_eq!(lightglue(128, 4).len(), 9 * 26 + 16 + 1 + 2);
        let sift = lightglue(128, 4);
        assert!(sift.contains(&("posenc.Wr.weight".into(), vec![32, 4])));
        assert!(sift.contains(&("input_proj.weight".into(), vec![256, 128])));
        assert!(!lightglue(256, 2)
            .iter()
            .any(|(n, _)| n.starts_with("input_proj")));
        // The released DISK and ALIKED matchers' parameter count (tests/weights.rs).
        let params = |e: &Expected| {
            e.iter()
                .map(|(_, s)| s.iter().product::<usize>())
                .sum::<usize>()
        };
        assert_eq!(params(&lightglue(128, 2)), 11_884_625);
        assert_eq!(superpoint().len(), 24);
        assert!(superpoint().contains(&("convDb.weight".into(), vec![256, 256, 1, 1])));
    }
}
