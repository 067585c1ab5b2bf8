//! Batched matching: every pair of a batch gets what it gets alone (matches, stop layer,
//! pruning), whatever the other pairs do, on both kernel sets.

mod common;

use common::{fixture, gpu, Pair};
use lightglue_wgpu::matcher::BatchStats;
use lightglue_wgpu::{
    Error, Features, GpuFeatures, KernelChoice, Matcher, MatcherConfig, Matches, Weights,
};

const KERNELS: [KernelChoice; 2] = [KernelChoice::Tiled, KernelChoice::PerPoint];

fn pair(name: &str) -> Pair {
    Pair::load(&fixture(name))
}

fn matcher(cfg: MatcherConfig, kernels: KernelChoice) -> Matcher {
    let w: Weights = common::disk_lightglue();
    Matcher::new(&gpu(), &w, cfg.with_kernels(kernels)).unwrap()
}

/// Same matches, stop layer and pruning; scores within 1e-5 (the kernels are the same, so
/// they agree to the bit in practice).
#[track_caller]
fn assert_same(what: &str, got: &Matches, want: &Matches) {
    assert_eq!(got.stop_layer, want.stop_layer, "{what}: stop layer");
    assert_eq!(got.matches0, want.matches0, "{what}: matches0");
    assert_eq!(got.matches1, want.matches1, "{what}: matches1");
    assert_eq!(got.prune0, want.prune0, "{what}: prune0");
    assert_eq!(got.prune1, want.prune1, "{what}: prune1");
    assert_eq!(got.matches, want.matches, "{what}: pairs");
    for (a, b) in [(&got.scores0, &want.scores0), (&got.scores1, &want.scores1)] {
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(worst <= 1e-5, "{what}: scores differ by {worst}");
    }
}

/// Each result of a batch of `pairs` against the pair alone on the same matcher; the
/// batch's results.
fn check_against_solo(
    m: &Matcher,
    pairs: &[(Features, Features)],
    names: &[String],
) -> Vec<Matches> {
    let t = std::time::Instant::now();
    let (got, stats) = m.match_batch_profiled(pairs);
    eprintln!(
        "[{} kernels] {} pairs in {:.2} s, {} batch(es), largest buffer {} KiB",
        m.kernels().name(),
        pairs.len(),
        t.elapsed().as_secs_f64(),
        stats.batches,
        stats.largest_buffer_bytes >> 10
    );
    assert_eq!(got.len(), pairs.len());
    let got: Vec<Matches> = got.into_iter().map(|r| r.expect("no error")).collect();
    for ((got, (a, b)), name) in got.iter().zip(pairs).zip(names) {
        let want = m.match_features(a, b).unwrap();
        let what = format!("[{}] {name}", m.kernels().name());
        assert_same(&what, got, &want);
    }
    got
}

#[test]
fn mixed_batch_equals_each_pair_alone() {
    let (tiny, easy, hard, medium) = (
        pair("disk_synth_tiny_32"),
        pair("disk_synth_easy_256"),
        pair("disk_synth_hard_256"),
        pair("disk_synth_medium_512"),
    );
    let pairs = vec![
        ("easy 256", easy.features(0), easy.features(1)),
        ("hard 256", hard.features(0), hard.features(1)),
        ("empty", tiny.features(0), tiny.prefix(1, 0)),
        ("one point each", easy.prefix(0, 1), easy.prefix(1, 1)),
        ("medium 512", medium.features(0), medium.features(1)),
        ("tiny 32", tiny.features(0), tiny.features(1)),
        (
            "unrelated 100 x 77",
            easy.prefix(0, 100),
            hard.prefix(1, 77),
        ),
        ("one point x 256", hard.prefix(0, 1), easy.features(1)),
    ];
    let names: Vec<String> = pairs.iter().map(|p| p.0.to_string()).collect();
    let pairs: Vec<_> = pairs.into_iter().map(|(_, a, b)| (a, b)).collect();
    let m = matcher(MatcherConfig::default(), KernelChoice::Tiled);
    let got = check_against_solo(&m, &pairs, &names);
    let stops: std::collections::BTreeSet<usize> = got.iter().map(|m| m.stop_layer).collect();
    assert!(
        stops.len() >= 3,
        "the pairs stop at different layers: {stops:?}"
    );
}

#[test]
fn a_real_pair_beside_small_ones() {
    let (real, tiny) = (pair("disk_dsc_1024"), pair("disk_synth_tiny_32"));
    let pairs = vec![
        (real.features(0), real.features(1)),
        (tiny.features(0), tiny.features(1)),
    ];
    let names = ["real 1024", "tiny 32"].map(String::from);
    let m = matcher(MatcherConfig::default(), KernelChoice::Tiled);
    check_against_solo(&m, &pairs, &names);
}

#[test]
fn a_pair_pruned_to_nothing_beside_pairs_that_go_on() {
    // Nothing is kept (σ(matchability) > 1 − 1e-9 = 1 in f32, no early exit), but images of
    // fewer than 100 points are never pruned: the pairs with an image of 100 points or more
    // are emptied after layer 0, the others go on to the end.
    let mut cfg = MatcherConfig::default().with_prune_min_points(100);
    cfg.width_confidence = 1e-9;
    cfg.depth_confidence = -1.0;
    let (tiny, easy, hard) = (
        pair("disk_synth_tiny_32"),
        pair("disk_synth_easy_256"),
        pair("disk_synth_hard_256"),
    );
    let pairs = vec![
        (tiny.features(0), tiny.features(1)),
        (easy.prefix(0, 120), easy.prefix(1, 130)),
        (hard.prefix(0, 60), hard.prefix(1, 90)),
        (easy.prefix(0, 100), hard.prefix(1, 77)),
    ];
    let names = [
        "tiny",
        "easy 120 x 130",
        "hard 60 x 90",
        "unrelated 100 x 77",
    ]
    .map(String::from);
    for kernels in KERNELS {
        let m = matcher(cfg.clone(), kernels);
        let got = check_against_solo(&m, &pairs, &names);
        let stops: Vec<usize> = got.iter().map(|m| m.stop_layer).collect();
        assert_eq!(
            stops,
            [9, 2, 9, 2],
            "emptied pairs stop after their pruning"
        );
        assert!(got[1].matches.is_empty() && got[3].matches.is_empty());
    }
}

#[test]
fn batch_of_one_and_split_batches_equal_the_pair_alone() {
    let (easy, medium, hard) = (
        pair("disk_synth_easy_256"),
        pair("disk_synth_medium_512"),
        pair("disk_synth_hard_256"),
    );
    let m = matcher(MatcherConfig::default(), KernelChoice::Tiled);
    let one = [(medium.features(0), medium.features(1))];
    check_against_solo(&m, &one, &["medium 512 alone".into()]);

    // A budget of one 512-point pair's largest buffer: the batch runs as several.
    let sizes = [(256, 256), (512, 512), (256, 256), (100, 77)];
    let one_pair = m.largest_batch_buffer_bytes(&sizes[1..2]).unwrap();
    let all = m.largest_batch_buffer_bytes(&sizes).unwrap();
    assert!(all > one_pair, "four pairs take more than one");
    let mut cfg = MatcherConfig::default();
    cfg.batch_buffer_bytes = one_pair;
    let small = matcher(cfg, KernelChoice::Tiled);
    assert!(small.largest_batch_buffer_bytes(&sizes).unwrap() <= one_pair);
    let pairs = vec![
        (easy.features(0), easy.features(1)),
        (medium.features(0), medium.features(1)),
        (hard.features(0), hard.features(1)),
        (easy.prefix(0, 100), hard.prefix(1, 77)),
    ];
    let (got, stats) = small.match_batch_profiled(&pairs);
    assert!(stats.batches >= 2, "split: {} batches", stats.batches);
    assert!(stats.largest_buffer_bytes <= one_pair);
    for (i, (got, (a, b))) in got.iter().zip(&pairs).enumerate() {
        let want = small.match_features(a, b).unwrap();
        assert_same(&format!("split pair {i}"), got.as_ref().unwrap(), &want);
    }
}

#[test]
fn a_bad_pair_is_its_own_error() {
    let easy = pair("disk_synth_easy_256");
    let short = &easy.desc[1][..easy.desc[1].len() - 3];
    let bad = Features::new(&easy.kpts[1], short, easy.size[1]);
    let mut nan = easy.desc[0].clone();
    nan[5 * 128 + 7] = f32::NAN;
    let pairs = vec![
        (easy.features(0), easy.features(1)),
        (easy.features(0), bad),
        (easy.prefix(0, 50), easy.prefix(1, 60)),
        (
            Features::new(&easy.kpts[0], &nan, easy.size[0]),
            easy.features(1),
        ),
    ];
    for kernels in KERNELS {
        let m = matcher(MatcherConfig::default(), kernels);
        let got = m.match_batch(&pairs);
        for i in [1, 3] {
            let bad = &got[i];
            assert!(matches!(bad, Err(Error::InvalidInput(_))), "{bad:?}");
        }
        for i in [0, 2] {
            let want = m.match_features(&pairs[i].0, &pairs[i].1).unwrap();
            assert_same(&format!("pair {i}"), got[i].as_ref().unwrap(), &want);
        }
    }
}

#[test]
fn layers_cost_the_same_dispatches_whatever_the_batch() {
    let tiny = pair("disk_synth_tiny_32");
    let m = matcher(MatcherConfig::full(), KernelChoice::Tiled);
    let one = vec![(tiny.features(0), tiny.features(1))];
    let eight = vec![(tiny.features(0), tiny.features(1)); 8];
    let (_, s1) = m.match_batch_profiled(&one);
    let (got, s8) = m.match_batch_profiled(&eight);
    let work =
        |s: &BatchStats| -> Vec<(u32, u32)> { s.layers.iter().map(|&(_, d, p)| (d, p)).collect() };
    assert_eq!(s8.layers.len(), 9);
    assert!(s8.layers.iter().all(|&(live, _, _)| live == 8));
    assert_eq!(work(&s1), work(&s8), "(dispatches, passes) per layer");
    let want = m.match_features(&one[0].0, &one[0].1).unwrap();
    for r in &got {
        assert_same("repeated pair", r.as_ref().unwrap(), &want);
    }
}

#[test]
fn gpu_resident_batch_equals_the_host_batch() {
    let (easy, hard) = (pair("disk_synth_easy_256"), pair("disk_synth_hard_256"));
    let m = matcher(MatcherConfig::default(), KernelChoice::Tiled);
    let host = vec![
        (easy.features(0), easy.features(1)),
        (hard.prefix(0, 200), hard.features(1)),
    ];
    let g = m.gpu();
    let up = |f: &Features| GpuFeatures {
        keypoints: g.upload("k", f.keypoints.as_flattened()).unwrap(),
        descriptors: g.upload("d", f.descriptors).unwrap(),
        scores: None,
        descriptor_dim: 128,
        count: f.len(),
        image_size: f.image_size,
    };
    let resident: Vec<(GpuFeatures, GpuFeatures)> =
        host.iter().map(|(a, b)| (up(a), up(b))).collect();
    let want = m.match_batch(&host);
    let got = m.match_batch_gpu(&resident);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_same(
            &format!("pair {i}"),
            g.as_ref().unwrap(),
            w.as_ref().unwrap(),
        );
    }
}

#[test]
fn one_to_many_is_one_batch_equal_to_each_pair_alone() {
    let (easy, hard) = (pair("disk_synth_easy_256"), pair("disk_synth_hard_256"));
    let m = matcher(MatcherConfig::default(), KernelChoice::Tiled);
    let query = easy.features(0);
    let candidates = [
        easy.features(1),
        hard.prefix(1, 0),
        hard.prefix(1, 90),
        easy.features(1),
    ];
    let got = m.match_one_to_many(&query, &candidates).unwrap();
    for (i, (g, c)) in got.iter().zip(&candidates).enumerate() {
        assert_same(
            &format!("candidate {i}"),
            g,
            &m.match_features(&query, c).unwrap(),
        );
    }
}
