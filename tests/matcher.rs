//! The matcher against the official PyTorch LightGlue (fixtures from tools/reference.py).

mod common;

use common::{fixture, gpu, max_abs_diff, Pair};
use lightglue_wgpu::{
    KernelChoice, Matcher, MatcherConfig, Matches, Precision, TensorFile, Weights,
};

fn load_pair(f: &TensorFile) -> Pair {
    Pair::load(f)
}

fn weights_for(f: &TensorFile) -> Weights {
    match f.metadata("features") {
        Some("aliked") => common::aliked_lightglue(),
        _ => common::disk_lightglue(),
    }
}

fn ints(f: &TensorFile, name: &str) -> Vec<i32> {
    f.i32(name).unwrap().1
}

/// Per-layer parity with adaptivity off. Tolerances: f32 throughout; the states grow to
/// |x| ~ 10 and pass through 9 layers of 512-wide dot products, so different summation
/// orders give ~1e-4 absolute by the last layer. A swapped softmax axis, a missing scale or a
/// shifted rotary pair changes layer-0 states by > 0.1.
/// The tiled (gpu) kernels never form the log-assignment; their matches are checked instead.
fn check_layers(name: &str) {
    for kernels in KERNELS {
        check_layers_with(name, kernels);
    }
}

fn check_layers_with(name: &str, kernels: KernelChoice) {
    let g = gpu();
    let f = fixture(name);
    let pair = load_pair(&f);
    let w = weights_for(&f);
    let cfg = MatcherConfig::full().with_kernels(kernels);
    let matcher = Matcher::new(&g, &w, cfg).unwrap();
    let name = &format!("{name} [{} kernels]", kernels.name());
    let layered = kernels == KernelChoice::PerPoint;
    let (m, trace) = matcher
        .match_traced(&pair.features(0), &pair.features(1), layered)
        .unwrap();
    // Pairs of more than a few dozen points keep the per-layer records of their first points
    // only (tools/slim.py): compare those.
    let head = |got: &[f32], want: &[f32]| -> Vec<f32> {
        assert!(want.len() <= got.len() && got.len().is_multiple_of(want.len().max(1)));
        got[..want.len()].to_vec()
    };
    for i in 0..2 {
        let want = f.f32(&format!("full.input{i}")).unwrap().data;
        let (e, at) = max_abs_diff(&head(&trace.input[i], &want), &want);
        assert!(e < 2e-5, "{name}: input_proj image {i}: {e} at {at}");
        // Official encoding [2, n, 64]: cos then sin, each frequency repeated for its pair.
        let enc = f.f32(&format!("full.enc{i}")).unwrap();
        let n = enc.shape[1];
        let mut ours_as_official = vec![0f32; 2 * n * 64];
        for p in 0..n {
            for j in 0..32 {
                for c in 0..2 {
                    let v = trace.encoding[i][(p * 32 + j) * 2 + c];
                    ours_as_official[(c * n + p) * 64 + 2 * j] = v;
                    ours_as_official[(c * n + p) * 64 + 2 * j + 1] = v;
                }
            }
        }
        let (e, at) = max_abs_diff(&ours_as_official, &enc.data);
        assert!(
            e < 2e-6,
            "{name}: positional encoding image {i}: {e} at {at}"
        );
    }
    let mut worst = Vec::new();
    for (l, lt) in trace.layers.iter().enumerate() {
        let mut layer_worst = 0f32;
        for i in 0..2 {
            let want = f.f32(&format!("full.layer{l}.desc{i}")).unwrap().data;
            let (e, at) = max_abs_diff(&head(&lt.states[i], &want), &want);
            let tol = 1e-4 * (1 + l) as f32;
            assert!(
                e < tol,
                "{name}: layer {l} image {i} states: max abs error {e} at {at} (tol {tol})"
            );
            layer_worst = layer_worst.max(e);
            let want = f.f32(&format!("full.layer{l}.match{i}")).unwrap().data;
            if l + 1 < trace.layers.len() {
                // σ(w·x + b): the state error above, through |w| and σ' <= 1/4.
                let tol = 1e-5 * (1 + l) as f32;
                let (e, at) = max_abs_diff(&head(&lt.matchability[i], &want), &want);
                assert!(
                    e < tol,
                    "{name}: layer {l} image {i} matchability: {e} at {at}"
                );
                let want = f.f32(&format!("full.layer{l}.conf{i}")).unwrap().data;
                let (e, at) = max_abs_diff(&head(&lt.confidence[i], &want), &want);
                assert!(
                    e < tol,
                    "{name}: layer {l} image {i} confidence: {e} at {at}"
                );
            }
        }
        worst.push(layer_worst);
    }
    eprintln!("{name}: per-layer max abs state error {worst:?}");
    if !layered {
        check_matches(name, &f, "full", &m);
        return;
    }
    let want = f.f32("full.scores").unwrap().data;
    let got = trace.log_assignment.as_ref().unwrap();
    // Compare where the official probability is not vanishing (log P > -20); far in the tail
    // both sides are dominated by rounding of the log-sum-exp.
    let mut e = 0f32;
    for (a, b) in got.iter().zip(&want) {
        if *b > -20.0 {
            e = e.max((a - b).abs());
        }
    }
    assert!(e < 2e-3, "{name}: log-assignment max abs error {e}");
    eprintln!("{name}: log-assignment max abs error {e:.2e}");
    check_matches(name, &f, "full", &m);
}

fn check_matches(name: &str, f: &TensorFile, run: &str, m: &Matches) {
    let matched = ints(f, &format!("{run}.matches0"))
        .iter()
        .filter(|&&v| v >= 0)
        .count();
    eprintln!(
        "{name} {run}: {matched} official matches, {} ours",
        m.matches.len()
    );
    let sides = [
        (&m.matches0, &m.scores0, "0"),
        (&m.matches1, &m.scores1, "1"),
    ];
    for (ours, scores, i) in sides {
        let want = ints(f, &format!("{run}.matches{i}"));
        let s = f.f32(&format!("{run}.mscores{i}")).unwrap().data;
        let differ: Vec<usize> = (0..want.len()).filter(|&k| ours[k] != want[k]).collect();
        eprintln!("  image {i}: {} points differ", differ.len());
        // Differences are only allowed at a score within 1e-4 of the threshold (a tie).
        for &k in &differ {
            assert!(
                (s[k] - 0.1).abs() < 1e-4 || (scores[k] - 0.1).abs() < 1e-4,
                "{name} {run}: image {i} point {k}: ours {} (score {}), official {} (score {})",
                ours[k],
                scores[k],
                want[k],
                s[k]
            );
        }
        let (e, at) = max_abs_diff(scores, &s);
        assert!(
            e < 1e-3,
            "{name} {run}: mscores{i} max abs error {e} at {at}"
        );
    }
}

#[test]
fn tiny_per_layer() {
    check_layers("disk_synth_tiny_32");
}

#[test]
fn easy_per_layer() {
    check_layers("disk_synth_easy_256");
}

#[test]
fn hard_per_layer() {
    check_layers("disk_synth_hard_256");
}

/// Every variant of the kernels runs every parity check.
const KERNELS: [KernelChoice; 2] = [KernelChoice::PerPoint, KernelChoice::Tiled];

fn check_full(name: &str) {
    for kernels in KERNELS {
        check_full_with(name, MatcherConfig::full().with_kernels(kernels))
    }
}

/// The fixture and our matches of its pair with `cfg`.
fn run(name: &str, cfg: MatcherConfig) -> (TensorFile, Matches) {
    let f = fixture(name);
    let pair = load_pair(&f);
    let matcher = Matcher::new(&gpu(), &weights_for(&f), cfg).unwrap();
    let t = std::time::Instant::now();
    let (m, stats) = matcher
        .match_profiled(&pair.features(0), &pair.features(1), false)
        .unwrap();
    // The gpu kernels record each layer before the counts of the one before come back: every
    // layer after the first, and one more that an exit discards.
    let early = m.stop_layer < matcher.config().n_layers;
    let (ahead, discarded) = match matcher.kernels() {
        KernelChoice::Tiled if matcher.config().early_exit() || matcher.config().pruning() => {
            let discarded = early as u32;
            ((m.stop_layer as u32 - 1) + discarded, discarded)
        }
        _ => (0, 0),
    };
    assert_eq!(
        (stats.speculative_layers, stats.discarded_layers),
        (ahead, discarded),
        "{name}: layers recorded ahead of the counts, and discarded"
    );
    eprintln!(
        "{name} [{} kernels]: {:.2} s, stop {}",
        matcher.kernels().name(),
        t.elapsed().as_secs_f64(),
        m.stop_layer
    );
    (f, m)
}

fn check_full_with(name: &str, cfg: MatcherConfig) {
    let (f, m) = run(name, cfg);
    assert_eq!(m.stop_layer, 9, "{name}: a full run uses every layer");
    assert!(
        m.prune0.iter().chain(&m.prune1).all(|&p| p == 9),
        "{name}: without pruning, prune = n_layers"
    );
    check_matches(name, &f, "full", &m);
}

fn check_adaptive(name: &str) {
    for kernels in KERNELS {
        check_adaptive_with(name, MatcherConfig::default().with_kernels(kernels))
    }
}

fn check_adaptive_with(name: &str, cfg: MatcherConfig) {
    let (f, m) = run(name, cfg);
    assert_eq!(
        m.stop_layer as i32,
        ints(&f, "adaptive.stop")[0],
        "{name}: stop layer"
    );
    let p0: Vec<u32> = ints(&f, "adaptive.prune0")
        .iter()
        .map(|&v| v as u32)
        .collect();
    let p1: Vec<u32> = ints(&f, "adaptive.prune1")
        .iter()
        .map(|&v| v as u32)
        .collect();
    let d0 = (0..p0.len()).filter(|&i| p0[i] != m.prune0[i]).count();
    let d1 = (0..p1.len()).filter(|&i| p1[i] != m.prune1[i]).count();
    assert!(
        d0 == 0 && d1 == 0,
        "{name}: prune0 differs at {d0} points, prune1 at {d1}"
    );
    check_matches(name, &f, "adaptive", &m);
}

#[test]
fn synthetic_pairs_full_and_adaptive() {
    for name in [
        "disk_synth_tiny_32",
        "disk_synth_easy_256",
        "disk_synth_hard_256",
        "disk_synth_medium_512",
    ] {
        check_full(name);
        check_adaptive(name);
    }
}

#[test]
fn real_pair_easy_1024() {
    check_full("disk_dsc_1024");
    check_adaptive("disk_dsc_1024");
}

#[test]
fn real_pair_difficult_2048() {
    // Both variants adaptive (stop layer, pruning, matches); full depth with the cpu kernels
    // only. The gpu kernels run full depth on the smaller fixtures and at 4096 points against
    // the cpu kernels (tests/tiled.rs): here they would add minutes to CI on lavapipe, where
    // they are about twice as slow as the cpu kernels.
    check_full_with(
        "disk_sacre_2048",
        MatcherConfig::full().with_kernels(KernelChoice::PerPoint),
    );
    check_adaptive("disk_sacre_2048");
}

#[test]
fn aliked_weights_1024() {
    // ALIKED changes the inputs (128-d descriptors, 4 positional dimensions), not the
    // layers: the gpu kernels' full depth is checked on the DISK fixtures.
    check_full_with(
        "aliked_sacre_1024",
        MatcherConfig::full().with_kernels(KernelChoice::PerPoint),
    );
    check_adaptive("aliked_sacre_1024");
}

/// The similarity in many chunks of image-0 rows (as 8192-point inputs run): the online
/// column softmax of cross-attention and the recomputed assignment scores must give the same
/// result as one chunk. 5 rows per cross-attention chunk, 20 per assignment chunk, with a
/// ragged last chunk.
#[test]
fn chunked_similarity_matches_official() {
    let chunk = 16 * 256 * 5 + 12;
    for name in ["disk_synth_easy_256", "disk_synth_hard_256"] {
        check_full_with(
            name,
            MatcherConfig::full().with_similarity_chunk_bytes(chunk),
        );
        check_adaptive_with(
            name,
            MatcherConfig::default().with_similarity_chunk_bytes(chunk),
        );
    }
}

/// Pruning every point of an image stops the forward after that pruning, as the official
/// code does, with no matches and each point's prune counter counting it; the gpu kernels,
/// which record the next layer before they know that nothing is left, give the same.
#[test]
fn pruning_everything_stops() {
    let f = fixture("disk_synth_tiny_32");
    let pair = load_pair(&f);
    let mut cfg = MatcherConfig::default();
    cfg.depth_confidence = -1.0;
    // σ(matchability) > 1 − 1e-9 = 1 in f32: nothing is kept.
    cfg.width_confidence = 1e-9;
    let mut outputs = Vec::new();
    for kernels in KERNELS {
        let matcher =
            Matcher::new(&gpu(), &weights_for(&f), cfg.clone().with_kernels(kernels)).unwrap();
        let (m, stats) = matcher
            .match_profiled(&pair.features(0), &pair.features(1), false)
            .unwrap();
        assert_eq!(m.stop_layer, 2, "{kernels:?}: pruned after layer 0");
        assert!(m.matches.is_empty() && m.matches0.iter().all(|&v| v == -1));
        assert!(m.prune0.iter().chain(&m.prune1).all(|&p| p == 1));
        let ahead = (matcher.kernels() == KernelChoice::Tiled) as u32;
        assert_eq!(
            (stats.speculative_layers, stats.discarded_layers),
            (ahead, 0)
        );
        outputs.push(m);
    }
    assert_eq!(outputs[0], outputs[1]);
}

/// How our matches of a fixture's pair agree with the official f32 ones.
struct Agreement {
    official: usize,
    ours: usize,
    /// Points of both images whose match (or none) is the official one, as a fraction.
    identical: f64,
    /// Of the official matches (i, j), the fraction we also have, and of ours, the fraction
    /// the official run has.
    recall: f64,
    precision: f64,
    /// Mean and max |score - official score| over both images' points.
    score_diff: (f64, f32),
    /// Stop layer ours vs official (adaptive runs), and the points whose prune layer differs.
    stop: (usize, i32),
    prune_differ: usize,
}

fn agreement(f: &TensorFile, run: &str, m: &Matches) -> Agreement {
    let want0 = ints(f, &format!("{run}.matches0"));
    let pairs = |m0: &[i32]| -> std::collections::BTreeSet<(usize, i32)> {
        m0.iter()
            .enumerate()
            .filter(|(_, &j)| j >= 0)
            .map(|(i, &j)| (i, j))
            .collect()
    };
    let (official, ours) = (pairs(&want0), pairs(&m.matches0));
    let both = official.intersection(&ours).count();
    let mut same = 0;
    let mut points = 0;
    let (mut sum, mut max) = (0f64, 0f32);
    for (i, (got, scores)) in [(&m.matches0, &m.scores0), (&m.matches1, &m.scores1)]
        .into_iter()
        .enumerate()
    {
        let want = ints(f, &format!("{run}.matches{i}"));
        let ws = f.f32(&format!("{run}.mscores{i}")).unwrap().data;
        same += (0..want.len()).filter(|&k| got[k] == want[k]).count();
        points += want.len();
        for (a, b) in scores.iter().zip(&ws) {
            sum += (a - b).abs() as f64;
            max = max.max((a - b).abs());
        }
    }
    let (stop, prune_differ) = if run == "adaptive" {
        let p: Vec<i32> = [ints(f, "adaptive.prune0"), ints(f, "adaptive.prune1")].concat();
        let ours = m.prune0.iter().chain(&m.prune1);
        let differ = ours.zip(&p).filter(|(a, b)| **a as i32 != **b).count();
        (ints(f, "adaptive.stop")[0], differ)
    } else {
        (9, 0)
    };
    let ratio = |a: usize, b: usize| if b == 0 { 1.0 } else { a as f64 / b as f64 };
    Agreement {
        official: official.len(),
        ours: ours.len(),
        identical: ratio(same, points),
        recall: ratio(both, official.len()),
        precision: ratio(both, ours.len()),
        score_diff: (sum / points.max(1) as f64, max),
        stop: (m.stop_layer, stop),
        prune_differ,
    }
}

fn f16_config(adaptive: bool) -> MatcherConfig {
    let cfg = if adaptive {
        MatcherConfig::default()
    } else {
        MatcherConfig::full()
    };
    cfg.with_kernels(KernelChoice::Tiled)
        .with_precision(Precision::F16)
}

/// f16 storage is not the parity setting: its matches are held to agreement with the
/// official f32 ones, not equality. Over the small fixtures it keeps ≥ 95 % of the official
/// matches and ≥ 95 % of its matches are official (measured: 98-100 %, docs/BENCHMARKS.md);
/// a misread half or a wrong f16 row stride leaves almost none.
#[test]
fn f16_agrees_with_official_on_small_fixtures() {
    assert!(
        gpu().features().contains(wgpu::Features::SHADER_F16),
        "{} has no SHADER_F16, which this test needs: run it on lavapipe \
         (apt-get install mesa-vulkan-drivers), which has it",
        gpu().adapter().name
    );
    for name in [
        "disk_synth_tiny_32",
        "disk_synth_easy_256",
        "disk_synth_hard_256",
    ] {
        for (run_name, adaptive) in [("full", false), ("adaptive", true)] {
            let (f, m) = run(name, f16_config(adaptive));
            let a = agreement(&f, run_name, &m);
            eprintln!(
                "{name} {run_name} f16: {} official, {} ours, recall {:.3}, precision {:.3}, stop {:?}",
                a.official, a.ours, a.recall, a.precision, a.stop
            );
            assert!(
                a.recall >= 0.95 && a.precision >= 0.95,
                "{name} {run_name} f16: recall {:.3}, precision {:.3} of the official matches",
                a.recall,
                a.precision
            );
        }
    }
}

#[test]
fn f16_needs_the_gpu_kernels() {
    let cfg = MatcherConfig::default()
        .with_kernels(KernelChoice::PerPoint)
        .with_precision(Precision::F16);
    match Matcher::new(&gpu(), &common::disk_lightglue(), cfg) {
        Err(lightglue_wgpu::Error::InvalidInput(e)) => assert!(e.contains("gpu kernels"), "{e}"),
        Err(e) => panic!("expected InvalidInput, got {e}"),
        Ok(_) => panic!("f16 with the cpu kernels must be refused"),
    }
    let cfg = MatcherConfig::default().with_kernels(KernelChoice::Tiled);
    let m = Matcher::new(&gpu(), &common::disk_lightglue(), cfg.clone()).unwrap();
    assert_eq!(m.precision(), Precision::F32);
    if gpu().features().contains(wgpu::Features::SHADER_F16) {
        let m = Matcher::new(&gpu(), &common::disk_lightglue(), f16_config(true)).unwrap();
        assert_eq!(m.precision(), Precision::F16);
        // The activations' scratch halves: the largest buffer, [2, n, 768], with it.
        let f32_bytes = Matcher::new(&gpu(), &common::disk_lightglue(), cfg)
            .unwrap()
            .largest_buffer_bytes(2048, 2048)
            .unwrap();
        let f16_bytes = m.largest_buffer_bytes(2048, 2048).unwrap();
        eprintln!("largest buffer at 2048²: f32 {f32_bytes} bytes, f16 {f16_bytes}");
        assert_eq!(2 * f16_bytes, f32_bytes);
    }
}

/// The f16 agreement with the official outputs on every parity fixture, as the table in
/// docs/BENCHMARKS.md (measured, not asserted; about 10 minutes on lavapipe):
/// `cargo test --release --test matcher f16_agreement_table -- --ignored --nocapture`
#[test]
#[ignore]
fn f16_agreement_table() {
    let mut rows = Vec::new();
    for name in [
        "disk_synth_tiny_32",
        "disk_synth_easy_256",
        "disk_synth_hard_256",
        "disk_synth_medium_512",
        "disk_dsc_1024",
        "disk_sacre_2048",
        "aliked_sacre_1024",
    ] {
        for (run_name, adaptive) in [("full", false), ("adaptive", true)] {
            let (f, m) = run(name, f16_config(adaptive));
            let a = agreement(&f, run_name, &m);
            let row = format!(
                "| {name} | {run_name} | {} | {} | {:.2} % | {:.2} % | {:.2} % | {} / {} | {} | {:.1e} / {:.1e} |",
                a.official,
                a.ours,
                100.0 * a.identical,
                100.0 * a.recall,
                100.0 * a.precision,
                a.stop.0,
                a.stop.1,
                a.prune_differ,
                a.score_diff.0,
                a.score_diff.1
            );
            eprintln!("{row}");
            rows.push(row);
        }
    }
    println!("| fixture | mode | official matches | f16 matches | points identical | recall | precision | stop (f16 / official) | prune layers differ | mean / max abs score diff |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
}
