//! ALIKED on the GPU against the official model (fixtures from tools/reference.py): the dense
//! stages and the extraction of each model on a small odd-sized image, the operators
//! (deformable convolution, DKD, SDDH) on awkward inputs against their CPU references and the
//! official operators, and end to end on the bundled pair.

mod common;

use std::sync::OnceLock;

use common::{fixture, gpu};
use lightglue_wgpu::extract::aliked::{Aliked, AlikedConfig, AlikedModel};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{ExtractWith, ImageFeatures, TensorFile};

/// One extractor per model, built once.
fn aliked(model: AlikedModel) -> &'static Aliked {
    static MODELS: [OnceLock<Aliked>; 4] = [const { OnceLock::new() }; 4];
    let i = AlikedModel::ALL.iter().position(|m| *m == model).unwrap();
    MODELS[i].get_or_init(|| {
        let p: Pretrained = model.weights();
        Aliked::from_file(&gpu(), model, common::weights_path(p)).unwrap()
    })
}

fn small() -> &'static (TensorFile, Vec<u8>, u32, u32) {
    static SMALL: OnceLock<(TensorFile, Vec<u8>, u32, u32)> = OnceLock::new();
    SMALL.get_or_init(|| {
        // The image as lossless PNG bytes (tools/README.md: the fixtures' image PNGs).
        let f = fixture("aliked_extract_small");
        let png = f.u8("image_png").unwrap().1;
        let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        let (w, h) = img.dimensions();
        (f, img.into_raw(), w, h)
    })
}

/// Largest |a − b| relative to the largest |b|.
fn rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn no_resize() -> AlikedConfig {
    AlikedConfig {
        resize: None,
        ..AlikedConfig::default()
    }
}

#[test]
fn n16_dense_stages_match_the_official_model() {
    let (f, rgb, w, h) = small();
    let s = aliked(AlikedModel::N16)
        .stages(rgb, *w, *h, &no_resize())
        .unwrap();
    assert_eq!(s.padded, (256, 192));
    // The fixture keeps levels 1 and 2 every 8th and 4th pixel (tools/slim.py).
    let (pw, ph) = (s.padded.0 as usize, s.padded.1 as usize);
    let steps = [8usize, 4, 1, 1];
    let scales = [1usize, 2, 8, 32];
    for i in 0..4 {
        let (w, h, step) = (pw / scales[i], ph / scales[i], steps[i]);
        let every = |full: &[f32]| -> Vec<f32> {
            let c = full.len() / (w * h);
            let mut out = Vec::new();
            for ch in 0..c {
                for y in (0..h).step_by(step) {
                    for x in (0..w).step_by(step) {
                        out.push(full[(ch * h + y) * w + x]);
                    }
                }
            }
            out
        };
        let want = f.f32(&format!("n16.block{}", i + 1)).unwrap();
        let d = rel_diff(&every(&s.blocks[i]), &want.data);
        eprintln!("block{}: rel diff {d:.2e}", i + 1);
        assert!(d < 2e-3, "block{}: {d}", i + 1);
        let want = f.f32(&format!("n16.x{}", i + 1)).unwrap();
        let d = rel_diff(&every(&s.levels[i]), &want.data);
        eprintln!("x{}: rel diff {d:.2e}", i + 1);
        assert!(d < 2e-3, "x{}: {d}", i + 1);
    }
    let want = f.f32("n16.score_map").unwrap();
    let d = common::max_abs_diff(&s.score_map, &want.data);
    eprintln!("score map: max abs diff {:?}", d);
    assert!(d.0 < 1e-4, "score map: {d:?}");
}

/// Our keypoints against the official ones: every official keypoint has one of ours within
/// 0.5 px (at least `share` of them), with its descriptor at cosine ≥ 0.999 and its score
/// close.
fn compare(
    ours: &ImageFeatures,
    kpts: &[f32],
    scores: &[f32],
    desc: &[f32],
    share: f64,
    what: &str,
) {
    let n = kpts.len() / 2;
    let dim = ours.descriptor_dim;
    // The fixture keeps the descriptors of the first official keypoints only.
    assert_eq!(desc.len() % dim, 0, "{what}: descriptor width");
    let rows = desc.len() / dim;
    let mut close = 0;
    let mut worst_cos = 1f32;
    let mut worst_score = 0f32;
    for i in 0..n {
        let (x, y) = (kpts[2 * i], kpts[2 * i + 1]);
        let best = ours
            .keypoints
            .iter()
            .enumerate()
            .map(|(j, k)| (j, (k[0] - x).hypot(k[1] - y)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((j, d)) = best else { continue };
        if d > 0.5 {
            continue;
        }
        close += 1;
        worst_score = worst_score.max((ours.scores[j] - scores[i]).abs());
        if i < rows {
            let a = &ours.descriptors[j * dim..(j + 1) * dim];
            let b = &desc[i * dim..(i + 1) * dim];
            let cos: f32 = a.iter().zip(b).map(|(p, q)| p * q).sum();
            worst_cos = worst_cos.min(cos);
        }
    }
    eprintln!(
        "{what}: {} ours, {n} official, {close} within 0.5 px, worst cosine {worst_cos:.5}, worst score diff {worst_score:.2e}",
        ours.len()
    );
    assert!(
        close as f64 >= share * n as f64,
        "{what}: {close} of {n} within 0.5 px"
    );
    assert!(worst_cos >= 0.999, "{what}: cosine {worst_cos}");
    assert!(worst_score < 1e-3, "{what}: score {worst_score}");
}

fn extract_small(model: AlikedModel, prefix: &str, config: &AlikedConfig) {
    let (f, rgb, w, h) = small();
    let img = image::RgbImage::from_raw(*w, *h, rgb.clone()).unwrap();
    let ours = aliked(model)
        .extract_with(&image::DynamicImage::ImageRgb8(img), config)
        .unwrap();
    let k = f.f32(&format!("{prefix}.keypoints")).unwrap().data;
    let s = f.f32(&format!("{prefix}.scores")).unwrap().data;
    let d = f.f32(&format!("{prefix}.descriptors")).unwrap().data;
    assert_eq!(ours.len(), k.len() / 2, "{prefix}: keypoint count");
    compare(&ours, &k, &s, &d, 1.0, prefix);
}

#[test]
fn n16_extracts_the_official_keypoints() {
    extract_small(AlikedModel::N16, "n16", &no_resize());
}

#[test]
fn n32_extracts_the_official_keypoints() {
    extract_small(AlikedModel::N32, "n32", &no_resize());
}

#[test]
fn t16_and_n16rot_extract_the_official_keypoints() {
    extract_small(AlikedModel::T16, "t16", &no_resize());
    extract_small(AlikedModel::N16Rot, "n16rot", &no_resize());
}

#[test]
fn n16_keeps_the_best_by_score_in_the_official_order() {
    let config = AlikedConfig {
        max_keypoints: Some(100),
        ..no_resize()
    };
    extract_small(AlikedModel::N16, "n16_top100", &config);
}

/// Image `i` of the bundled pair as the official model saw it (OpenCV's decode, stored
/// losslessly: DSC_0410 in DISK's fixture, DSC_0411 in ALIKED's; our JPEG decoder differs
/// from OpenCV's by up to 4 levels in a quarter of the pixels, which moves some keypoints by
/// more than 0.5 px).
fn bundled(i: usize) -> image::DynamicImage {
    let (f, name) = match i {
        0 => (fixture("disk_extract_dsc"), "image_png"),
        _ => (fixture("aliked_dsc_n16"), "image1_png"),
    };
    let png = f.u8(name).unwrap().1;
    image::load_from_memory_with_format(&png, image::ImageFormat::Png).unwrap()
}

/// For each of `ours`, the official keypoint within 0.5 px, if any.
fn correspondence(ours: &ImageFeatures, kpts: &[f32]) -> Vec<Option<usize>> {
    ours.keypoints
        .iter()
        .map(|k| {
            (0..kpts.len() / 2)
                .map(|i| (i, (kpts[2 * i] - k[0]).hypot(kpts[2 * i + 1] - k[1])))
                .filter(|(_, d)| *d <= 0.5)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
        })
        .collect()
}

/// End to end on the bundled pair: the official keypoints (≥ 99 % within 0.5 px), their
/// descriptors (cosine ≥ 0.999), and the official matches from our matcher on our features.
fn bundled_pair(model: AlikedModel, name: &str) {
    let f = fixture(name);
    let config = AlikedConfig {
        max_keypoints: Some(2048),
        ..AlikedConfig::default()
    };
    let ex = aliked(model);
    let ours: Vec<ImageFeatures> = (0..2)
        .map(|i| {
            let img = bundled(i);
            let t = std::time::Instant::now();
            let f = ex.extract_with(&img, &config).unwrap();
            eprintln!(
                "{name} image {i}: extracted in {:.2} s",
                t.elapsed().as_secs_f64()
            );
            f
        })
        .collect();
    let mut kp = Vec::new();
    for (i, o) in ours.iter().enumerate() {
        let k = f.f32(&format!("kpts{i}")).unwrap().data;
        let s = f.f32(&format!("scores{i}")).unwrap().data;
        let d = f.f32(&format!("desc{i}")).unwrap().data;
        compare(o, &k, &s, &d, 0.99, &format!("{name} image {i}"));
        kp.push(k);
    }
    let matcher = lightglue_wgpu::Matcher::new(
        &gpu(),
        &common::aliked_lightglue(),
        lightglue_wgpu::MatcherConfig::default(),
    )
    .unwrap();
    let m = matcher
        .match_features(&ours[0].features(), &ours[1].features())
        .unwrap();
    let (_, official) = f.i32("matches0").unwrap();
    let (_, stop) = f.i32("stop").unwrap();
    let to0 = correspondence(&ours[0], &kp[0]);
    let to1 = correspondence(&ours[1], &kp[1]);
    let theirs: std::collections::HashSet<(usize, usize)> = official
        .iter()
        .enumerate()
        .filter(|(_, &j)| j >= 0)
        .map(|(i, &j)| (i, j as usize))
        .collect();
    let same = m
        .matches
        .iter()
        .filter(|[i, j]| match (to0[*i as usize], to1[*j as usize]) {
            (Some(a), Some(b)) => theirs.contains(&(a, b)),
            _ => false,
        })
        .count();
    eprintln!(
        "{name}: {} matches, {} official, {same} the same; stop {} (official {})",
        m.matches.len(),
        theirs.len(),
        m.stop_layer,
        stop[0]
    );
    // Exact on this machine (922 of 922 for n16, 721 of 721 for n32); 1 % left for another
    // CPU's float rounding in lavapipe.
    assert!(
        same as f64 >= 0.99 * theirs.len() as f64,
        "{name}: {same} of {}",
        theirs.len()
    );
    assert!(
        m.matches.len() as f64 <= 1.01 * theirs.len() as f64,
        "{name}: extra matches"
    );
    assert_eq!(m.stop_layer as i32, stop[0], "{name}: stop layer");
}

#[test]
fn n16_on_the_bundled_pair_gives_the_official_matches() {
    bundled_pair(AlikedModel::N16, "aliked_dsc_n16");
}

#[test]
fn n32_on_the_bundled_pair_gives_the_official_matches() {
    bundled_pair(AlikedModel::N32, "aliked_dsc_n32");
}
