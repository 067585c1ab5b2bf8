//! ALIKED's operators on the GPU one kernel at a time: the deformable convolution, DKD and
//! SDDH against the official operators (`tests/fixtures/aliked_ops.safetensors`, from
//! tools/reference.py `fx_aliked_ops`) and against their CPU references (src/cpu/aliked.rs) on
//! awkward inputs; and bad input to the whole extractor.

mod common;

use std::sync::OnceLock;

use common::{fixture, gpu, random};
use lightglue_wgpu::cpu::aliked as reference;
use lightglue_wgpu::extract::aliked::dkd::{Detection, Dkd, DkdBuffers, MapLayout, STATE_COUNT};
use lightglue_wgpu::extract::aliked::layers::{Act, Columns, Conv, Io, Layers, Level, Size};
use lightglue_wgpu::extract::aliked::sddh::{FeatureLevels, Keypoints, Sddh};
use lightglue_wgpu::extract::aliked::weights::{ConvWeights, SddhWeights};
use lightglue_wgpu::extract::aliked::{Aliked, AlikedModel, AlikedWeights};
use lightglue_wgpu::extract::{ExtractOptions, Extractor};
use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::{Error, GpuContext, ImageFeatures, TensorFile};

fn ops() -> &'static TensorFile {
    static OPS: OnceLock<TensorFile> = OnceLock::new();
    OPS.get_or_init(|| fixture("aliked_ops"))
}

fn f32s(name: &str) -> Vec<f32> {
    ops().f32(name).unwrap().data
}

/// Records with `f`, submits and waits.
fn run(g: &GpuContext, f: impl FnOnce(&mut Recorder)) {
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(g, &mut cache, "aliked ops test");
    f(&mut rec);
    rec.submit().unwrap();
    g.device()
        .poll(wgpu::PollType::wait_indefinitely())
        .unwrap();
}

/// Largest |a − b| relative to the largest |b|.
fn rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter().zip(b).fold(0f32, |m, (x, y)| {
        m.max((x - y).abs())
            .max(if x.is_nan() { f32::INFINITY } else { 0.0 })
    }) / scale
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    let (e, _) = common::max_abs_diff(a, b);
    e
}

// ---------------------------------------------------------------- deformable convolution

/// The GPU's column matrix and output of a deformable 3×3 conv (`weight` `[cout][cin][3][3]`,
/// no bias) of `x` `[cin][h][w]` moved by `offset` `[18][h][w]`, clamped to ±`max_offset`.
fn gpu_deform(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    offset: &[f32],
    weight: &[f32],
    max_offset: f32,
) -> (Vec<f32>, Vec<f32>) {
    let g = gpu();
    let layers = Layers::new(&g).unwrap();
    let cout = weight.len() / (cin * 9);
    let s = Size {
        w: w as u32,
        h: h as u32,
    };
    let xb = g.upload("x", x).unwrap();
    let ob = g.upload("offsets", offset).unwrap();
    let cols = g.storage("cols", (cin * 9 * h * w * 4) as u64).unwrap();
    let out = g.storage("out", (cout * h * w * 4) as u64).unwrap();
    let cw = ConvWeights {
        cout,
        cin,
        taps: 9,
        weight: weight.to_vec(),
        bias: vec![0.0; cout],
    };
    let conv = Conv::columns(&g, "dcn", &cw).unwrap();
    run(&g, |rec| {
        layers.deform_columns(
            rec,
            s,
            cin as u32,
            max_offset,
            Columns {
                inp: &xb,
                offsets: &ob,
                cols: &cols,
            },
        );
        layers.conv(rec, &conv, s, Io::new(&cols, &out), Act::None);
    });
    (
        g.read(&cols, 0, cin * 9 * h * w).unwrap(),
        g.read(&out, 0, cout * h * w).unwrap(),
    )
}

/// The official module on the GPU as the network runs it: the offset conv (3×3 with bias),
/// the sampling with the clamp to ±max(h, w)/4, the 1×1 over the columns. Returns the raw
/// offsets and the output.
fn gpu_deformable_layer(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    offset_weight: &[f32],
    offset_bias: &[f32],
    weight: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let g = gpu();
    let layers = Layers::new(&g).unwrap();
    let cout = weight.len() / (cin * 9);
    let s = Size {
        w: w as u32,
        h: h as u32,
    };
    let offset = Conv::new(
        &g,
        "dcn.offset",
        &ConvWeights {
            cout: 18,
            cin,
            taps: 9,
            weight: offset_weight.to_vec(),
            bias: offset_bias.to_vec(),
        },
    )
    .unwrap();
    let conv = Conv::columns(
        &g,
        "dcn",
        &ConvWeights {
            cout,
            cin,
            taps: 9,
            weight: weight.to_vec(),
            bias: vec![0.0; cout],
        },
    )
    .unwrap();
    let xb = g.upload("x", x).unwrap();
    let ob = g.storage("offsets", (18 * h * w * 4) as u64).unwrap();
    let cols = g.storage("cols", (cin * 9 * h * w * 4) as u64).unwrap();
    let out = g.storage("out", (cout * h * w * 4) as u64).unwrap();
    let max_offset = h.max(w) as f32 / 4.0;
    run(&g, |rec| {
        layers.conv(rec, &offset, s, Io::new(&xb, &ob), Act::None);
        layers.deform_columns(
            rec,
            s,
            cin as u32,
            max_offset,
            Columns {
                inp: &xb,
                offsets: &ob,
                cols: &cols,
            },
        );
        layers.conv(rec, &conv, s, Io::new(&cols, &out), Act::None);
    });
    (
        g.read(&ob, 0, 18 * h * w).unwrap(),
        g.read(&out, 0, cout * h * w).unwrap(),
    )
}

/// The bare operator has no clamp; the kernel always clamps, so give it one it never reaches.
const NO_CLAMP: f32 = f32::MAX;

#[test]
fn deform_conv_matches_torchvision() {
    let (cin, h, w) = (5, 7, 9);
    let x = f32s("dcn.input");
    let off = f32s("dcn.offset");
    let wt = f32s("dcn.weight");
    let want = f32s("dcn.out");
    // The reference against torchvision (its float64 replay agrees to 1.2e-6).
    let cpu = reference::deform_conv2d(&x, cin, h, w, &off, &wt, f32::INFINITY);
    let d = rel_diff(&cpu, &want);
    eprintln!("dcn: cpu vs torchvision {d:.2e}");
    assert!(d < 1e-5, "cpu: {d}");
    let (cols, out) = gpu_deform(&x, cin, h, w, &off, &wt, NO_CLAMP);
    let want_cols = reference::deform_columns(&x, cin, h, w, &off, f32::INFINITY);
    let dc = max_abs(&cols, &want_cols);
    let d = rel_diff(&out, &want);
    eprintln!("dcn: gpu columns vs cpu {dc:.2e}, gpu vs torchvision {d:.2e}");
    assert!(dc < 1e-6, "columns: {dc}");
    assert!(d < 1e-5, "gpu: {d}");
}

#[test]
fn deformable_layer_matches_the_official_module() {
    let (cin, h, w) = (5, 11, 6);
    let x = f32s("dcn2.input");
    let ow = f32s("dcn2.offset_weight");
    let ob = f32s("dcn2.offset_bias");
    let wt = f32s("dcn2.weight");
    let want_off = f32s("dcn2.offset");
    let want = f32s("dcn2.out");
    let (cpu_off, cpu) = reference::deformable_conv2d(&x, cin, h, w, &ow, &ob, &wt);
    let (a, b) = (rel_diff(&cpu_off, &want_off), rel_diff(&cpu, &want));
    eprintln!("dcn2: cpu vs official: offsets {a:.2e}, out {b:.2e}");
    assert!(a < 1e-5 && b < 1e-5, "cpu: {a}, {b}");
    let (raw, out) = gpu_deformable_layer(&x, cin, h, w, &ow, &ob, &wt);
    let mo = h.max(w) as f32 / 4.0;
    let clamped: Vec<f32> = raw.iter().map(|v| v.clamp(-mo, mo)).collect();
    let hit = want_off.iter().filter(|v| v.abs() == mo).count();
    assert!(hit > 200, "the fixture clamps {hit} offsets");
    let (a, b) = (rel_diff(&clamped, &want_off), rel_diff(&out, &want));
    eprintln!("dcn2: gpu vs official: offsets {a:.2e}, out {b:.2e}");
    assert!(a < 1e-5 && b < 1e-5, "gpu: {a}, {b}");
}

struct DeformCase {
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    /// Offsets uniform in ±spread.
    spread: f32,
    /// Rounded to multiples of this (exact pixel and half-pixel hits), or 0.
    step: f32,
    max_offset: f32,
}

#[test]
fn deform_matches_reference_on_awkward_shapes() {
    let cases = [
        // One pixel: every tap but the centre samples outside.
        DeformCase {
            cin: 3,
            cout: 5,
            h: 1,
            w: 1,
            spread: 1.5,
            step: 0.0,
            max_offset: NO_CLAMP,
        },
        // A column and a row.
        DeformCase {
            cin: 4,
            cout: 6,
            h: 13,
            w: 1,
            spread: 3.0,
            step: 0.0,
            max_offset: NO_CLAMP,
        },
        DeformCase {
            cin: 2,
            cout: 3,
            h: 1,
            w: 17,
            spread: 3.0,
            step: 0.5,
            max_offset: NO_CLAMP,
        },
        // Offsets far outside the image.
        DeformCase {
            cin: 7,
            cout: 9,
            h: 5,
            w: 7,
            spread: 20.0,
            step: 0.0,
            max_offset: NO_CLAMP,
        },
        // The module's clamp (max(h, w)/4), often hit.
        DeformCase {
            cin: 5,
            cout: 4,
            h: 11,
            w: 6,
            spread: 6.0,
            step: 0.0,
            max_offset: 2.75,
        },
        // Whole and half pixels (the bilinear weights' edge cases), more input planes.
        DeformCase {
            cin: 16,
            cout: 10,
            h: 9,
            w: 12,
            spread: 4.0,
            step: 0.5,
            max_offset: 3.0,
        },
        // Wider than a workgroup, several output tiles.
        DeformCase {
            cin: 9,
            cout: 17,
            h: 10,
            w: 37,
            spread: 2.0,
            step: 0.0,
            max_offset: 9.25,
        },
    ];
    for (i, c) in cases.iter().enumerate() {
        let seed = 100 + 10 * i as u64;
        let x = random(c.cin * c.h * c.w, seed);
        let wt = random(c.cout * c.cin * 9, seed + 1);
        let off: Vec<f32> = random(18 * c.h * c.w, seed + 2)
            .iter()
            .map(|v| {
                let o = v * c.spread;
                match c.step > 0.0 {
                    true => (o / c.step).round() * c.step,
                    false => o,
                }
            })
            .collect();
        let (cols, out) = gpu_deform(&x, c.cin, c.h, c.w, &off, &wt, c.max_offset);
        let want_cols = reference::deform_columns(&x, c.cin, c.h, c.w, &off, c.max_offset);
        let want = reference::deform_conv2d(&x, c.cin, c.h, c.w, &off, &wt, c.max_offset);
        let zero = want_cols.iter().filter(|v| **v == 0.0).count();
        let (dc, d) = (max_abs(&cols, &want_cols), rel_diff(&out, &want));
        eprintln!(
            "deform {}×{} {}→{} ±{}: {zero} of {} columns zero, columns {dc:.2e}, out {d:.2e}",
            c.w,
            c.h,
            c.cin,
            c.cout,
            c.spread,
            want_cols.len()
        );
        assert!(dc < 1e-6, "case {i}: columns {dc}");
        assert!(d < 1e-5, "case {i}: out {d}");
    }
    // The layer with its offset conv on an odd size, against the reference module.
    let (cin, cout, h, w) = (6, 7, 9, 5);
    let x = random(cin * h * w, 71);
    let ow: Vec<f32> = random(18 * cin * 9, 72).iter().map(|v| v * 0.8).collect();
    let ob = random(18, 73);
    let wt = random(cout * cin * 9, 74);
    let (want_off, want) = reference::deformable_conv2d(&x, cin, h, w, &ow, &ob, &wt);
    let (raw, out) = gpu_deformable_layer(&x, cin, h, w, &ow, &ob, &wt);
    let mo = h.max(w) as f32 / 4.0;
    let clamped: Vec<f32> = raw.iter().map(|v| v.clamp(-mo, mo)).collect();
    let hit = want_off.iter().filter(|v| v.abs() == mo).count();
    let (a, b) = (rel_diff(&clamped, &want_off), rel_diff(&out, &want));
    eprintln!("deformable layer {w}×{h}: {hit} offsets clamped, offsets {a:.2e}, out {b:.2e}");
    assert!(hit > 0);
    assert!(a < 1e-5 && b < 1e-5, "{a}, {b}");
}

// ---------------------------------------------------------------- DKD

/// What the GPU's DKD found: keypoints in the map's pixels (scale 1: (k + 0.5)/1 − 0.5),
/// in [−1, 1], and their scores.
#[derive(Debug)]
struct Found {
    keypoints: Vec<[f32; 2]>,
    normalized: Vec<[f32; 2]>,
    scores: Vec<f32>,
}

/// DKD (radius 2, threshold 0.2, `max_k`) on the GPU of `map` `[h][w]`, placed in a plane
/// of row stride `w + pad.0` at row `pad.1`, column `pad.0`, with `fill` around it.
fn gpu_dkd(map: &[f32], w: usize, h: usize, max_k: u32, pad: (usize, usize), fill: f32) -> Found {
    let g = gpu();
    let d = Detection {
        w: w as u32,
        h: h as u32,
        radius: 2,
        threshold: 0.2,
        max_k,
    };
    let stride = w + pad.0;
    let mut plane = vec![fill; stride * (h + 2 * pad.1)];
    for y in 0..h {
        let at = (y + pad.1) * stride + pad.0;
        plane[at..at + w].copy_from_slice(&map[y * w..(y + 1) * w]);
    }
    let layout = MapLayout {
        stride: stride as u32,
        offset: (pad.1 * stride + pad.0) as u32,
    };
    let dkd = Dkd::new(&g).unwrap();
    let b = DkdBuffers::new(&g, &d).unwrap();
    let score = g.upload("score", &plane).unwrap();
    run(&g, |rec| {
        dkd.record(rec, &d, &score, layout, &b, [1.0, 1.0])
    });
    let state: Vec<u32> = g.read(&b.state, 0, 8).unwrap();
    let n = state[STATE_COUNT] as usize;
    assert!(
        n <= d.keypoint_capacity() as usize,
        "{n} keypoints, {} slots",
        d.keypoint_capacity()
    );
    let pairs = |v: Vec<f32>| v.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>();
    Found {
        keypoints: pairs(g.read(&b.keypoints, 0, 2 * n).unwrap()),
        normalized: pairs(g.read(&b.normalized, 0, 2 * n).unwrap()),
        scores: g.read(&b.scores, 0, n).unwrap(),
    }
}

/// Keypoint positions within this many pixels (f32 soft-argmax against f64 or torch's f32:
/// a wrong window, pixel or weight is off by 1e-2 or more).
const KPT_TOL: f32 = 1e-4;
/// Scores within this.
const SCORE_TOL: f32 = 1e-5;

/// `got` against `want` (keypoints in map pixels, [−1, 1], scores), in order.
fn check_found(got: &Found, kpts: &[[f32; 2]], norm: &[[f32; 2]], scores: &[f32], what: &str) {
    assert_eq!(got.keypoints.len(), kpts.len(), "{what}: keypoint count");
    let mut worst = [0f32; 3];
    for i in 0..kpts.len() {
        let dk = (got.keypoints[i][0] - kpts[i][0])
            .abs()
            .max((got.keypoints[i][1] - kpts[i][1]).abs());
        let dn = (got.normalized[i][0] - norm[i][0])
            .abs()
            .max((got.normalized[i][1] - norm[i][1]).abs());
        let ds = (got.scores[i] - scores[i]).abs();
        assert!(
            dk < KPT_TOL && dn < KPT_TOL && ds < SCORE_TOL,
            "{what}: keypoint {i}: {:?} {:?} {} vs {:?} {:?} {}",
            got.keypoints[i],
            got.normalized[i],
            got.scores[i],
            kpts[i],
            norm[i],
            scores[i]
        );
        worst = [worst[0].max(dk), worst[1].max(dn), worst[2].max(ds)];
    }
    eprintln!(
        "{what}: {} keypoints, worst px {:.1e}, norm {:.1e}, score {:.1e}",
        kpts.len(),
        worst[0],
        worst[1],
        worst[2]
    );
}

fn pairs(v: &[f32]) -> Vec<[f32; 2]> {
    v.chunks(2).map(|c| [c[0], c[1]]).collect()
}

/// The CPU reference's output as `check_found` takes it.
fn cpu_found(r: &reference::DkdOutput) -> (Vec<[f32; 2]>, Vec<[f32; 2]>, Vec<f32>) {
    (
        r.keypoints
            .iter()
            .map(|k| [k[0] as f32, k[1] as f32])
            .collect(),
        r.kpts_norm.clone(),
        r.kptscores.clone(),
    )
}

#[test]
fn dkd_matches_the_official_detection() {
    let f = ops();
    for case in ["plateau", "few", "below", "cut", "edge", "empty"] {
        let p = format!("dkd.{case}");
        let t = f.f32(&format!("{p}.scores")).unwrap();
        let (h, w) = (t.shape[0], t.shape[1]);
        let map = t.data;
        let n_limit = f.i32(&format!("{p}.n_limit")).unwrap().1[0] as usize;
        let kpts = pairs(&f32s(&format!("{p}.keypoints")));
        let norm = pairs(&f32s(&format!("{p}.kpts_norm")));
        let scores = f32s(&format!("{p}.kptscores"));
        // The reference against the official DKD.
        let cpu = reference::dkd(&map, h, w, 2, 0.2, n_limit);
        let (ck, cn, cs) = cpu_found(&cpu);
        let as_found = Found {
            keypoints: ck,
            normalized: cn,
            scores: cs,
        };
        check_found(&as_found, &kpts, &norm, &scores, &format!("{case} (cpu)"));
        // The GPU on the bare map, and inside a padded plane of high scores (never read: the
        // windows pad with zeros).
        let got = gpu_dkd(&map, w, h, n_limit as u32, (0, 0), 0.0);
        check_found(&got, &kpts, &norm, &scores, case);
        let got = gpu_dkd(&map, w, h, n_limit as u32, (5, 3), 0.99);
        check_found(
            &got,
            &kpts,
            &norm,
            &scores,
            &format!("{case} (padded plane)"),
        );
    }
}

/// A map of `w × h` of the given kind.
fn map_of(kind: &str, w: usize, h: usize, seed: u64) -> Vec<f32> {
    let u: Vec<f32> = random(w * h, seed)
        .iter()
        .map(|v| (v + 1.0) / 2.0)
        .collect();
    match kind {
        // Uniform in [0, 1): many candidates.
        "uniform" => u,
        // Four levels: plateaus, ties inside the windows and at the cut.
        "levels" => u
            .iter()
            .map(|v| [0.1, 0.25, 0.5, 0.75][(v * 4.0) as usize % 4])
            .collect(),
        // Everything below the threshold: the mean fallback.
        "below" => u.iter().map(|v| v * 0.19).collect(),
        // One constant: every inner pixel is a maximum, every one ties.
        "flat" => vec![0.5; w * h],
        "zero" => vec![0.0; w * h],
        // A low background with a few peaks.
        "few" => {
            let mut m: Vec<f32> = u.iter().map(|v| v * 0.1).collect();
            for (i, at) in [(0.9, w * h / 2 + w / 2), (0.3, 2 * w + 2), (0.5, w * h - 1)] {
                m[at] = i;
            }
            m
        }
        _ => unreachable!(),
    }
}

#[test]
fn dkd_matches_reference_on_awkward_maps() {
    let sizes = [(5, 5), (7, 5), (5, 8), (13, 6), (70, 9), (131, 37), (6, 90)];
    let kinds = ["uniform", "levels", "below", "flat", "zero", "few"];
    let mut seen = [0usize; 4]; // (cut, fallback, empty, ties at the cut)
    for (si, &(w, h)) in sizes.iter().enumerate() {
        for (ki, kind) in kinds.iter().enumerate() {
            let map = map_of(kind, w, h, 1000 + 10 * si as u64 + ki as u64);
            let all = reference::dkd(&map, h, w, 2, 0.2, usize::MAX);
            let n = all.indices.len();
            // Every candidate, about half (the sort), one, and past what there is.
            for limit in [20_000, n.div_ceil(2).max(1), 1, n + 1] {
                let want = reference::dkd(&map, h, w, 2, 0.2, limit);
                if n > limit {
                    seen[0] += 1;
                    let cut = map[want.indices[limit - 1]];
                    seen[3] += all
                        .indices
                        .iter()
                        .filter(|&&i| map[i] == cut)
                        .count()
                        .saturating_sub(want.indices.iter().filter(|&&i| map[i] == cut).count())
                        .min(1);
                }
                seen[1] += (want.threshold != 0.2 && n > 0) as usize;
                seen[2] += (n == 0) as usize;
                let got = gpu_dkd(&map, w, h, limit as u32, (0, 0), 0.0);
                let (k, nn, s) = cpu_found(&want);
                check_found(&got, &k, &nn, &s, &format!("{kind} {w}×{h} limit {limit}"));
            }
        }
    }
    eprintln!(
        "cuts {}, mean fallbacks {}, empty {}, ties at the cut {}",
        seen[0], seen[1], seen[2], seen[3]
    );
    assert!(seen.iter().all(|&s| s > 0), "{seen:?}");
}

// ---------------------------------------------------------------- SDDH

/// SDDH on the GPU: descriptors `[n][C]` and offsets `[n][M][2]` of `kpts_norm` on the
/// normalised map `x` `[c][h][w]` (given whole as level 1), with `cap` slots (≥ n) and the
/// descriptor rows past n checked untouched.
fn gpu_sddh(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    kpts_norm: &[[f32; 2]],
    wts: &SddhWeights,
    cap: usize,
) -> (Vec<f32>, Vec<f32>) {
    let g = gpu();
    let m = wts.offset0.cout / 2;
    let n = kpts_norm.len();
    let cap = cap.max(n).max(1);
    let sddh = Sddh::new(&g, wts, m as u32).unwrap();
    // SDDH reads its levels [h][w][c].
    let px = w * h;
    let hwc: Vec<f32> = (0..c * px).map(|i| x[(i % c) * px + i / c]).collect();
    let x1 = g.upload("x1", &hwc).unwrap();
    let packed = g.storage("levels", 16).unwrap();
    let mut state = [0u32; 8];
    state[STATE_COUNT] = n as u32;
    let sb = g.upload("state", &state).unwrap();
    let mut kn: Vec<f32> = kpts_norm.iter().flatten().copied().collect();
    kn.resize(2 * cap, 0.0);
    let nb = g.upload("kpts_norm", &kn).unwrap();
    const SENTINEL: f32 = 7.0;
    let db = g.upload("desc", &vec![SENTINEL; cap * c]).unwrap();
    let bufs = sddh.buffers(&g, cap as u32).unwrap();
    let size = Size {
        w: w as u32,
        h: h as u32,
    };
    let f = FeatureLevels {
        x1: &x1,
        packed: &packed,
        levels: [Level::default(); 3],
        padded: size,
        pad: (0, 0),
        image: size,
        quarter: c as u32,
    };
    let kp = Keypoints {
        state: &sb,
        normalized: &nb,
        cap: cap as u32,
        descriptors: &db,
    };
    run(&g, |rec| sddh.record(rec, &f, &kp, &bufs));
    let all: Vec<f32> = g.read(&db, 0, cap * c).unwrap();
    assert!(
        all[n * c..].iter().all(|v| *v == SENTINEL),
        "descriptors written past the count"
    );
    let raw: Vec<f32> = g.read(bufs.offsets(), 0, n * 2 * m).unwrap();
    // [n][2M] (x block, y block) → [n][M][2].
    let mut offsets = Vec::with_capacity(n * 2 * m);
    for k in 0..n {
        for s in 0..m {
            offsets.push(raw[k * 2 * m + s]);
            offsets.push(raw[k * 2 * m + m + s]);
        }
    }
    (all[..n * c].to_vec(), offsets)
}

/// Descriptor components within this (unit vectors; f32 against f64 or torch's f32).
const DESC_TOL: f32 = 1e-5;
/// Offsets (pixels, up to max(h, w)/4) within this.
const OFFSET_TOL: f32 = 1e-4;

fn n16_sddh() -> &'static SddhWeights {
    static W: OnceLock<SddhWeights> = OnceLock::new();
    W.get_or_init(|| {
        AlikedWeights::from_file(
            AlikedModel::N16,
            common::weights_path(AlikedModel::N16.weights()),
        )
        .unwrap()
        .sddh
    })
}

#[test]
fn sddh_matches_the_official_head() {
    let f = ops();
    let t = f.f32("sddh.feature_map").unwrap();
    let (c, h, w) = (t.shape[0], t.shape[1], t.shape[2]);
    let x = t.data;
    let kn = pairs(&f32s("sddh.kpts_norm"));
    let want = f32s("sddh.descriptors");
    let want_off = f32s("sddh.offsets");
    let wts = n16_sddh();
    let cpu = reference::sddh(&x, c, h, w, &kn, wts);
    let (a, b) = (
        max_abs(&cpu.descriptors, &want),
        max_abs(&cpu.offsets, &want_off),
    );
    eprintln!("sddh: cpu vs official: descriptors {a:.2e}, offsets {b:.2e}");
    assert!(a < DESC_TOL && b < OFFSET_TOL, "cpu: {a}, {b}");
    let (desc, off) = gpu_sddh(&x, c, h, w, &kn, wts, kn.len() + 3);
    let (a, b) = (max_abs(&desc, &want), max_abs(&off, &want_off));
    eprintln!("sddh: gpu vs official: descriptors {a:.2e}, offsets {b:.2e}");
    assert!(a < DESC_TOL && b < OFFSET_TOL, "gpu: {a}, {b}");
}

#[test]
fn get_patches_matches_the_official() {
    let t = ops().f32("patches.input").unwrap();
    let (c, h, w) = (t.shape[0], t.shape[1], t.shape[2]);
    let corners: Vec<[i64; 2]> = ops()
        .i32("patches.corners")
        .unwrap()
        .1
        .chunks(2)
        .map(|p| [p[0] as i64, p[1] as i64])
        .collect();
    let got = reference::get_patches(&t.data, c, h, w, &corners, 3);
    assert_eq!(got, f32s("patches.out"));
}

/// Random SDDH weights of C = `c`, M = `m` (K = 3), scaled so that some offsets reach the
/// clamp and some do not.
fn random_sddh(c: usize, m: usize, seed: u64) -> SddhWeights {
    let scaled = |n: usize, s: u64, k: f32| random(n, seed + s).iter().map(|v| v * k).collect();
    SddhWeights {
        offset0: ConvWeights {
            cout: 2 * m,
            cin: c,
            taps: 9,
            weight: scaled(2 * m * c * 9, 1, 0.4),
            bias: scaled(2 * m, 2, 0.5),
        },
        offset1: ConvWeights {
            cout: 2 * m,
            cin: 2 * m,
            taps: 1,
            weight: scaled(4 * m * m, 3, 0.6),
            bias: scaled(2 * m, 4, 1.0),
        },
        sf: ConvWeights {
            cout: c,
            cin: c,
            taps: 1,
            weight: scaled(c * c, 5, 0.3),
            bias: vec![0.0; c],
        },
        // agg_weights is torch.rand at initialisation: [0, 1).
        agg: random(m * c * c, seed + 6)
            .iter()
            .map(|v| (v + 1.0) / 2.0)
            .collect(),
    }
}

/// Keypoints on a `w × h` map: the four corners, the centre, exact pixels (the patch
/// corner's truncation), next to the borders (the patch clamp), random.
fn awkward_keypoints(w: usize, h: usize, seed: u64) -> Vec<[f32; 2]> {
    let to_norm = |x: f32, y: f32| {
        [
            x / (w - 1) as f32 * 2.0 - 1.0,
            y / (h - 1) as f32 * 2.0 - 1.0,
        ]
    };
    let mut k = vec![
        [-1.0, -1.0],
        [1.0, 1.0],
        [1.0, -1.0],
        [-1.0, 1.0],
        [0.0, 0.0],
    ];
    let (wf, hf) = ((w - 1) as f32, (h - 1) as f32);
    for (x, y) in [
        (1.0, 1.0),
        (wf - 1.0, hf),
        (wf, 2.0),
        (2.0, hf - 1.0),
        (0.5, hf - 0.5),
        (wf - 0.01, 0.01),
    ] {
        k.push(to_norm(x, y));
    }
    let r = random(2 * 9, seed);
    k.extend(r.chunks(2).map(|p| [p[0], p[1]]));
    k
}

#[test]
fn sddh_matches_reference_on_awkward_maps() {
    // (C, M, w, h): t16's and n32's shapes, odd sizes down to the 4-pixel minimum of the
    // 3×3 patch (get_patches' clamp needs size − 1 − K ≥ 0).
    let mut total_clamped = 0;
    let cases = [
        (64, 16, 7, 5),
        (128, 32, 13, 4),
        (64, 16, 4, 9),
        (128, 16, 23, 17),
        (128, 32, 31, 6),
    ];
    for (i, &(c, m, w, h)) in cases.iter().enumerate() {
        let seed = 500 + 10 * i as u64;
        let x = reference::normalize_channels(&random(c * h * w, seed), c, h, w);
        let wts = random_sddh(c, m, seed + 1);
        let kn = awkward_keypoints(w, h, seed + 9);
        let want = reference::sddh(&x, c, h, w, &kn, &wts);
        let mo = h.max(w) as f32 / 4.0;
        let clamped = want.offsets.iter().filter(|v| v.abs() == mo).count();
        let (desc, off) = gpu_sddh(&x, c, h, w, &kn, &wts, kn.len() + 2);
        let (a, b) = (
            max_abs(&desc, &want.descriptors),
            max_abs(&off, &want.offsets),
        );
        eprintln!(
            "sddh C {c} M {m} {w}×{h}: {} keypoints, {clamped} of {} offsets clamped, descriptors {a:.2e}, offsets {b:.2e}",
            kn.len(),
            want.offsets.len()
        );
        assert!(clamped < want.offsets.len(), "case {i}: all clamped");
        total_clamped += clamped;
        assert!(a < DESC_TOL && b < OFFSET_TOL, "case {i}: {a}, {b}");
    }
    assert!(total_clamped > 0);
    // No keypoints: nothing written.
    let (c, m, w, h) = (64, 16, 6, 6);
    let x = reference::normalize_channels(&random(c * h * w, 1), c, h, w);
    let (desc, _) = gpu_sddh(&x, c, h, w, &[], &random_sddh(c, m, 2), 4);
    assert!(desc.is_empty());
}

/// Past one chunk of keypoints: n32's shape takes 4095 keypoints per chunk (transform's
/// grid), so 4102 keypoints take two; the reference is checked on both sides of the seam.
#[test]
fn sddh_chunks_agree_with_reference() {
    let (c, m, w, h) = (128, 32, 21, 14);
    let x = reference::normalize_channels(&random(c * h * w, 61), c, h, w);
    let wts = random_sddh(c, m, 62);
    let kn: Vec<[f32; 2]> = random(2 * 4102, 63)
        .chunks(2)
        .map(|p| [p[0], p[1]])
        .collect();
    let (desc, off) = gpu_sddh(&x, c, h, w, &kn, &wts, kn.len() + 5);
    let mut worst = [0f32; 2];
    for i in (0..6).chain(4088..4102) {
        let want = reference::sddh(&x, c, h, w, &kn[i..i + 1], &wts);
        let a = max_abs(&desc[i * c..(i + 1) * c], &want.descriptors);
        let b = max_abs(&off[i * 2 * m..(i + 1) * 2 * m], &want.offsets);
        assert!(a < DESC_TOL && b < OFFSET_TOL, "keypoint {i}: {a}, {b}");
        worst = [worst[0].max(a), worst[1].max(b)];
    }
    eprintln!(
        "sddh, 4102 keypoints: descriptors {:.2e}, offsets {:.2e}",
        worst[0], worst[1]
    );
}

// ---------------------------------------------------------------- the extractor

fn n16() -> &'static Aliked {
    static N16: OnceLock<Aliked> = OnceLock::new();
    N16.get_or_init(|| {
        Aliked::from_file(
            &gpu(),
            AlikedModel::N16,
            common::weights_path(AlikedModel::N16.weights()),
        )
        .unwrap()
    })
}

#[test]
fn bad_input_is_an_error() {
    let a: &dyn Extractor = n16();
    let o = ExtractOptions::default();
    let invalid = |r: lightglue_wgpu::Result<ImageFeatures>| match r {
        Err(Error::InvalidInput(m)) => m,
        other => panic!("expected InvalidInput, got {other:?}"),
    };
    invalid(a.extract_rgb8(&[], 0, 0, &o));
    invalid(a.extract_rgb8(&[], 0, 20, &o));
    invalid(a.extract_rgb8(&[0; 30], 4, 3, &o));
    invalid(a.extract_rgb8(&vec![0; 20 * 20 * 3 - 1], 20, 20, &o));
    invalid(a.extract_rgb8(&vec![0; 20 * 20 * 3 + 3], 20, 20, &o));
    // 15 pixels tall after resizing (1024 × 15).
    let m = invalid(a.extract_rgb8(&vec![0; 2048 * 30 * 3], 2048, 30, &o));
    assert!(m.contains("16×16"), "{m}");
    let no_resize = ExtractOptions { resize: None, ..o };
    invalid(a.extract_rgb8(&vec![0; 20 * 15 * 3], 20, 15, &no_resize));
    invalid(a.extract_rgb8(
        &vec![0; 20 * 20 * 3],
        20,
        20,
        &ExtractOptions {
            resize: Some(0),
            ..o
        },
    ));
    for th in [0.0, -0.2, f32::NAN, f32::NEG_INFINITY] {
        let m = invalid(a.extract_rgb8(
            &vec![0; 20 * 20 * 3],
            20,
            20,
            &ExtractOptions {
                detection_threshold: Some(th),
                ..no_resize
            },
        ));
        assert!(m.contains("detection_threshold"), "{th}: {m}");
    }
    // Far past what one buffer binds: refused before anything runs, and the extractor still
    // works afterwards.
    let huge = a.extract_rgb8(
        &vec![128; 64 * 48 * 3],
        64,
        48,
        &ExtractOptions {
            resize: Some(12_000),
            ..o
        },
    );
    match huge {
        Err(Error::TooLarge(m)) => eprintln!("huge: {m}"),
        other => panic!("expected TooLarge, got {other:?}"),
    }
    // The smallest image there is, a flat one (no keypoints above the threshold: the mean
    // fallback), and no keypoints at all asked for.
    let img: Vec<u8> = (0..16 * 16 * 3).map(|i| (i * 37 % 251) as u8).collect();
    let small = a.extract_rgb8(&img, 16, 16, &no_resize).unwrap();
    assert_eq!(small.image_size, [16, 16]);
    assert_eq!(small.descriptors.len(), small.len() * 128);
    let flat = a
        .extract_rgb8(&vec![128; 16 * 16 * 3], 16, 16, &no_resize)
        .unwrap();
    assert_eq!(flat.descriptors.len(), flat.len() * 128);
    for d in flat.descriptors.chunks(128) {
        let n: f32 = d.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4, "descriptor norm² {n}");
    }
    let none = a
        .extract_rgb8(
            &img,
            16,
            16,
            &ExtractOptions {
                max_keypoints: Some(0),
                ..no_resize
            },
        )
        .unwrap();
    assert_eq!(none.len(), 0, "max_keypoints 0");
    eprintln!("16×16: {} keypoints, flat: {}", small.len(), flat.len());
}
