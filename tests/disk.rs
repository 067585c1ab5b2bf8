//! DISK on the GPU: each kernel against its CPU reference (src/cpu/disk.rs) on small random
//! inputs, the CPU resize against kornia, and the extractor against kornia / LightGlue's
//! DISK wrapper (fixtures from tools/reference.py).

mod common;

use std::collections::HashSet;
use std::sync::OnceLock;
use std::time::Instant;

use common::{fixture, gpu, max_abs_diff, path, random};
use lightglue_wgpu::cpu::disk as reference;
use lightglue_wgpu::extract::disk::act::{Act, Geometry};
use lightglue_wgpu::extract::disk::blocks::{Blocks, EPS};
use lightglue_wgpu::extract::disk::conv::{Conv, ConvSingle, ConvWeights, Describe, Sampled, Tile};
use lightglue_wgpu::extract::disk::detect::{
    Detect, DetectBuffers, Outputs, Selection, STATE_COUNT,
};
use lightglue_wgpu::extract::disk::preprocess::{Preprocess, Resampling};
use lightglue_wgpu::extract::disk::{Disk, DiskConfig, DESC_DIM};
use lightglue_wgpu::extract::{ExtractWith, Extractor};
use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::ImageFeatures;
use lightglue_wgpu::{Error, GpuContext, Tensor};

/// The extractor with the depth weights, built once for all tests.
fn disk() -> &'static Disk {
    static DISK: OnceLock<Disk> = OnceLock::new();
    DISK.get_or_init(|| {
        Disk::from_file(&gpu(), common::weights_path(Pretrained::DiskDepth)).unwrap()
    })
}

/// Records with `f`, submits and waits.
fn run(g: &GpuContext, f: impl FnOnce(&mut Recorder)) {
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(g, &mut cache, "disk test");
    f(&mut rec);
    rec.submit().unwrap();
    g.device()
        .poll(wgpu::PollType::wait_indefinitely())
        .unwrap();
}

/// `data` `[c][h][w]` in chunks of `per` channels.
fn act(g: &GpuContext, geom: Geometry, c: usize, per: u32, data: &[f32]) -> Act {
    let a = Act::with_chunks(g, "t", geom, c as u32, per).unwrap();
    a.upload(g, data);
    a
}

fn conv_weights(
    g: &GpuContext,
    cin: usize,
    cout: usize,
    single: Option<u32>,
) -> (ConvWeights, Vec<f32>, Vec<f32>) {
    let w = random(cout * cin * 25, 12);
    let b = random(cout, 13);
    let cw = ConvWeights::new(
        g,
        "t",
        &Tensor::new(vec![cout, cin, 5, 5], w.clone()),
        &Tensor::new(vec![cout], b.clone()),
        single,
    )
    .unwrap();
    (cw, w, b)
}

/// f32 sums of `n` products of values in [-1, 1] in another order: errors grow like √n.
fn conv_tolerance(cin: usize) -> f32 {
    2e-6 * (25.0 * cin as f32).sqrt() * 5.0
}

fn check_border_zero(g: &GpuContext, a: &Act) {
    let interior: f64 = a.download(g).unwrap().iter().map(|v| v.abs() as f64).sum();
    let total: f64 = a
        .download_padded(g)
        .unwrap()
        .iter()
        .map(|v| v.abs() as f64)
        .sum();
    assert!(
        (total - interior).abs() <= 1e-6 * interior,
        "values written outside the interior"
    );
}

fn conv_case(tile: Tile, cin: usize, cout: usize, w: u32, h: u32, split: usize, per: u32) {
    let g = gpu();
    let (wu, hu) = (w as usize, h as usize);
    let x = random(cin * hu * wu, 11);
    let (weights, wt, b) = conv_weights(&g, cin, cout, None);
    let geom = Geometry::new(w, h);
    // A concatenation of two activations when split > 0, each in chunks of `per` channels.
    let parts = if split > 0 {
        vec![(0, split), (split, cin)]
    } else {
        vec![(0, cin)]
    };
    let acts: Vec<Act> = parts
        .iter()
        .map(|&(a, e)| act(&g, geom, e - a, per, &x[a * hu * wu..e * hu * wu]))
        .collect();
    // Output chunks of 8, or of 3 (not a multiple of the channel quads) for small outputs.
    let out_per = if cout < 20 { 3 } else { 8 };
    let out = Act::with_chunks(&g, "y", geom, cout as u32, out_per).unwrap();
    let conv = Conv::new(&g, tile).unwrap();
    let inputs: Vec<&Act> = acts.iter().collect();
    run(&g, |rec| {
        conv.record(rec, &weights, &inputs, &out, 0, cout as u32)
    });
    let got = out.download(&g).unwrap();
    let want = reference::conv2d_same(&x, cin, hu, wu, &wt, &b, 5);
    let (e, at) = max_abs_diff(&got, &want);
    assert!(
        e < conv_tolerance(cin),
        "{tile:?} {cin}->{cout} {w}x{h}: {e} at {at}"
    );
    check_border_zero(&g, &out);
}

#[test]
fn conv_matches_reference() {
    for (channels, rows) in [(8, 8), (8, 4)] {
        let tile = Tile { channels, rows };
        // Sizes that are not multiples of the tile, concatenated and chunked inputs, output
        // channels that are not a multiple of the tile's.
        conv_case(tile, 3, 16, 13, 9, 0, 3);
        conv_case(tile, 20, 12, 21, 11, 16, 5);
        conv_case(tile, 5, 129, 16, 16, 0, 8);
        conv_case(tile, 7, 9, 1, 1, 0, 8);
    }
}

#[test]
fn conv_single_matches_reference() {
    let g = gpu();
    let (cin, cout, w, h) = (13usize, 9usize, 27u32, 21u32);
    let (iw, ih) = (19u32, 13u32);
    let (wu, hu) = (w as usize, h as usize);
    let x = random(cin * hu * wu, 21);
    let (weights, wt, b) = conv_weights(&g, cin, cout, Some(5));
    let geom = Geometry::new(w, h);
    let a = act(&g, geom, 8, 3, &x[..8 * hu * wu]);
    let c = act(&g, geom, 5, 8, &x[8 * hu * wu..]);
    let out = Act::new(&g, "y", geom, 1).unwrap();
    let k = ConvSingle::new(&g).unwrap();
    run(&g, |rec| k.record(rec, &weights, &[&a, &c], &out, iw, ih));
    let got = out.download(&g).unwrap();
    let want = reference::conv2d_same(&x, cin, hu, wu, &wt, &b, 5);
    for y in 0..hu {
        for xx in 0..wu {
            let v = got[y * wu + xx];
            if xx < iw as usize && y < ih as usize {
                let e = want[(5 * hu + y) * wu + xx];
                assert!(
                    (v - e).abs() < conv_tolerance(cin),
                    "({xx}, {y}): {v} vs {e}"
                );
            } else {
                assert_eq!(v, 0.0, "({xx}, {y}) outside the region");
            }
        }
    }
}

#[test]
fn describe_matches_reference() {
    let g = gpu();
    let (cin, cout, w, h, dim) = (11usize, 40usize, 23u32, 17u32, 32u32);
    let (wu, hu) = (w as usize, h as usize);
    let x = random(cin * hu * wu, 31);
    let (weights, wt, b) = conv_weights(&g, cin, cout, None);
    let geom = Geometry::new(w, h);
    let a = act(&g, geom, 6, 4, &x[..6 * hu * wu]);
    let c = act(&g, geom, 5, 8, &x[6 * hu * wu..]);
    // Pixels everywhere, corners included; 70 points (not a multiple of 64).
    let mut index: Vec<u32> = vec![0, w - 1, (h - 1) * w, h * w - 1];
    index.extend((0..66).map(|i| (i * 37 + 5) % (w * h)));
    let n = index.len();
    let ib = g.upload("index", &index).unwrap();
    let mut state = vec![0u32; 8];
    state[STATE_COUNT] = n as u32;
    let sb = g.upload("state", &state).unwrap();
    let desc = g.storage("desc", (n as u64 + 10) * dim as u64 * 4).unwrap();
    let k = Describe::new(&g).unwrap();
    run(&g, |rec| {
        let at = Sampled {
            index: &ib,
            w,
            state: &sb,
            desc: &desc,
            dim,
            cap: n as u32 + 10,
        };
        k.record(rec, &weights, &[&a, &c], &at)
    });
    let got: Vec<f32> = g.read(&desc, 0, n * dim as usize).unwrap();
    let want = reference::conv2d_same(&x, cin, hu, wu, &wt, &b, 5);
    for (i, &idx) in index.iter().enumerate() {
        for o in 0..dim as usize {
            let v = got[i * dim as usize + o];
            let e = want[o * hu * wu + idx as usize];
            assert!(
                (v - e).abs() < conv_tolerance(cin),
                "point {i} channel {o}: {v} vs {e}"
            );
        }
    }
}

#[test]
fn blocks_match_reference() {
    let g = gpu();
    let blocks = Blocks::new(&g).unwrap();
    let (c, w, h) = (11usize, 26u32, 18u32);
    let (wu, hu) = (w as usize, h as usize);
    // Values with a large common offset: the variance must not cancel.
    let x: Vec<f32> = random(c * wu * hu, 41)
        .iter()
        .map(|v| 3.0 + 2.0 * v)
        .collect();
    let alpha = random(c + 3, 42);
    let big = Geometry::new(w, h);
    let small = big.half();
    let src = act(&g, big, c, 4, &x);
    let pooled = Act::with_chunks(&g, "p", small, c as u32, 3).unwrap();
    let up = Act::with_chunks(&g, "u", big, c as u32, 5).unwrap();
    let alpha_b = g.upload("alpha", &alpha).unwrap();
    let moments = g.storage("moments", 2 * 4 * 64).unwrap();
    run(&g, |rec| {
        blocks.pool(rec, &src, &pooled);
        blocks.upsample(rec, &pooled, &up);
    });
    let want_pool = reference::avg_pool2(&x, c, hu, wu);
    let (e, at) = max_abs_diff(&pooled.download(&g).unwrap(), &want_pool);
    assert!(e < 1e-6, "pool: {e} at {at}");
    let want_up = reference::upsample2(&want_pool, c, hu / 2, wu / 2);
    let (e, at) = max_abs_diff(&up.download(&g).unwrap(), &want_up);
    assert!(e < 2e-6, "upsample: {e} at {at}");
    check_border_zero(&g, &up);
    // Normalise in place, PReLU weights from slot 3 on (a skip after 3 channels).
    run(&g, |rec| blocks.norm(rec, &up, &alpha_b, 3, &moments));
    let want = reference::instance_norm_prelu(&want_up, c, hu, wu, &alpha[3..], EPS);
    let (e, at) = max_abs_diff(&up.download(&g).unwrap(), &want);
    assert!(e < 1e-5, "instance norm + PReLU: {e} at {at}");
    check_border_zero(&g, &up);
}

/// kornia 0.9.2 `resize(x, size, antialias=True)` of `x[c][y][x] = ((7c + 13y + 29x) % 31) / 31`
/// (`kornia.geometry.transform.resize`, float32, 1 thread; 1×37×53 → 20×60 downscales y and
/// upscales x, 1×40×30 → 80×60 only upscales): the sum of the output and
/// samples `(flat index, value)`.
type ResizeCase = (
    (usize, usize, usize),
    (usize, usize),
    f64,
    [(usize, f32); 9],
);
const KORNIA_RESIZE: [ResizeCase; 4] = [
    (
        (3, 37, 53),
        (11, 16),
        255.471513,
        [
            (0, 0.5094611),
            (66, 0.5129613),
            (132, 0.5219139),
            (198, 0.5029514),
            (264, 0.5068938),
            (330, 0.5005692),
            (396, 0.4409012),
            (462, 0.4398068),
            (527, 0.5448259),
        ],
    ),
    (
        (1, 37, 53),
        (20, 60),
        580.175140,
        [
            (0, 0.2051234),
            (150, 0.4191552),
            (300, 0.401779),
            (450, 0.5140135),
            (600, 0.8846995),
            (750, 0.7471303),
            (900, 0.6040688),
            (1050, 0.6191908),
            (1199, 0.5605164),
        ],
    ),
    (
        (1, 300, 280),
        (64, 50),
        1548.388216,
        [
            (0, 0.4680809),
            (400, 0.4790751),
            (800, 0.4755748),
            (1200, 0.4808904),
            (1600, 0.4763612),
            (2000, 0.4716827),
            (2400, 0.4758946),
            (2800, 0.4725089),
            (3199, 0.4681098),
        ],
    ),
    (
        (1, 40, 30),
        (80, 60),
        2325.290305,
        [
            (0, 0.0),
            (600, 0.2419355),
            (1200, 0.3387097),
            (1800, 0.4354839),
            (2400, 0.532258),
            (3000, 0.3790323),
            (3600, 0.4758064),
            (4200, 0.5725806),
            (4799, 0.483871),
        ],
    ),
];

#[test]
fn resize_reference_matches_kornia() {
    // The first case is resize(x, 16, side="long"): 53×37 → 16×11.
    assert_eq!(reference::resized_size(53, 37, 16), (16, 11));
    assert_eq!(reference::resized_size(1024, 682, 1024), (1024, 682));
    assert_eq!(reference::resized_size(768, 1024, 1024), (768, 1024));
    assert_eq!(reference::resized_size(256, 192, 1024), (1024, 768));
    for ((c, h, w), (h1, w1), sum, samples) in KORNIA_RESIZE {
        let mut x = vec![0f32; c * h * w];
        for ch in 0..c {
            for y in 0..h {
                for xx in 0..w {
                    x[(ch * h + y) * w + xx] = ((ch * 7 + y * 13 + xx * 29) % 31) as f32 / 31.0;
                }
            }
        }
        let got = reference::resize(&x, c, h, w, h1, w1);
        let s: f64 = got.iter().map(|&v| v as f64).sum();
        assert!(
            (s - sum).abs() < 1e-3,
            "{c}×{h}×{w} → {h1}×{w1}: sum {s} vs {sum}"
        );
        for (i, v) in samples {
            assert!(
                (got[i] - v).abs() < 2e-6,
                "{c}×{h}×{w} → {h1}×{w1} [{i}]: {} vs {v}",
                got[i]
            );
        }
    }
}

#[test]
fn preprocess_matches_reference() {
    let g = gpu();
    let pre = Preprocess::new(&g).unwrap();
    // Identity, downscale with antialiasing (both axes, and one axis only), upscale.
    for (src, dst) in [
        ((37u32, 23u32), (37u32, 23u32)),
        ((53, 37), (16, 11)),
        ((40, 30), (17, 30)),
        ((20, 30), (27, 40)),
    ] {
        let (w, h) = (src.0 as usize, src.1 as usize);
        let bytes: Vec<u8> = random(w * h * 3, 51)
            .iter()
            .map(|v| ((v + 1.0) * 127.9) as u8)
            .collect();
        let r = Resampling::new(src, dst);
        let geom = Geometry::new(dst.0.next_multiple_of(16), dst.1.next_multiple_of(16));
        let image = Act::new(&g, "image", geom, 3).unwrap();
        // Garbage in the padding must be overwritten with zeros.
        image.upload(&g, &vec![7.0; (3 * geom.w * geom.h) as usize]);
        let mut packed = bytes.clone();
        packed.resize(bytes.len().next_multiple_of(4), 0);
        let rgb = g.upload("rgb", &packed).unwrap();
        let planes = [
            g.storage("p0", (w * h * 4) as u64).unwrap(),
            g.storage("p1", (w * h * 4) as u64).unwrap(),
        ];
        let taps = g.upload("taps", &r.taps()).unwrap();
        run(&g, |rec| pre.record(rec, &r, &rgb, &planes, &taps, &image));
        let got = image.download(&g).unwrap();
        let planar: Vec<f32> = (0..3 * w * h)
            .map(|j| bytes[(j % (w * h)) * 3 + j / (w * h)] as f32 / 255.0)
            .collect();
        let want = reference::resize(&planar, 3, h, w, dst.1 as usize, dst.0 as usize);
        let (gw, gh) = (geom.w as usize, geom.h as usize);
        for c in 0..3 {
            for y in 0..gh {
                for x in 0..gw {
                    let v = got[(c * gh + y) * gw + x];
                    let e = if x < dst.0 as usize && y < dst.1 as usize {
                        want[(c * dst.1 as usize + y) * dst.0 as usize + x]
                    } else {
                        0.0
                    };
                    assert!(
                        (v - e).abs() < 2e-6,
                        "{src:?} → {dst:?}: channel {c} ({x}, {y}): {v} vs {e}"
                    );
                }
            }
        }
        check_border_zero(&g, &image);
    }
}

/// Runs the GPU selection on a heatmap; returns (raster indices, scores, keypoints).
fn gpu_select(
    g: &GpuContext,
    heat: &[f32],
    w: u32,
    h: u32,
    s: &Selection,
    scale: [f32; 2],
) -> (Vec<usize>, Vec<f32>, Vec<[f32; 2]>) {
    let detect = Detect::new(g).unwrap();
    let geom = Geometry::new(w.next_multiple_of(16), h.next_multiple_of(16));
    // The heatmap fills the top-left of larger planes, with garbage beside it.
    let mut full = vec![1e6f32; (geom.w * geom.h) as usize];
    for y in 0..h as usize {
        full[y * geom.w as usize..][..w as usize]
            .copy_from_slice(&heat[y * w as usize..][..w as usize]);
    }
    let map = act(g, geom, 1, 1, &full);
    let bufs = DetectBuffers::new(g, s).unwrap();
    let cap = s.keypoint_capacity() as u64;
    let index = g.storage("index", cap * 4).unwrap();
    let scores = g.storage("scores", cap * 4).unwrap();
    let descriptors = g.storage("desc", cap * 4 * 4).unwrap();
    let keypoints = g.storage("kpts", cap * 8).unwrap();
    let out = Outputs {
        index: &index,
        scores: &scores,
        descriptors: &descriptors,
        keypoints: &keypoints,
        dim: 4,
    };
    run(g, |rec| {
        detect.select(rec, s, &map, &bufs, &out);
        detect.finish(rec, s, &map, &bufs, &out, scale);
    });
    let n = g.read::<u32>(&bufs.state, STATE_COUNT, 1).unwrap()[0] as usize;
    if n == 0 {
        return (Vec::new(), Vec::new(), Vec::new());
    }
    let idx: Vec<u32> = g.read(&index, 0, n).unwrap();
    let k: Vec<f32> = g.read(&keypoints, 0, 2 * n).unwrap();
    (
        idx.iter().map(|&i| i as usize).collect(),
        g.read(&scores, 0, n).unwrap(),
        k.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
    )
}

#[test]
fn detect_matches_reference() {
    let g = gpu();
    let (w, h) = (45u32, 29u32);
    // Coarse values: plateaus and ties at every cut.
    let coarse: Vec<f32> = random((w * h) as usize, 61)
        .iter()
        .map(|v| (v * 6.0).round() / 4.0)
        .collect();
    let fine: Vec<f32> = random((w * h) as usize, 62)
        .iter()
        .map(|v| v * 3.0)
        .collect();
    for (heat, threshold, window) in [
        (&coarse, 0.0f32, 5u32),
        (&fine, 0.0, 5),
        (&fine, -0.5, 3),
        (&coarse, 0.2, 4),
        (&fine, 0.0, 1),
    ] {
        let keep = reference::nms(heat, h as usize, w as usize, window as usize, threshold);
        let all = keep.iter().filter(|&&k| k).count();
        assert!(all > 3, "too few maxima to test with");
        for max_k in [
            None,
            Some(1),
            Some(3),
            Some(all - 1),
            Some(all),
            Some(all + 5),
            Some(all / 2),
        ] {
            let want = reference::top_k(heat, &keep, max_k);
            let s = Selection {
                w,
                h,
                window,
                threshold,
                max_k: max_k.map_or(u32::MAX, |k| k as u32),
            };
            let scale = [0.5f32, 2.0];
            let (got, scores, kpts) = gpu_select(&g, heat, w, h, &s, scale);
            assert_eq!(
                got, want,
                "window {window}, threshold {threshold}, max {max_k:?} of {all}"
            );
            for (i, &idx) in got.iter().enumerate() {
                assert_eq!(scores[i], heat[idx]);
                let (x, y) = ((idx % w as usize) as f32, (idx / w as usize) as f32);
                assert_eq!(
                    kpts[i],
                    [(x + 0.5) / scale[0] - 0.5, (y + 0.5) / scale[1] - 0.5]
                );
            }
        }
    }
}

/// The keypoints of a fixture as integer pixels (they are: scale 1).
fn pixel_set(k: &[[f32; 2]]) -> HashSet<(i32, i32)> {
    k.iter()
        .map(|p| {
            assert!(
                p[0].fract() == 0.0 && p[1].fract() == 0.0,
                "{p:?} is not an integer pixel"
            );
            (p[0] as i32, p[1] as i32)
        })
        .collect()
}

struct Parity {
    agreement: f64,
    only_ours: usize,
    only_theirs: usize,
    score_err: f32,
    desc_err: f32,
    min_cos: f32,
}

/// Compares keypoint sets, and scores and descriptors at the common keypoints.
fn compare(ours: &ImageFeatures, scores: &[f32], kpts: &[[f32; 2]], desc: &[f32]) -> Parity {
    let a = pixel_set(&ours.keypoints);
    let b = pixel_set(kpts);
    let common = a.intersection(&b).count();
    let theirs: std::collections::HashMap<(i32, i32), usize> = kpts
        .iter()
        .enumerate()
        .map(|(i, p)| ((p[0] as i32, p[1] as i32), i))
        .collect();
    let (mut score_err, mut desc_err, mut min_cos) = (0f32, 0f32, 1f32);
    for (i, p) in ours.keypoints.iter().enumerate() {
        if let Some(&j) = theirs.get(&(p[0] as i32, p[1] as i32)) {
            score_err = score_err.max((ours.scores[i] - scores[j]).abs());
            let (u, v) = (
                &ours.descriptors[i * DESC_DIM..][..DESC_DIM],
                &desc[j * DESC_DIM..][..DESC_DIM],
            );
            desc_err = desc_err.max(max_abs_diff(u, v).0);
            min_cos = min_cos.min(u.iter().zip(v).map(|(x, y)| x * y).sum());
        }
    }
    Parity {
        agreement: common as f64 / a.len().max(b.len()) as f64,
        only_ours: a.len() - common,
        only_theirs: b.len() - common,
        score_err,
        desc_err,
        min_cos,
    }
}

/// A fixture's image as RGB bytes: raw `image` [H, W, 3], or lossless `image_png`.
/// Our keypoints against a fixture's (`keypoints`, `scores`, `descriptors`), reported.
fn fixture_parity(
    ours: &ImageFeatures,
    f: &lightglue_wgpu::TensorFile,
    theirs: &str,
) -> (Vec<[f32; 2]>, Parity) {
    let kpts: Vec<[f32; 2]> = f
        .f32("keypoints")
        .unwrap()
        .data
        .chunks(2)
        .map(|c| [c[0], c[1]])
        .collect();
    let p = compare(
        ours,
        &f.f32("scores").unwrap().data,
        &kpts,
        &f.f32("descriptors").unwrap().data,
    );
    eprintln!(
        "keypoints: {:.2} % identical ({} only ours, {} only {theirs}'s), score err {:.2e}, descriptor err {:.2e}, min cos {:.6}",
        100.0 * p.agreement,
        p.only_ours,
        p.only_theirs,
        p.score_err,
        p.desc_err,
        p.min_cos
    );
    (kpts, p)
}

fn load_image(name: &str) -> (Vec<u8>, u32, u32, lightglue_wgpu::TensorFile) {
    let f = fixture(name);
    if f.contains("image_png") {
        let png = f.u8("image_png").unwrap().1;
        let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png)
            .unwrap()
            .to_rgb8();
        let (w, h) = img.dimensions();
        return (img.into_raw(), w, h, f);
    }
    let (shape, img) = f.u8("image").unwrap();
    (img, shape[1] as u32, shape[0] as u32, f)
}

/// The raw 129-channel map of a 256×192 crop against kornia's `heatmap_and_dense_descriptors`.
///
/// Tolerance: kornia computes in f32 with oneDNN's summation order; ten layers of 5×5
/// convolutions over up to 128 channels (3,200-term sums) through instance norms give
/// differences of ~1e-4 relative at the output. The fixture's descriptors are stored as
/// f16 (relative rounding 2⁻¹¹ ≈ 5e-4), so they are compared within that plus 1e-3.
/// A wrong tap order, pooling or upsampling convention, or norm statistics change the map
/// by O(1).
#[test]
fn small_image_map_matches_kornia() {
    let (img, w, h, f) = load_image("disk_extract_small");
    let t0 = Instant::now();
    let config = DiskConfig {
        resize: None,
        ..Default::default()
    };
    let dense = disk().dense_map(&img, w, h, &config).unwrap();
    eprintln!("dense map {w}×{h}: {:.2} s", t0.elapsed().as_secs_f64());
    let n = (w * h) as usize;
    let heat = f.f32("heatmap").unwrap().data;
    let desc = f.f32("descriptors_map").unwrap().data;
    let scale = heat.iter().fold(0f32, |m, v| m.max(v.abs()));
    let (e, at) = max_abs_diff(&dense.data[DESC_DIM * n..], &heat);
    eprintln!("heatmap: max |error| {e:.2e} at {at} (max |logit| {scale:.1})");
    assert!(e < 2e-3 * scale.max(1.0), "heatmap: {e} at {at}");
    // The fixture keeps every `step`-th pixel of the descriptor map (tools/slim.py).
    let step: usize = f
        .metadata("descriptors_map_step")
        .map_or(1, |s| s.parse().unwrap());
    let (sw, sh) = ((w as usize).div_ceil(step), (h as usize).div_ceil(step));
    assert_eq!(desc.len(), DESC_DIM * sw * sh);
    let sampled: Vec<f32> = (0..DESC_DIM)
        .flat_map(|c| (0..sh).flat_map(move |y| (0..sw).map(move |x| (c, y * step, x * step))))
        .map(|(c, y, x)| dense.data[(c * h as usize + y) * w as usize + x])
        .collect();
    let mut worst = (0f32, 0usize);
    for (i, (&g, &r)) in sampled.iter().zip(&desc).enumerate() {
        let excess = (g - r).abs() - r.abs() * 2f32.powi(-11);
        if excess > worst.0 {
            worst = (excess, i);
        }
    }
    let (e, at) = max_abs_diff(&sampled, &desc);
    eprintln!(
        "descriptor map: max |error| {e:.2e} at {at}, beyond f16 rounding {:.2e}",
        worst.0
    );
    assert!(
        worst.0 < 1e-3,
        "descriptor map: {} beyond f16 rounding at {}",
        worst.0,
        worst.1
    );
}

/// Keypoints of the 256×192 crop (no resize, 512 at most) against kornia's `DISK.forward`.
#[test]
fn small_image_keypoints_match_kornia() {
    let (img, w, h, f) = load_image("disk_extract_small");
    let config = DiskConfig {
        resize: None,
        max_keypoints: Some(512),
        ..Default::default()
    };
    let t0 = Instant::now();
    let ours = disk().extract_rgb8_with(&img, w, h, &config).unwrap();
    eprintln!(
        "extract {w}×{h}: {:.2} s, {} keypoints",
        t0.elapsed().as_secs_f64(),
        ours.len()
    );
    let (kpts, p) = fixture_parity(&ours, &f, "kornia");
    assert_eq!(ours.len(), kpts.len());
    assert!(p.agreement >= 0.99);
    assert!(
        p.score_err < 2e-3 && p.desc_err < 2e-4,
        "scores {} descriptors {}",
        p.score_err,
        p.desc_err
    );
    // Raster order.
    let order: Vec<(i32, i32)> = ours
        .keypoints
        .iter()
        .map(|k| (k[1] as i32, k[0] as i32))
        .collect();
    assert!(order.windows(2).all(|p| p[0] < p[1]), "not in raster order");
}

/// LightGlue's DISK wrapper end to end on DSC_0410.JPG (1024×682, decoded by OpenCV, stored in
/// the fixture): resize to 1024 (an identity here), 2048 keypoints.
#[test]
fn dsc_image_matches_lightglue() {
    let (img, w, h, f) = load_image("disk_extract_dsc");
    let t0 = Instant::now();
    let ours = disk()
        .extract_rgb8_with(&img, w, h, &DiskConfig::default())
        .unwrap();
    eprintln!(
        "extract {w}×{h}: {:.2} s, {} keypoints",
        t0.elapsed().as_secs_f64(),
        ours.len()
    );
    let size = f.f32("image_size").unwrap().data;
    assert_eq!(
        [ours.image_size[0] as f32, ours.image_size[1] as f32],
        [size[0], size[1]]
    );
    let (kpts, p) = fixture_parity(&ours, &f, "LightGlue");
    assert_eq!(ours.len(), kpts.len());
    assert!(p.agreement >= 0.99);
    assert!(
        p.score_err < 5e-3 && p.desc_err < 5e-4,
        "scores {} descriptors {}",
        p.score_err,
        p.desc_err
    );
}

/// GPU-resident keypoints go straight into the matcher and give what the CPU copies give;
/// a result's buffers are its own (the next extraction does not overwrite them).
#[test]
fn gpu_keypoints_feed_the_matcher() {
    use lightglue_wgpu::{Matcher, MatcherConfig};
    let (img, w, h, _) = load_image("disk_extract_small");
    // The second view: the crop shifted by 24 pixels.
    let (w1, dx) = (w - 24, 24usize);
    let shifted: Vec<u8> = (0..h as usize)
        .flat_map(|y| {
            img[(y * w as usize + dx) * 3..(y * w as usize + dx + w1 as usize) * 3].to_vec()
        })
        .collect();
    let config = DiskConfig {
        resize: None,
        max_keypoints: Some(256),
        ..Default::default()
    };
    let d = disk();
    let a = pollster::block_on(d.extract_gpu_with(&img, w, h, &config, false)).unwrap();
    let a_now = a.download(d.gpu()).unwrap();
    let b = pollster::block_on(d.extract_gpu_with(&shifted, w1, h, &config, false)).unwrap();
    assert_eq!(
        a.download(d.gpu()).unwrap(),
        a_now,
        "overwritten by the next extraction"
    );
    let b_cpu = b.download(d.gpu()).unwrap();
    assert_eq!((a.count, b.count), (a_now.len(), b_cpu.len()));
    // The future that waits without blocking gives the same keypoints.
    let a_async = pollster::block_on(d.extract_gpu_with(&img, w, h, &config, true)).unwrap();
    assert_eq!(a_async.download(d.gpu()).unwrap(), a_now);
    let weights = common::disk_lightglue();
    let matcher = Matcher::new(d.gpu(), &weights, MatcherConfig::default()).unwrap();
    let on_gpu = matcher.match_gpu_features(&a, &b).unwrap();
    let on_cpu = matcher
        .match_features(&a_now.features(), &b_cpu.features())
        .unwrap();
    assert_eq!(on_gpu.matches, on_cpu.matches);
    // Most matches are the shift.
    let good = on_gpu
        .matches
        .iter()
        .filter(|[i, j]| {
            let (p, q) = (a_now.keypoints[*i as usize], b_cpu.keypoints[*j as usize]);
            (p[0] - dx as f32 - q[0]).abs() < 1.5 && (p[1] - q[1]).abs() < 1.5
        })
        .count();
    eprintln!("{} matches, {good} at the shift", on_gpu.matches.len());
    assert!(on_gpu.matches.len() > 100 && good * 10 >= on_gpu.matches.len() * 9);
}

#[test]
fn bad_input_is_an_error() {
    let d = disk();
    let c = DiskConfig::default();
    let invalid = |r: lightglue_wgpu::Result<ImageFeatures>| match r {
        Err(Error::InvalidInput(m)) => m,
        other => panic!("expected InvalidInput, got {other:?}"),
    };
    invalid(d.extract_rgb8_with(&[], 0, 0, &c));
    invalid(d.extract_rgb8_with(&[0; 30], 4, 3, &c));
    // 15 pixels tall after resizing (1024 × 15).
    let m = invalid(d.extract_rgb8_with(&vec![0; 2048 * 30 * 3], 2048, 30, &c));
    assert!(m.contains("16×16"), "{m}");
    invalid(d.extract_rgb8_with(
        &vec![0; 20 * 15 * 3],
        20,
        15,
        &DiskConfig {
            resize: None,
            ..c.clone()
        },
    ));
    invalid(d.extract_rgb8_with(
        &vec![0; 20 * 20 * 3],
        20,
        20,
        &DiskConfig {
            resize: Some(0),
            ..c.clone()
        },
    ));
    invalid(d.extract_rgb8_with(&vec![0; 20 * 20 * 3 - 1], 20, 20, &c));
    // The smallest image there is.
    let small = d
        .extract_rgb8_with(
            &vec![128; 16 * 16 * 3],
            16,
            16,
            &DiskConfig {
                resize: None,
                ..c.clone()
            },
        )
        .unwrap();
    assert_eq!(small.image_size, [16, 16]);
    assert_eq!(small.descriptors.len(), small.len() * DESC_DIM);
}

/// Timing of convolution tiles on a 96→64 layer at 256×192, variants interleaved (the
/// machine is shared): `cargo test --release --test disk conv_tiles -- --ignored --nocapture`.
#[test]
#[ignore]
fn conv_tiles() {
    let g = gpu();
    let (cin, cout, w, h) = (96usize, 64usize, 256u32, 192u32);
    let geom = Geometry::new(w, h);
    let (weights, _, _) = conv_weights(&g, cin, cout, None);
    let x = Act::new(&g, "x", geom, cin as u32).unwrap();
    x.upload(&g, &random(cin * (w * h) as usize, 3));
    let y = Act::new(&g, "y", geom, cout as u32).unwrap();
    let flops = 2.0 * 25.0 * (cin * cout) as f64 * (w * h) as f64;
    let convs: Vec<Conv> = [(8, 4), (8, 8)]
        .iter()
        .map(|&(channels, rows)| Conv::new(&g, Tile { channels, rows }).unwrap())
        .collect();
    let mut best = vec![f64::MAX; convs.len()];
    for round in 0..5 {
        for (i, conv) in convs.iter().enumerate() {
            let t0 = Instant::now();
            run(&g, |rec| {
                conv.record(rec, &weights, &[&x], &y, 0, cout as u32)
            });
            let t = t0.elapsed().as_secs_f64();
            if round == 0 {
                eprintln!("{:?}: first run (compiles) {t:.2} s", conv.tile());
            } else {
                best[i] = best[i].min(t);
            }
        }
    }
    for (conv, t) in convs.iter().zip(best) {
        eprintln!(
            "{:?}: best {:.3} s, {:.1} GFLOP/s",
            conv.tile(),
            t,
            flops / t / 1e9
        );
    }
}

/// Extraction time of the bundled DSC pair at 1024 (2048 keypoints), and GPU time per stage:
/// `cargo test --release --test disk extract_timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn extract_timing() {
    let d = disk();
    let images: Vec<image::RgbImage> = ["assets/DSC_0410.JPG", "assets/DSC_0411.JPG"]
        .iter()
        .map(|p| image::open(path(p)).unwrap().to_rgb8())
        .collect();
    let c = DiskConfig::default();
    for round in 0..3 {
        if round == 2 {
            d.set_profiling(true);
        }
        for (i, im) in images.iter().enumerate() {
            let t0 = Instant::now();
            let (rgb, w, h) = (im.as_raw(), im.width(), im.height());
            let k = pollster::block_on(d.extract_gpu_with(rgb, w, h, &c, false)).unwrap();
            eprintln!(
                "round {round} image {i}: {:.2} s, {} keypoints",
                t0.elapsed().as_secs_f64(),
                k.count
            );
        }
    }
    eprintln!("workspace: {:.0} MB", d.workspace_bytes() as f64 / 1e6);
    let mut total = 0.0;
    for (stage, (ms, n)) in d.profile_ms() {
        eprintln!("{stage:>20}: {:8.1} ms over 2 images ({n} passes)", ms);
        total += ms;
    }
    eprintln!("{:>20}: {total:8.1} ms", "total");
    d.set_profiling(false);
}
