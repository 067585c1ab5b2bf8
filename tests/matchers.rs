//! The superpoint, sift and doghardnet matchers against the official PyTorch LightGlue, with
//! seeded weights of the released shapes (their released weights are on GitHub only): fixtures
//! from tools/reference_matchers.py, whose metadata holds the weights' recipe
//! (tests/common/seeded.rs rebuilds them). Matches, stop layer and pruning are the official
//! run's, on both kernel sets and in batches, as tests/matcher.rs and tests/batch.rs check for
//! DISK.

mod common;
#[path = "common/seeded.rs"]
mod seeded;

use common::{fixture, gpu, max_abs_diff, Pair};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::weights::shapes;
use lightglue_wgpu::{
    Error, Features, KernelChoice, Matcher, MatcherConfig, Matches, TensorFile, Weights,
};

const KERNELS: [KernelChoice; 2] = [KernelChoice::PerPoint, KernelChoice::Tiled];

/// A fixture's pair and its (scale, orientation) rows, for the 4-D positional encoding.
struct Input {
    file: TensorFile,
    pair: Pair,
    so: Option<[Vec<[f32; 2]>; 2]>,
}

impl Input {
    fn load(name: &str) -> Self {
        let file = fixture(name);
        let pair = Pair::load(&file);
        let rows = |k: &str| -> Vec<[f32; 2]> {
            let t = file.f32(k).unwrap();
            t.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
        };
        let so = file.contains("so0").then(|| [rows("so0"), rows("so1")]);
        Self { file, pair, so }
    }

    fn features(&self, i: usize) -> Features<'_> {
        self.prefix(i, self.pair.kpts[i].len())
    }

    fn prefix(&self, i: usize, n: usize) -> Features<'_> {
        Features {
            scale_orientation: self.so.as_ref().map(|so| &so[i][..n]),
            ..self.pair.prefix(i, n)
        }
    }

    /// The matcher's weights, rebuilt from the recipe in the fixture's metadata.
    fn weights(&self) -> Weights {
        let recipe = self
            .file
            .metadata("seeded_weights")
            .expect("a seeded-weights fixture");
        Weights::from_bytes(&seeded::safetensors(recipe, &[])).unwrap()
    }

    fn ints(&self, name: &str) -> Vec<i32> {
        self.file.i32(name).unwrap().1
    }
}

/// Our matches against the official run `run` ("full" or "adaptive"): every point's match
/// the official one but at a tie (a score within 1e-4 of the threshold), scores within 1e-3;
/// for the adaptive run, the stop layer and every point's prune layer.
#[track_caller]
fn check(what: &str, input: &Input, run: &str, m: &Matches) {
    let sides = [(&m.matches0, &m.scores0, 0), (&m.matches1, &m.scores1, 1)];
    for (ours, scores, i) in sides {
        let want = input.ints(&format!("{run}.matches{i}"));
        let s = input.file.f32(&format!("{run}.mscores{i}")).unwrap().data;
        assert_eq!(ours.len(), want.len(), "{what}: image {i} points");
        for k in (0..want.len()).filter(|&k| ours[k] != want[k]) {
            assert!(
                (s[k] - 0.1).abs() < 1e-4 || (scores[k] - 0.1).abs() < 1e-4,
                "{what} {run}: image {i} point {k}: ours {} (score {}), official {} (score {})",
                ours[k],
                scores[k],
                want[k],
                s[k]
            );
        }
        let (e, at) = max_abs_diff(scores, &s);
        assert!(
            e < 1e-3,
            "{what} {run}: mscores{i} max abs error {e} at {at}"
        );
    }
    if run == "adaptive" {
        let stop = input.ints("adaptive.stop")[0];
        assert_eq!(m.stop_layer as i32, stop, "{what}: stop layer");
        for (i, ours) in [&m.prune0, &m.prune1].into_iter().enumerate() {
            let want = input.ints(&format!("adaptive.prune{i}"));
            let differ = (0..want.len())
                .filter(|&k| ours[k] as i32 != want[k])
                .count();
            assert_eq!(differ, 0, "{what}: prune{i} differs at {differ} points");
        }
    } else {
        assert_eq!(m.stop_layer, 9, "{what}: a full run uses every layer");
    }
}

/// The official summary's counts, so that a fixture regenerated into a degenerate run (no
/// early exit, no pruning, no matches) fails here rather than passing vacuously.
fn assert_not_degenerate(name: &str, input: &Input) {
    let stop = input.ints("adaptive.stop")[0];
    let pruned: usize = (0..2)
        .map(|i| {
            let p = input.ints(&format!("adaptive.prune{i}"));
            p.iter().filter(|&&v| v < stop).count()
        })
        .sum();
    let matched = input
        .ints("full.matches0")
        .iter()
        .filter(|&&v| v >= 0)
        .count();
    assert!(
        stop < 9 && pruned > 0 && matched >= 40,
        "{name}: stop {stop}, {pruned} pruned, {matched} matches"
    );
}

/// One model's fixtures: the official defaults on both kernel sets, and full depth on the
/// per-point ones for the synthetic pairs (the exit and pruning rules are the DISK tests'
/// concern; what differs here is the input path, which every run takes); with more than one
/// fixture, on the tiled kernels, a batch of the fixtures' pairs (each gets the official run)
/// and a pair of parts of them (it gets what it gets alone). `variant` is (input_dim,
/// has_input_proj, pos_dims). Lavapipe on 2 cores bounds the work: 256-512 points per image.
fn check_model(names: &[&str], variant: (usize, bool, usize)) {
    let inputs: Vec<Input> = names.iter().map(|n| Input::load(n)).collect();
    let w = inputs[0].weights();
    let v = w.variant;
    assert_eq!(
        (v.input_dim, v.has_input_proj, v.pos_dims),
        variant,
        "variant"
    );
    for (name, input) in names.iter().zip(&inputs) {
        assert_not_degenerate(name, input);
        assert_eq!(input.weights().variant, v, "{name}: one model");
    }
    for kernels in KERNELS {
        let matcher =
            Matcher::new(&gpu(), &w, MatcherConfig::default().with_kernels(kernels)).unwrap();
        let runs: &[(&str, MatcherConfig)] = match kernels {
            KernelChoice::PerPoint => &[
                ("adaptive", MatcherConfig::default()),
                ("full", MatcherConfig::full()),
            ],
            _ => &[("adaptive", MatcherConfig::default())],
        };
        for (name, input) in names.iter().zip(&inputs) {
            let synthetic = name.contains("_synth_");
            for (run, cfg) in runs.iter().filter(|(r, _)| synthetic || *r == "adaptive") {
                let t = std::time::Instant::now();
                let m = matcher
                    .match_features_with(&input.features(0), &input.features(1), cfg)
                    .unwrap();
                let what = format!("{name} [{} kernels]", kernels.name());
                eprintln!(
                    "{what} {run}: {:.2} s, stop {}, {} matches",
                    t.elapsed().as_secs_f64(),
                    m.stop_layer,
                    m.matches.len()
                );
                check(&what, input, run, &m);
            }
        }
        if kernels == KernelChoice::Tiled && names.len() > 1 {
            check_batch(&matcher, names, &inputs);
        }
    }
}

/// A batch of every fixture's pair and a pair of parts of two of them.
fn check_batch(matcher: &Matcher, names: &[&str], inputs: &[Input]) {
    let (a, b) = (&inputs[0], inputs.last().unwrap());
    let mut pairs: Vec<_> = inputs
        .iter()
        .map(|i| (i.features(0), i.features(1)))
        .collect();
    pairs.push((a.prefix(0, 100), b.prefix(1, 77)));
    let t = std::time::Instant::now();
    let got: Vec<Matches> = matcher
        .match_batch(&pairs)
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    eprintln!(
        "{names:?} [{} kernels]: batch of {} in {:.2} s",
        matcher.kernels().name(),
        pairs.len(),
        t.elapsed().as_secs_f64()
    );
    for (k, (name, input)) in names.iter().zip(inputs).enumerate() {
        check(&format!("{name} in a batch"), input, "adaptive", &got[k]);
    }
    let last = pairs.len() - 1;
    let alone = matcher
        .match_features(&pairs[last].0, &pairs[last].1)
        .unwrap();
    assert_eq!(got[last], alone, "{names:?}: parts of two pairs in a batch");
}

#[test]
fn superpoint_matcher() {
    // 256-D descriptors taken as they are (no input_proj), (x, y) encoded.
    check_model(
        &["superpoint_synth_256", "superpoint_dsc_320"],
        (256, false, 2),
    );
}

#[test]
fn sift_matcher() {
    // 128-D descriptors through input_proj, (x, y, scale, orientation) encoded.
    check_model(&["sift_synth_256", "sift_dsc_512"], (128, true, 4));
}

#[test]
fn doghardnet_matcher() {
    // The sift layout with other weights.
    check_model(&["doghardnet_dsc_512"], (128, true, 4));
}

/// The seeded weights have the released names and shapes (what a download of the released
/// file is checked against), and those of the released layout the crate knows: the DISK and
/// ALIKED matchers' files (128-D with input_proj, (x, y)) hold exactly `shapes::lightglue`.
#[test]
fn seeded_and_released_files_have_the_released_layout() {
    let names = |f: &TensorFile| -> Vec<(String, Vec<usize>)> {
        let mut v: Vec<_> = f
            .names()
            .map(|n| (n.to_string(), f.shape(n).unwrap().to_vec()))
            .collect();
        v.sort();
        v
    };
    let sorted = |mut e: shapes::Expected| {
        e.sort();
        e
    };
    for (name, p) in [
        ("superpoint_synth_256", Pretrained::SuperPointLightGlue),
        ("sift_dsc_512", Pretrained::SiftLightGlue),
        ("doghardnet_dsc_512", Pretrained::DogHardNetLightGlue),
    ] {
        let recipe = fixture(name)
            .metadata("seeded_weights")
            .unwrap()
            .to_string();
        let bytes = seeded::safetensors(&recipe, &[]);
        let f = TensorFile::from_bytes(&bytes, name).unwrap();
        assert_eq!(names(&f), sorted(p.expected_tensors().unwrap()), "{name}");
    }
    for p in [Pretrained::DiskLightGlue, Pretrained::AlikedLightGlue] {
        let f = TensorFile::open(common::weights_path(p)).unwrap();
        assert_eq!(names(&f), sorted(shapes::lightglue(128, 2)), "{p:?}");
    }
}

/// The 4-D models need each point's scale and orientation, and the 2-D ones refuse them.
#[test]
fn scale_and_orientation_are_required_where_encoded() {
    let sift = Input::load("sift_synth_256");
    let superpoint = Input::load("superpoint_synth_256");
    let m = Matcher::new(&gpu(), &sift.weights(), MatcherConfig::default()).unwrap();
    let bare = sift.pair.features(1);
    let e = m.match_features(&sift.features(0), &bare).unwrap_err();
    assert!(
        matches!(&e, Error::InvalidInput(s) if s.contains("image1") && s.contains("scale, orientation")),
        "{e}"
    );
    let short = Features {
        scale_orientation: Some(&sift.so.as_ref().unwrap()[0][..3]),
        ..sift.pair.features(0)
    };
    let e = m.match_features(&short, &sift.features(1)).unwrap_err();
    assert!(
        matches!(&e, Error::InvalidInput(s) if s.contains("image0")),
        "{e}"
    );
    let m = Matcher::new(&gpu(), &superpoint.weights(), MatcherConfig::default()).unwrap();
    let so = vec![[1.0, 0.0]; superpoint.pair.kpts[0].len()];
    let extra = Features {
        scale_orientation: Some(&so),
        ..superpoint.features(0)
    };
    let e = m
        .match_features(&extra, &superpoint.features(1))
        .unwrap_err();
    assert!(
        matches!(&e, Error::InvalidInput(s) if s.contains("(x, y) only")),
        "{e}"
    );
    // 128-D descriptors for a 256-D model.
    let e = m
        .match_features(&sift.pair.features(0), &superpoint.features(1))
        .unwrap_err();
    assert!(matches!(e, Error::InvalidInput(_)), "{e}");
}
