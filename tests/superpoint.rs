//! SuperPoint on the GPU against the official superpoint.py (fixtures from
//! tools/reference_superpoint.py, with seeded weights of the released shapes: Magic Leap's
//! superpoint_v1.pth is not reachable here; the recipe is in each fixture's metadata): the
//! dense stages and the extraction (every detection, and a top-k cut) on the small odd-sized
//! crop, the bundled pair through the `Extractor` interface, and bad input.

mod common;
#[path = "common/seeded.rs"]
mod seeded;

use std::collections::HashMap;
use std::sync::OnceLock;

use common::{fixture, gpu};
use lightglue_wgpu::extract::superpoint::{SuperPoint, SuperPointConfig, SuperPointWeights};
use lightglue_wgpu::extract::{self, ExtractOptions, ExtractWith, Extractor, ExtractorKind};
use lightglue_wgpu::{Error, ImageFeatures, TensorFile};

/// The seeded weights of a fixture's recipe, as a parsed safetensors file.
fn seeded_file(f: &TensorFile) -> TensorFile {
    let recipe = f.metadata("seeded_weights").expect("the fixture's recipe");
    let bytes = seeded::safetensors(recipe, &[]);
    TensorFile::from_bytes(&bytes, "seeded superpoint").unwrap()
}

fn small() -> &'static TensorFile {
    static F: OnceLock<TensorFile> = OnceLock::new();
    F.get_or_init(|| fixture("superpoint_extract_small"))
}

/// The extractor with the small fixture's weights (both fixtures share the recipe).
fn superpoint() -> &'static SuperPoint {
    static SP: OnceLock<SuperPoint> = OnceLock::new();
    SP.get_or_init(|| {
        let w = SuperPointWeights::from_tensors(&seeded_file(small())).unwrap();
        SuperPoint::new(&gpu(), &w).unwrap()
    })
}

/// A lossless PNG of a fixture, decoded.
fn png(name: &str, key: &str) -> image::DynamicImage {
    let bytes = fixture(name).u8(key).unwrap().1;
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap()
}

/// The small crop (aliked_extract_small's image).
fn crop() -> &'static image::DynamicImage {
    static IMG: OnceLock<image::DynamicImage> = OnceLock::new();
    IMG.get_or_init(|| png("aliked_extract_small", "image_png"))
}

fn no_resize() -> SuperPointConfig {
    SuperPointConfig {
        resize: None,
        ..SuperPointConfig::default()
    }
}

/// Largest |a − b| relative to the largest |b|.
fn rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// Every `step`-th plane of `[c][n]` planes.
fn planes(full: &[f32], n: usize, step: usize) -> Vec<f32> {
    full.chunks(n).step_by(step).flatten().copied().collect()
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    dot / (na * nb)
}

/// A run's keypoints, scores and kept descriptor rows, leaked for the test's duration.
fn official(f: &TensorFile, run: &str) -> [&'static [f32]; 3] {
    ["keypoints", "scores", "descriptors"]
        .map(|k| &*Vec::leak(f.f32(&format!("{run}.{k}")).unwrap().data))
}

/// Ours against the official run: the same count and the same set (each official keypoint
/// has one of ours within 0.5 px: torch.topk's order can swap keypoints whose scores differ
/// in the last bits, so they are matched by position), each score within 1e-4 relative, and
/// the descriptors the fixture keeps (every `row_step`-th row) at cosine ≥ 0.9999.
fn compare(ours: &ImageFeatures, [kpts, scores, desc]: [&[f32]; 3], row_step: usize, what: &str) {
    let n = kpts.len() / 2;
    assert_eq!(ours.len(), n, "{what}: keypoint count");
    let cell = |x: f32, y: f32| (x.round() as i64, y.round() as i64);
    let mut at = HashMap::new();
    for (j, k) in ours.keypoints.iter().enumerate() {
        at.insert(cell(k[0], k[1]), j);
    }
    let dim = ours.descriptor_dim;
    assert_eq!(dim, 256);
    let (mut worst_px, mut worst_score, mut worst_cos, mut moved) = (0f32, 0f32, 1f32, 0);
    for i in 0..n {
        let (x, y) = (kpts[2 * i], kpts[2 * i + 1]);
        let (cx, cy) = cell(x, y);
        let j = (-1..=1)
            .flat_map(|dy| (-1..=1).map(move |dx| (cx + dx, cy + dy)))
            .filter_map(|c| at.get(&c).copied())
            .find(|&j| {
                let k = ours.keypoints[j];
                (k[0] - x).hypot(k[1] - y) <= 0.5
            });
        let Some(j) = j else {
            panic!("{what}: official keypoint {i} ({x}, {y}) has none of ours within 0.5 px");
        };
        moved += usize::from(j != i);
        let k = ours.keypoints[j];
        worst_px = worst_px.max((k[0] - x).hypot(k[1] - y));
        worst_score = worst_score.max((ours.scores[j] - scores[i]).abs() / scores[i]);
        if i % row_step == 0 {
            let want = &desc[i / row_step * dim..][..dim];
            worst_cos = worst_cos.min(cosine(&ours.descriptors[j * dim..(j + 1) * dim], want));
        }
    }
    eprintln!(
        "{what}: {n} keypoints ({moved} at another rank), worst offset {worst_px} px, score rel diff {worst_score:.2e}, descriptor cosine ≥ {worst_cos:.6}"
    );
    assert!(worst_score < 1e-4, "{what}: scores {worst_score}");
    assert!(worst_cos >= 0.9999, "{what}: descriptors {worst_cos}");
}

#[test]
fn dense_stages_match_the_official_model() {
    let f = small();
    let rgb = crop().to_rgb8();
    let s = superpoint()
        .stages(rgb.as_raw(), rgb.width(), rgb.height(), &no_resize())
        .unwrap();
    // 245×187 floors to 30×23 cells: the score map is 240×184.
    assert_eq!(s.cells, (30, 23));
    let n = 30 * 23;
    let want = f.f32("encoder").unwrap().data;
    let d = rel_diff(&planes(&s.encoder, n, 4), &want);
    eprintln!("encoder: rel diff {d:.2e}");
    assert!(d < 2e-3, "encoder: {d}");
    let want = f.f32("scores_rows").unwrap().data;
    let d = common::max_abs_diff(&s.scores[..want.len()], &want);
    eprintln!("scores: max abs diff {d:?}");
    assert!(d.0 < 2e-5, "scores: {d:?}");
    let want = f.f32("descriptors_dense").unwrap().data;
    let d = common::max_abs_diff(&planes(&s.descriptors, n, 4), &want);
    eprintln!("dense descriptors: max abs diff {d:?}");
    assert!(d.0 < 2e-3, "dense descriptors: {d:?}");
}

#[test]
fn every_detection_of_the_small_crop_matches_the_official_model() {
    let f = superpoint().extract_with(crop(), &no_resize()).unwrap();
    // Hundreds of detections: the threshold and the NMS cut thousands of pixels.
    assert!(f.len() > 500, "{}", f.len());
    compare(&f, official(small(), "all"), 4, "all");
}

#[test]
fn the_top_k_of_the_small_crop_is_the_official_one() {
    let config = SuperPointConfig {
        max_keypoints: Some(256),
        ..no_resize()
    };
    let f = superpoint().extract_with(crop(), &config).unwrap();
    // torch.topk's order: by score, highest first.
    compare(&f, official(small(), "top"), 4, "top");
    let s = &f.scores;
    assert!(s.windows(2).all(|w| w[0] >= w[1]));
}

#[test]
fn the_bundled_pair_matches_the_official_model() {
    let fx = fixture("superpoint_dsc_1024");
    // Through the interface every caller uses, from the seeded file.
    let sp = extract::from_tensors(&gpu(), ExtractorKind::SuperPoint, &seeded_file(&fx)).unwrap();
    assert_eq!(sp.kind(), ExtractorKind::SuperPoint);
    // The pixels the official model saw (OpenCV's decode, stored losslessly by the DISK and
    // ALIKED fixtures), at the defaults: resize 1024 (an identity here), 2048 keypoints.
    let images = [
        png("disk_extract_dsc", "image_png"),
        png("aliked_dsc_n16", "image1_png"),
    ];
    for (i, img) in images.iter().enumerate() {
        let f = sp.extract(img, &ExtractOptions::default()).unwrap();
        assert_eq!(f.image_size, [1024, 682]);
        let kpts = fx.f32(&format!("kpts{i}")).unwrap().data;
        let scores = fx.f32(&format!("scores{i}")).unwrap().data;
        let desc = fx.f32(&format!("desc{i}")).unwrap().data;
        compare(&f, [&kpts, &scores, &desc], 16, &format!("image{i}"));
    }
}

#[test]
fn bad_input_is_refused_with_a_clear_error() {
    let sp = superpoint();
    let err = |r: lightglue_wgpu::Result<ImageFeatures>| r.unwrap_err().to_string();
    let e = err(sp.extract_rgb8(&[], 0, 0, &ExtractOptions::default()));
    assert!(e.contains("image is 0×0"), "{e}");
    let e = err(sp.extract_rgb8(
        &[0; 8 * 8 * 3],
        8,
        8,
        &ExtractOptions {
            resize: None,
            ..ExtractOptions::default()
        },
    ));
    assert!(e.contains("SuperPoint needs at least 16×16"), "{e}");
    let e = err(sp.extract_rgb8(&[0; 5], 2, 2, &ExtractOptions::default()));
    assert!(e.contains("needs 12 bytes"), "{e}");
    let small = ExtractOptions {
        resize: None,
        ..ExtractOptions::default()
    };
    let e = err(sp.extract_rgb8(
        &[0; 48 * 48 * 3],
        48,
        48,
        &ExtractOptions {
            detection_threshold: Some(-0.1),
            ..small
        },
    ));
    assert!(e.contains("detection_threshold must be at least 0"), "{e}");
    let e = err(sp.extract_rgb8(
        &[0; 48 * 48 * 3],
        48,
        48,
        &ExtractOptions {
            max_keypoints: Some(0),
            ..small
        },
    ));
    assert!(e.contains("max_num_keypoints must be positive"), "{e}");
    // A blank image: no detection, no error.
    let f = sp
        .extract_rgb8(&[128; 48 * 48 * 3], 48, 48, &small)
        .unwrap();
    assert!(f.len() < 48 * 48);
}

#[test]
fn weights_of_other_shapes_are_refused() {
    let recipe: serde_json::Value =
        serde_json::from_str(small().metadata("seeded_weights").unwrap()).unwrap();
    // conv1b with 32 outputs, then without convDb.bias.
    let mut wrong = recipe.clone();
    wrong["tensors"][2][1] = serde_json::json!([32, 64, 3, 3]);
    let bytes = seeded::safetensors(&wrong.to_string(), &[]);
    let file = TensorFile::from_bytes(&bytes, "wrong.safetensors").unwrap();
    let e = SuperPointWeights::from_tensors(&file).unwrap_err();
    assert!(matches!(e, Error::BadTensor { .. }), "{e}");
    let e = e.to_string();
    assert!(
        e.contains("conv1b.weight") && e.contains("[64, 64, 3, 3]"),
        "{e}"
    );
    let mut missing = recipe.clone();
    missing["tensors"].as_array_mut().unwrap().pop();
    let bytes = seeded::safetensors(&missing.to_string(), &[]);
    let file = TensorFile::from_bytes(&bytes, "missing.safetensors").unwrap();
    let e = extract::from_tensors(&gpu(), ExtractorKind::SuperPoint, &file)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("convDb.bias"), "{e}");
}

#[test]
fn the_kind_is_named_and_described() {
    let k: ExtractorKind = "superpoint".parse().unwrap();
    assert_eq!(k, ExtractorKind::SuperPoint);
    assert_eq!(k.name(), "superpoint");
    assert_eq!(k.descriptor_dim(), 256);
    assert_eq!(k.default_threshold(), 0.0005);
    assert!(ExtractorKind::ALL.contains(&k));
}
