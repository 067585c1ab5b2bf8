//! The weight loader: every released file loads; damaged files give precise errors.

mod common;

use std::collections::HashMap;

use common::weights_path;
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{AlikedModel, Error, TensorFile, Weights};
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn disk_bytes() -> Vec<u8> {
    std::fs::read(weights_path(Pretrained::DiskLightGlue)).unwrap()
}

/// Rewrites a safetensors file through `edit(name, dtype, shape, bytes)`, which may rename,
/// reshape or drop (None) each tensor.
fn rewrite(
    bytes: &[u8],
    edit: impl Fn(&str, Dtype, Vec<usize>, Vec<u8>) -> Option<(String, Dtype, Vec<usize>, Vec<u8>)>,
) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .filter_map(|(n, v)| edit(&n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let views: HashMap<String, TensorView> = owned
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(&views, None).unwrap()
}

#[test]
fn released_weights_load() {
    for (file, params) in [
        (Pretrained::DiskLightGlue, 11_884_625),
        (Pretrained::AlikedLightGlue, 11_884_625),
    ] {
        let w = Weights::from_file(weights_path(file)).unwrap();
        assert_eq!(w.variant.input_dim, 128, "{file:?}");
        assert!(w.variant.has_input_proj);
        assert_eq!(w.variant.pos_dims, 2);
        assert_eq!(w.variant.n_layers, 9);
        assert_eq!(w.parameter_count(), params, "{file:?}");
        assert!(
            w.unused.is_empty(),
            "{file:?}: unused tensors {:?}",
            w.unused
        );
    }
    let disk = TensorFile::open(weights_path(Pretrained::DiskDepth)).unwrap();
    let params: usize = disk
        .names()
        .map(|n| disk.shape(n).unwrap().iter().product::<usize>())
        .sum();
    assert_eq!(disk.names().count(), 26);
    assert_eq!(params, 1_092_369);
    assert_eq!(
        disk.shape("unet.path_up.3.conv.3.weight"),
        Some(&[129, 80, 5, 5][..])
    );
}

#[test]
fn released_aliked_weights_load() {
    for (model, params) in [
        (AlikedModel::T16, 192_580),
        (AlikedModel::N16, 678_316),
        (AlikedModel::N16Rot, 678_316),
        (AlikedModel::N32, 980_460),
    ] {
        let f = TensorFile::open(weights_path(model.weights())).unwrap();
        let total: usize = f
            .names()
            .map(|n| f.shape(n).unwrap().iter().product::<usize>())
            .sum();
        assert_eq!(f.names().count(), 68, "{model:?}");
        assert_eq!(total, params, "{model:?}");
        for n in f.names() {
            f.f32_exact(n, f.shape(n).unwrap()).unwrap(); // F32, finite
        }
        assert!(!f.names().any(|n| n.ends_with("num_batches_tracked")));
        let w = model.widths();
        let (c1, dim, m) = (w.c[0] as usize, w.dim as usize, w.m as usize);
        assert_eq!(f.shape("block1.conv1.weight"), Some(&[c1, 3, 3, 3][..]));
        assert_eq!(f.shape("desc_head.agg_weights"), Some(&[m, dim, dim][..]));
        assert_eq!(
            f.shape("desc_head.sf_conv.weight"),
            Some(&[dim, dim, 1, 1][..])
        );
        assert_eq!(f.metadata("kind"), Some("aliked"));
    }
}

#[test]
fn truncated_file_is_a_parse_error() {
    let b = disk_bytes();
    match Weights::from_bytes(&b[..b.len() - 1000]) {
        Err(Error::SafeTensors { message, .. }) => assert!(!message.is_empty()),
        other => panic!("expected a safetensors error, got {other:?}"),
    }
    match Weights::from_bytes(b"not a safetensors file at all") {
        Err(Error::SafeTensors { .. }) => {}
        other => panic!("expected a safetensors error, got {other:?}"),
    }
}

#[test]
fn renamed_tensor_is_reported_missing() {
    let b = rewrite(&disk_bytes(), |n, d, s, data| {
        let n = if n == "cross_attn.4.to_v.weight" {
            "cross_attn.4.to_value.weight"
        } else {
            n
        };
        Some((n.to_string(), d, s, data))
    });
    match Weights::from_bytes(&b) {
        Err(Error::MissingTensor { name, expected }) => {
            assert_eq!(name, "cross_attn.4.to_v.weight");
            assert_eq!(expected, "F32 [256, 256]");
        }
        other => panic!("expected a missing tensor, got {other:?}"),
    }
}

#[test]
fn wrong_shape_and_dtype_are_reported() {
    let b = rewrite(&disk_bytes(), |n, d, s, data| {
        if n == "self_attn.2.ffn.3.weight" {
            Some((n.to_string(), d, vec![512, 256], data))
        } else {
            Some((n.to_string(), d, s, data))
        }
    });
    match Weights::from_bytes(&b) {
        Err(Error::BadTensor {
            name,
            found,
            expected,
        }) => {
            assert_eq!(name, "self_attn.2.ffn.3.weight");
            assert_eq!(found, "F32 [512, 256]");
            assert_eq!(expected, "F32 [256, 512]");
        }
        other => panic!("expected a bad tensor, got {other:?}"),
    }
    let b = rewrite(&disk_bytes(), |n, d, s, data| {
        if n == "log_assignment.3.matchability.bias" {
            Some((n.to_string(), Dtype::I32, s, data))
        } else {
            Some((n.to_string(), d, s, data))
        }
    });
    match Weights::from_bytes(&b) {
        Err(Error::BadTensor { name, found, .. }) => {
            assert_eq!(name, "log_assignment.3.matchability.bias");
            assert_eq!(found, "I32 [1]");
        }
        other => panic!("expected a bad tensor, got {other:?}"),
    }
}

#[test]
fn extra_tensors_are_listed_and_nested_names_accepted() {
    let b = rewrite(&disk_bytes(), |n, d, s, data| {
        // The newer module layout, as the official loader renames it.
        let n = match n.strip_prefix("self_attn.") {
            Some(rest) => {
                let (i, tail) = rest.split_once('.').unwrap();
                format!("transformers.{i}.self_attn.{tail}")
            }
            None => n.to_string(),
        };
        Some((n, d, s, data))
    });
    let mut with_extra = safetensors::SafeTensors::deserialize(&b).unwrap().tensors();
    let extra = vec![0u8; 4];
    with_extra.push((
        "log_assignment.0.r".into(),
        TensorView::new(Dtype::F32, vec![1], &extra).unwrap(),
    ));
    let map: HashMap<String, TensorView> = with_extra.into_iter().collect();
    let b = safetensors::serialize(&map, None).unwrap();
    let w = Weights::from_bytes(&b).unwrap();
    assert_eq!(w.unused, vec!["log_assignment.0.r".to_string()]);
    assert_eq!(w.parameter_count(), 11_884_625);
}
