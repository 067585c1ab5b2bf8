//! The matcher's API: async and GPU-resident inputs, determinism, degenerate sizes, a device
//! owned by the caller.

mod common;

use common::{fixture, gpu, Pair};
use lightglue_wgpu::{Features, GpuContext, GpuFeatures, Matcher, MatcherConfig, Weights};

fn weights() -> Weights {
    common::disk_lightglue()
}

fn pair() -> Pair {
    Pair::load(&fixture("disk_synth_tiny_32"))
}

#[test]
fn async_and_gpu_inputs_give_the_blocking_result() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pair();
    let blocking = m.match_features(&p.features(0), &p.features(1)).unwrap();
    let asynchronous =
        pollster::block_on(m.match_features_async(&p.features(0), &p.features(1))).unwrap();
    assert_eq!(blocking, asynchronous);
    // The same points as glam vectors.
    let f0 = p.features(0);
    let as_points = Features::from_points(f0.points(), f0.descriptors, f0.image_size.into());
    assert_eq!(as_points.keypoints, f0.keypoints);
    assert_eq!(
        m.match_features(&as_points, &p.features(1)).unwrap(),
        blocking
    );
    let flat = |k: &[[f32; 2]]| k.iter().flatten().copied().collect::<Vec<f32>>();
    let kb: Vec<_> = (0..2)
        .map(|i| g.upload("k", &flat(&p.kpts[i])).unwrap())
        .collect();
    let db: Vec<_> = (0..2).map(|i| g.upload("d", &p.desc[i]).unwrap()).collect();
    let gf = |i: usize| GpuFeatures {
        keypoints: kb[i].clone(),
        descriptors: db[i].clone(),
        scores: None,
        descriptor_dim: p.desc[i].len() / p.kpts[i].len(),
        count: p.kpts[i].len(),
        image_size: p.size[0],
    };
    let on_gpu = m.match_gpu_features(&gf(0), &gf(1)).unwrap();
    assert_eq!(blocking, on_gpu);
    let on_gpu_async = pollster::block_on(m.match_gpu_features_async(&gf(0), &gf(1))).unwrap();
    assert_eq!(blocking, on_gpu_async);
}

/// One query against several candidates (of different sizes, one empty, one repeated) gives
/// what matching each pair alone gives, exactly: same kernels, same inputs.
#[test]
fn one_query_against_many_candidates() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pair();
    let easy = Pair::load(&fixture("disk_synth_easy_256"));
    let candidates = [
        p.features(1),
        p.prefix(1, 20),
        p.prefix(1, 0),
        easy.features(1),
        p.features(1),
    ];
    let many = m.match_one_to_many(&p.features(0), &candidates).unwrap();
    assert_eq!(many.len(), candidates.len());
    for (i, (c, got)) in candidates.iter().zip(&many).enumerate() {
        let one = m.match_features(&p.features(0), c).unwrap();
        assert_eq!(got, &one, "candidate {i}");
    }
    assert!(!many[0].matches.is_empty());
}

#[test]
fn same_input_twice_is_bitwise_identical() {
    let g = gpu();
    let f = fixture("disk_synth_hard_256");
    let k = |n: &str| {
        f.f32(n)
            .unwrap()
            .data
            .chunks(2)
            .map(|c| [c[0], c[1]])
            .collect::<Vec<_>>()
    };
    let (k0, k1) = (k("kpts0"), k("kpts1"));
    let (d0, d1) = (f.f32("desc0").unwrap().data, f.f32("desc1").unwrap().data);
    let s = f.f32("size0").unwrap().data;
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let a = m
        .match_features(
            &Features::new(&k0, &d0, [s[0], s[1]]),
            &Features::new(&k1, &d1, [s[0], s[1]]),
        )
        .unwrap();
    let b = m
        .match_features(
            &Features::new(&k0, &d0, [s[0], s[1]]),
            &Features::new(&k1, &d1, [s[0], s[1]]),
        )
        .unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(a.matches0, b.matches0);
    assert_eq!(a.prune0, b.prune0);
    assert_eq!(bits(&a.scores0), bits(&b.scores0));
    assert_eq!(bits(&a.scores1), bits(&b.scores1));
}

#[test]
fn empty_and_single_point_inputs() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pair();
    let none: Vec<[f32; 2]> = Vec::new();
    let empty = Features::new(&none, &[], p.size[0]);
    let r = m.match_features(&empty, &p.features(1)).unwrap();
    assert!(r.matches.is_empty() && r.matches0.is_empty() && r.matches1.iter().all(|&v| v == -1));
    assert_eq!(r.matches1.len(), 32);
    let r = m.match_features(&p.features(0), &empty).unwrap();
    assert!(r.matches.is_empty() && r.matches0.iter().all(|&v| v == -1));
    // One point against 32: at most one match, and it must be a mutual nearest neighbour.
    let one = Features::new(&p.kpts[0][..1], &p.desc[0][..128], p.size[0]);
    let r = m.match_features(&one, &p.features(1)).unwrap();
    assert_eq!(r.matches0.len(), 1);
    assert!(r.matches.len() <= 1);
    for cfg in [MatcherConfig::full(), MatcherConfig::default()] {
        let m = Matcher::new(&g, &weights(), cfg).unwrap();
        let r = m.match_features(&one, &one).unwrap();
        assert_eq!(r.matches0.len(), 1);
    }
}

/// An adapter of the application's own instance.
fn adapter() -> wgpu::Adapter {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("no adapter: apt-get install mesa-vulkan-drivers")
}

/// A device of the application's with `limits`, handed to the library.
fn device_of(adapter: &wgpu::Adapter, limits: wgpu::Limits) -> GpuContext {
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("the app's device"),
        required_limits: limits,
        ..Default::default()
    }))
    .unwrap();
    GpuContext::from_device(device, queue, Some(&adapter.get_info()))
}

#[test]
fn a_device_owned_by_the_caller() {
    let adapter = adapter();
    let g = device_of(&adapter, adapter.limits());
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pair();
    let ours = m.match_features(&p.features(0), &p.features(1)).unwrap();
    let reference = Matcher::new(&gpu(), &weights(), MatcherConfig::default()).unwrap();
    assert_eq!(
        ours,
        reference
            .match_features(&p.features(0), &p.features(1))
            .unwrap()
    );
    // This device was created without SHADER_F16: f16 storage is refused, not emulated.
    let f16 = MatcherConfig::default()
        .with_kernels(lightglue_wgpu::KernelChoice::Tiled)
        .with_precision(lightglue_wgpu::Precision::F16);
    match Matcher::new(&g, &weights(), f16) {
        Err(lightglue_wgpu::Error::InvalidInput(e)) => assert!(e.contains("SHADER_F16"), "{e}"),
        Err(e) => panic!("expected InvalidInput, got {e}"),
        Ok(_) => panic!("f16 without SHADER_F16 must be refused"),
    }
}

#[test]
fn bad_inputs_are_errors() {
    let g = gpu();
    let m = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let p = pair();
    let msg = |r: lightglue_wgpu::Result<lightglue_wgpu::Matches>| r.unwrap_err().to_string();
    let short = Features::new(&p.kpts[0], &p.desc[0][..128 * 31], p.size[0]);
    assert!(msg(m.match_features(&short, &p.features(1))).contains("need 32 × 128"));
    let mut d = p.desc[0].clone();
    d[5 * 128 + 7] = f32::NAN;
    let nan = Features::new(&p.kpts[0], &d, p.size[0]);
    assert!(msg(m.match_features(&nan, &p.features(1))).contains("descriptors[5][7]"));
    let mut k = p.kpts[1].clone();
    k[3][1] = f32::INFINITY;
    let inf = Features::new(&k, &p.desc[1], p.size[0]);
    assert!(msg(m.match_features(&p.features(0), &inf)).contains("image1: keypoints[3]"));
    let zero = Features::new(&p.kpts[0], &p.desc[0], [0.0, 10.0]);
    assert!(msg(m.match_features(&zero, &p.features(1))).contains("image size"));
    let (f0, f1) = (p.features(0), p.features(1));
    let nan = MatcherConfig::default().with_filter_threshold(f32::NAN);
    assert!(msg(m.match_features_with(&f0, &f1, &nan)).contains("filter_threshold is NaN"));
    let nan = MatcherConfig::default().with_depth_confidence(f32::NAN);
    assert!(msg(m.match_features_with(&f0, &f1, &nan)).contains("depth_confidence is NaN"));
    assert!(Matcher::new(&g, &weights(), nan).is_err());
    let wide: Vec<f32> = p.desc[0].iter().chain(&p.desc[0]).copied().collect();
    let d256 = Features::new(&p.kpts[0], &wide, p.size[0]);
    assert!(msg(m.match_features(&d256, &p.features(1))).contains("32 × 256"));
    let max = m.max_points();
    assert!(max >= 8192, "this device takes only {max} points");
}

/// 8192 points per image: the similarity runs in many chunks (8192 × 8192 × 4 heads would be
/// 1 GiB in one piece) and everything stays within the default 128 MiB binding limit. The
/// features are 8192 distinct random descriptors against themselves, translated by a few
/// pixels, so every point must match itself (as it does at 512 points). Several minutes on
/// lavapipe: `cargo test --release --test api -- --ignored`.
#[test]
#[ignore]
fn eight_thousand_points() {
    let g = gpu();
    let n = 8192;
    let mut s = 12345u64;
    let mut r = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    let size = [4000.0, 3000.0];
    let kpts: Vec<[f32; 2]> = (0..n).map(|_| [r() * size[0], r() * size[1]]).collect();
    let mut desc = Vec::with_capacity(n * 128);
    for _ in 0..n {
        let v: Vec<f32> = (0..128).map(|_| r() - 0.5).collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        desc.extend(v.iter().map(|x| x / norm));
    }
    let kpts1: Vec<[f32; 2]> = kpts.iter().map(|k| [k[0] + 3.0, k[1] - 2.0]).collect();
    for cfg in [MatcherConfig::full(), MatcherConfig::default()] {
        let m = Matcher::new(&g, &weights(), cfg.clone()).unwrap();
        let t = std::time::Instant::now();
        let r = m
            .match_features(
                &Features::new(&kpts, &desc, size),
                &Features::new(&kpts1, &desc, size),
            )
            .unwrap();
        let correct = r.matches.iter().filter(|p| p[0] == p[1]).count();
        eprintln!(
            "8192 × 8192 (depth {}, width {}): {:.1} s, {} matches ({} to the same point), stop {}, workspace {} MiB",
            cfg.depth_confidence,
            cfg.width_confidence,
            t.elapsed().as_secs_f64(),
            r.matches.len(),
            correct,
            r.stop_layer,
            m.workspace_bytes() >> 20
        );
        assert!(
            correct > n * 9 / 10,
            "only {correct} of {n} points matched themselves"
        );
    }
}

/// The weights stored as F16 (what the web page downloads: half the bytes,
/// `tools/f16_weights.py`) give the same matches, stop layers and pruning on the fixtures.
#[test]
fn f16_stored_weights_give_the_same_matches() {
    use safetensors::tensor::{Dtype, TensorView};
    let path = common::weights_path(lightglue_wgpu::weights::pretrained::Pretrained::DiskLightGlue);
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let halves: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(name, v)| {
            assert_eq!(v.dtype(), Dtype::F32, "{name}");
            let h: Vec<u8> = v
                .data()
                .chunks_exact(4)
                .flat_map(|c| {
                    let x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    half::f16::from_f32(x).to_le_bytes()
                })
                .collect();
            (name, v.shape().to_vec(), h)
        })
        .collect();
    let views: Vec<(String, TensorView)> = halves
        .iter()
        .map(|(n, s, h)| {
            (
                n.clone(),
                TensorView::new(Dtype::F16, s.clone(), h).unwrap(),
            )
        })
        .collect();
    let f16 = safetensors::serialize(views, None).unwrap();
    assert!(f16.len() < bytes.len() / 100 * 51, "F16 halves the file");
    let g = gpu();
    let full = Matcher::new(&g, &weights(), MatcherConfig::default()).unwrap();
    let half = Matcher::new(
        &g,
        &Weights::from_bytes(&f16).unwrap(),
        MatcherConfig::default(),
    )
    .unwrap();
    for name in [
        "disk_synth_tiny_32",
        "disk_synth_easy_256",
        "disk_synth_hard_256",
    ] {
        let p = Pair::load(&fixture(name));
        let (a, b) = (p.features(0), p.features(1));
        let want = full.match_features(&a, &b).unwrap();
        let got = half.match_features(&a, &b).unwrap();
        assert_eq!(got.matches0, want.matches0, "{name}: matches0");
        assert_eq!(got.matches1, want.matches1, "{name}: matches1");
        assert_eq!(got.stop_layer, want.stop_layer, "{name}: stop layer");
        assert_eq!(
            (got.prune0, got.prune1),
            (want.prune0, want.prune1),
            "{name}: pruning"
        );
        // The weights' rounding moves scores by up to 1.2e-2 (the hard pair), never a match.
        let (e, _) = common::max_abs_diff(&got.scores0, &want.scores0);
        assert!(e < 2e-2, "{name}: scores differ by {e}");
    }
}

/// A device whose limits are below what the kernels need (as a browser's WebGPU defaults or a
/// small GPU may be) is refused when the matcher is built, naming the kernel and the limit.
#[test]
fn limits_too_small_are_named() {
    let adapter = adapter();
    let small = [
        (
            wgpu::Limits {
                max_compute_invocations_per_workgroup: 128,
                ..adapter.limits()
            },
            "invocations per workgroup",
        ),
        (
            wgpu::Limits {
                max_storage_buffers_per_shader_stage: 4,
                ..adapter.limits()
            },
            "storage buffers",
        ),
    ];
    for (limits, what) in small {
        let g = device_of(&adapter, limits);
        match Matcher::new(&g, &weights(), MatcherConfig::default()) {
            Err(lightglue_wgpu::Error::Limits(e)) => {
                assert!(e.contains(what) && e.contains("kernel `"), "{e}")
            }
            Err(e) => panic!("{what}: expected Error::Limits, got {e}"),
            Ok(_) => panic!("{what}: a device below the kernels' limits was accepted"),
        }
    }
}
