//! Faults, limits and concurrency: clear errors, nothing silently wrong.

mod common;

use std::collections::HashMap;

use common::{fixture, gpu, path, Pair};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{
    Error, Features, GpuContext, ImageFeatures, Matcher, MatcherConfig, Matches, TensorFile,
    Weights,
};

fn weights() -> Weights {
    common::disk_lightglue()
}

fn pool() -> Pair {
    Pair::load(&fixture("disk_synth_easy_256"))
}

trait Prefixes {
    fn pair(&self, m: usize, n: usize) -> (Features<'_>, Features<'_>);
}

impl Prefixes for Pair {
    /// The first `m` points of image 0 and `n` of image 1.
    fn pair(&self, m: usize, n: usize) -> (Features<'_>, Features<'_>) {
        (self.prefix(0, m), self.prefix(1, n))
    }
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

#[test]
fn matcher_is_send_and_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Matcher>();
    assert_send_sync::<GpuContext>();
}

#[test]
fn four_threads_give_the_sequential_results() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pool();
    let sizes: Vec<(usize, usize)> = (0..100)
        .map(|i| (8 + (i * 37) % 57, 8 + (i * 53) % 61))
        .collect();
    let sequential: Vec<Matches> = sizes
        .iter()
        .map(|&(a, b)| {
            let (f0, f1) = p.pair(a, b);
            m.match_features(&f0, &f1).unwrap()
        })
        .collect();
    let parallel: Vec<(usize, Matches)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4)
            .map(|t| {
                let (m, p, sizes) = (&m, &p, &sizes);
                s.spawn(move || {
                    (0..25)
                        .map(|k| {
                            let i = t * 25 + k;
                            let (f0, f1) = p.pair(sizes[i].0, sizes[i].1);
                            (i, m.match_features(&f0, &f1).unwrap())
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    assert_eq!(parallel.len(), 100);
    for (i, r) in parallel {
        assert_eq!(r, sequential[i], "call {i} differs when run from 4 threads");
    }
}

/// 600 matches of random sizes. CI runs sizes 0..=48 (lavapipe); the size classes make the
/// bound: the pool keeps at most two workspaces, so live bytes never exceed twice the
/// workspace of the largest class used. Every 200th result is checked against a fresh
/// matcher's. (600 visit every size class dozens of times, in random order, as 2,000 did; on
/// lavapipe they take a third of the time.)
#[test]
fn soak_small_sizes() {
    soak(600, 48);
}

/// The same with sizes up to 2,048 points (hours on lavapipe; minutes on a GPU).
#[test]
#[ignore]
fn soak_full_sizes() {
    soak(2000, 256);
}

fn soak(iterations: usize, max: u64) {
    let g = gpu();
    let w = weights();
    let m = Matcher::new(&g, &w, MatcherConfig::default()).unwrap();
    let p = pool();
    let mut rng = Rng(0x5eed_1234_abcd_ef01);
    let mut peak = 0;
    // The biggest workspace a size in 0..=max can take, measured on a fresh matcher.
    let probe = Matcher::new(&g, &w, MatcherConfig::default()).unwrap();
    let (f0, f1) = p.pair(max as usize, max as usize);
    probe.match_features(&f0, &f1).unwrap();
    let largest = probe.workspace_bytes();
    drop(probe);
    for i in 0..iterations {
        let (a, b) = (rng.below(max + 1) as usize, rng.below(max + 1) as usize);
        let (f0, f1) = p.pair(a, b);
        let r = m.match_features(&f0, &f1).unwrap();
        assert_eq!((r.matches0.len(), r.matches1.len()), (a, b));
        peak = peak.max(m.workspace_bytes());
        assert!(
            m.workspace_bytes() <= 2 * largest,
            "iteration {i}: {} live bytes",
            m.workspace_bytes()
        );
        if i % 200 == 0 {
            let fresh = Matcher::new(&g, &w, MatcherConfig::default()).unwrap();
            assert_eq!(
                fresh.match_features(&f0, &f1).unwrap(),
                r,
                "iteration {i} ({a} × {b})"
            );
        }
    }
    eprintln!(
        "soak: {iterations} matches up to {max} points, peak workspace {peak} bytes (bound {})",
        2 * largest
    );
}

/// 60 batches of 1 to 6 pairs of random sizes (0..=40 points) on the tiled kernels: live
/// GPU bytes stay below twice the workspace of the largest batch shape used (the pool keeps
/// at most two), every result is the pair's own size, and every 20th batch equals its pairs
/// matched alone.
#[test]
fn soak_random_batches() {
    let g = gpu();
    let cfg = MatcherConfig::default().with_kernels(lightglue_wgpu::KernelChoice::Tiled);
    let m = Matcher::new(&g, &weights(), cfg.clone()).unwrap();
    let p = pool();
    let mut rng = Rng(0xba7c_4e50_a1d0);
    // The largest shape: six pairs of 40 points.
    let probe = Matcher::new(&g, &weights(), cfg).unwrap();
    let big: Vec<_> = (0..6).map(|_| p.pair(40, 40)).collect();
    probe.match_batch(&big);
    let largest = probe.workspace_bytes();
    drop(probe);
    let mut peak = 0;
    for i in 0..60 {
        let b = 1 + rng.below(6) as usize;
        let sizes: Vec<(usize, usize)> = (0..b)
            .map(|_| (rng.below(41) as usize, rng.below(41) as usize))
            .collect();
        let pairs: Vec<_> = sizes.iter().map(|&(x, y)| p.pair(x, y)).collect();
        let got = m.match_batch(&pairs);
        for (r, &(x, y)) in got.iter().zip(&sizes) {
            let r = r.as_ref().unwrap();
            assert_eq!((r.matches0.len(), r.matches1.len()), (x, y));
        }
        peak = peak.max(m.workspace_bytes());
        assert!(
            m.workspace_bytes() <= 2 * largest,
            "batch {i}: {} live bytes",
            m.workspace_bytes()
        );
        if i % 20 == 0 {
            for (r, (a, b)) in got.iter().zip(&pairs) {
                assert_eq!(
                    r.as_ref().unwrap(),
                    &m.match_features(a, b).unwrap(),
                    "batch {i}"
                );
            }
        }
    }
    eprintln!(
        "soak: 150 batches, peak workspace {peak} bytes (bound {})",
        2 * largest
    );
}

#[test]
fn device_loss_is_an_error_and_the_matcher_can_be_rebuilt() {
    let own = GpuContext::new().unwrap();
    let m = Matcher::new(&own, &weights(), MatcherConfig::default()).unwrap();
    let p = pool();
    let (f0, f1) = p.pair(40, 50);
    let before = m.match_features(&f0, &f1).unwrap();
    own.device().destroy();
    match m.match_features(&f0, &f1) {
        Err(Error::DeviceLost(_)) | Err(Error::Gpu { .. }) => {}
        other => panic!("expected a device-lost error, got {other:?}"),
    }
    assert!(matches!(own.check_lost(), Err(Error::DeviceLost(_))));
    match pollster::block_on(m.match_features_async(&f0, &f1)) {
        Err(Error::DeviceLost(_)) => {}
        other => panic!("expected a device-lost error from the async path, got {other:?}"),
    }
    let fresh = GpuContext::new().unwrap();
    let m = Matcher::new(&fresh, &weights(), MatcherConfig::default()).unwrap();
    assert_eq!(m.match_features(&f0, &f1).unwrap(), before);
}

#[test]
fn counts_past_the_device_limit_are_refused_before_any_dispatch() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let max = m.max_points();
    let n = max + 1;
    let kpts = vec![[10.0f32, 10.0]; n];
    let desc = vec![0.088f32; n * 128];
    let small = pool();
    let (f1, _) = small.pair(10, 10);
    let err = m
        .match_features(&Features::new(&kpts, &desc, [100.0, 100.0]), &f1)
        .unwrap_err();
    match err {
        Error::TooLarge(msg) => assert!(msg.contains(&format!("at most {max}")), "{msg}"),
        other => panic!("expected TooLarge, got {other:?}"),
    }
    assert_eq!(m.workspace_bytes(), 0, "nothing was allocated");
}

#[test]
fn keypoints_outside_the_image_are_not_clamped() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::full()).unwrap();
    let p = pool();
    let mut k0 = p.kpts[0][..16].to_vec();
    k0[0] = [-300.0, 5000.0];
    k0[1] = [1e4, -1e4];
    let f0 = Features::new(&k0, &p.desc[0][..16 * 128], p.size[0]);
    let (_, f1) = p.pair(16, 16);
    let (_, trace) = m.match_traced(&f0, &f1, false).unwrap();
    let wr = weights().posenc;
    let scale = p.size[0][0].max(p.size[0][1]) / 2.0;
    for (i, k) in k0.iter().enumerate().take(2) {
        let x = (k[0] - p.size[0][0] / 2.0) / scale;
        let y = (k[1] - p.size[0][1] / 2.0) / scale;
        for j in 0..32 {
            let theta = wr.data[2 * j] * x + wr.data[2 * j + 1] * y;
            let got = &trace.encoding[0][(i * 32 + j) * 2..(i * 32 + j) * 2 + 2];
            assert!(
                (got[0] - theta.cos()).abs() < 1e-4 && (got[1] - theta.sin()).abs() < 1e-4,
                "point {i} freq {j}: {got:?} vs θ = {theta}"
            );
        }
    }
}

#[test]
fn identical_points_give_finite_results() {
    let g = gpu();
    let p = pool();
    let k = vec![p.kpts[0][0]; 20];
    let d: Vec<f32> = (0..20)
        .flat_map(|_| p.desc[0][..128].iter().copied())
        .collect();
    for cfg in [MatcherConfig::full(), MatcherConfig::default()] {
        let m = Matcher::new(&g, &weights(), cfg).unwrap();
        let f = Features::new(&k, &d, p.size[0]);
        let r = m.match_features(&f, &f).unwrap();
        assert!(
            r.scores0
                .iter()
                .chain(&r.scores1)
                .all(|s| s.is_finite() && (0.0..=1.0).contains(s)),
            "{r:?}"
        );
    }
}

/// A one-layer model file (small enough to mutate many times).
fn small_model() -> Vec<u8> {
    let bytes = std::fs::read(common::weights_path(Pretrained::DiskLightGlue)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let keep: HashMap<String, safetensors::tensor::TensorView> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| {
            n.contains(".0.") || n.starts_with("input_proj") || n.starts_with("posenc")
        })
        .filter(|(n, _)| !n.starts_with("token_confidence"))
        .collect();
    safetensors::serialize(&keep, None).unwrap()
}

/// Byte mutations of a weight file and of a feature file: every outcome is Ok or an error,
/// never a panic. Fixed seed, bounded count.
#[test]
fn mutated_files_never_panic() {
    let model = small_model();
    assert_eq!(Weights::from_bytes(&model).unwrap().variant.n_layers, 1);
    let header = 8 + u64::from_le_bytes(model[..8].try_into().unwrap()) as usize;
    let feats = std::fs::read(path("tests/fixtures/disk_synth_tiny_32.safetensors")).unwrap();
    let mut rng = Rng(0xfeed_beef_0bad_cafe);
    let (mut ok, mut err) = (0, 0);
    for i in 0..400 {
        let (src, limit) = if i % 2 == 0 {
            (&model, header)
        } else {
            (&feats, feats.len().min(4096))
        };
        let mut b = src.clone();
        match rng.below(4) {
            0 => b.truncate(rng.below(b.len() as u64) as usize),
            1 => {
                for _ in 0..1 + rng.below(8) {
                    let at = rng.below(limit as u64) as usize;
                    b[at] ^= 1 << rng.below(8);
                }
            }
            2 => {
                let at = rng.below(limit as u64) as usize;
                b[at] = b"{}[],:\"0-9"[rng.below(10) as usize];
            }
            _ => {
                // Corrupt tensor data: floats may turn NaN; the loader must say so.
                let at = header + rng.below((b.len() - header) as u64 / 4) as usize * 4;
                b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            }
        }
        let outcome = if i % 2 == 0 {
            Weights::from_bytes(&b).map(|_| ())
        } else {
            TensorFile::from_bytes(&b, "mutated").map(|f| {
                for name in ["kpts0", "desc0"] {
                    let _ = f.f32(name);
                }
            })
        };
        match outcome {
            Ok(()) => ok += 1,
            Err(e) => {
                assert!(!e.to_string().is_empty());
                err += 1
            }
        }
    }
    eprintln!("mutations: {ok} accepted, {err} rejected");
    assert!(err > 100, "most mutations must be rejected");
    // A feature file missing a tensor, or of the wrong shape, is a precise error.
    let f = TensorFile::from_bytes(&feats, "tiny").unwrap();
    let e = ImageFeatures::from_tensors(&f).unwrap_err().to_string();
    assert!(e.contains("keypoints"), "{e}");
}

#[test]
fn allocations_past_the_limit_are_errors() {
    let g = gpu();
    let too_big = g
        .limits()
        .max_buffer_size
        .max(g.limits().max_storage_buffer_binding_size)
        + 4;
    match g.storage("huge", too_big) {
        Err(Error::TooLarge(msg)) => assert!(msg.contains("huge"), "{msg}"),
        other => panic!("expected TooLarge, got {other:?}"),
    }
    // The device is still usable afterwards.
    let b = g.upload("ok", &[1.0f32, 2.0]).unwrap();
    assert_eq!(g.read::<f32>(&b, 0, 2).unwrap(), vec![1.0, 2.0]);
}
