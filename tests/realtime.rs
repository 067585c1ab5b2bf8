//! The real-time path: matches written into caller-visible GPU buffers equal the read-back
//! matches, straight from both extractors' GPU features, and a frame loop that polls its
//! work starts no thread of ours.
//!
//! The tests share one device of their own with `set_caller_polls` on (a flag every clone of
//! a context shares), and run one at a time so that the thread count is this test's.

mod common;

use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

use common::{fixture, path, Pair};
use lightglue_wgpu::{
    Aliked, AlikedModel, Disk, Error, ExtractOptions, Extractor, GpuContext, GpuFeatures,
    GpuMatches, KernelChoice, Matcher, MatcherConfig, Pending,
};

/// The device, its matchers (both kernel sets), and the lock that runs the tests one by one.
struct Rig {
    gpu: GpuContext,
    tiled: Arc<Matcher>,
    per_point: Arc<Matcher>,
}

fn rig() -> (MutexGuard<'static, ()>, &'static Rig) {
    static LOCK: Mutex<()> = Mutex::new(());
    static RIG: OnceLock<Rig> = OnceLock::new();
    let guard = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let rig = RIG.get_or_init(|| {
        let gpu = GpuContext::new().unwrap_or_else(|e| {
            panic!(
                "GPU tests need a wgpu adapter: {e}\nInstall Mesa's software Vulkan driver \
                 (lavapipe): apt-get install mesa-vulkan-drivers"
            )
        });
        gpu.set_caller_polls(true);
        let w = common::disk_lightglue();
        let m =
            |k| Arc::new(Matcher::new(&gpu, &w, MatcherConfig::default().with_kernels(k)).unwrap());
        Rig {
            tiled: m(KernelChoice::Tiled),
            per_point: m(KernelChoice::PerPoint),
            gpu,
        }
    });
    (guard, rig)
}

/// A fixture's features in GPU buffers of their own.
fn upload(gpu: &GpuContext, p: &Pair, i: usize) -> GpuFeatures {
    let flat: Vec<f32> = p.kpts[i].iter().flatten().copied().collect();
    GpuFeatures {
        keypoints: gpu.upload("k", &flat).unwrap(),
        descriptors: gpu.upload("d", &p.desc[i]).unwrap(),
        scores: None,
        descriptor_dim: p.desc[i].len() / p.kpts[i].len().max(1),
        count: p.kpts[i].len(),
        image_size: p.size[i],
    }
}

/// Runs `task` to completion the way a frame loop does: one poll per "frame", never blocking.
fn drive<T>(mut task: Pending<'_, T>) -> T {
    loop {
        if let Some(v) = task.poll() {
            return v;
        }
        std::thread::sleep(std::time::Duration::from_micros(500));
    }
}

/// The list written on the GPU is the read-back result's `matches` and `scores`, in order and
/// to the bit, and the draw block holds one instance per match; with the blocking call and
/// with the frame-loop future, on both kernel sets.
#[track_caller]
fn assert_list_is_the_readback(m: &Matcher, f: [&GpuFeatures; 2], what: &str) {
    let g = m.gpu();
    let want = m.match_gpu_features(f[0], f[1]).unwrap();
    let out = GpuMatches::new(g, f[0].count.min(f[1].count), 6).unwrap();
    let info = m.match_gpu_features_into(f[0], f[1], &out).unwrap();
    assert_eq!(info.stop_layer, want.stop_layer, "{what}: stop layer");
    assert_eq!(info.points, [f[0].count, f[1].count]);
    let (pairs, scores) = out.read(g).unwrap();
    assert_eq!(pairs, want.matches, "{what}: matches");
    let bits = |s: &[f32]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&scores), bits(&want.scores), "{what}: scores");
    let draw: Vec<u32> = g.read(&out.draw, 0, 8).unwrap();
    let n = want.matches.len() as u32;
    assert_eq!(draw, [6, n, 0, 0, n, 0, 0, 0], "{what}: draw block");

    out.clear(g);
    let polled = drive(Pending::new(
        m.match_gpu_features_into_async(f[0], f[1], &out),
    ))
    .unwrap();
    assert_eq!(
        polled.stop_layer, want.stop_layer,
        "{what}: polled stop layer"
    );
    assert_eq!(
        out.read(g).unwrap().0,
        want.matches,
        "{what}: polled matches"
    );
}

#[test]
fn match_list_equals_the_readback_on_the_fixtures() {
    let (_one, r) = rig();
    for name in [
        "disk_synth_tiny_32",
        "disk_synth_easy_256",
        "disk_synth_hard_256",
    ] {
        let p = Pair::load(&fixture(name));
        let f = [upload(&r.gpu, &p, 0), upload(&r.gpu, &p, 1)];
        for (set, m) in [("tiled", &r.tiled), ("per_point", &r.per_point)] {
            assert_list_is_the_readback(m, [&f[0], &f[1]], &format!("{name} on {set}"));
        }
    }
}

/// Both extractors' GPU features go to the matcher and the list with nothing read back but
/// the keypoint counts: DISK with the DISK matcher, ALIKED with the ALIKED one.
#[test]
fn extractors_feed_the_match_list_on_the_gpu() {
    let (_one, r) = rig();
    let frames: Vec<_> = ["assets/DSC_0410.JPG", "assets/DSC_0411.JPG"]
        .iter()
        .map(|p| {
            image::open(path(p))
                .unwrap()
                .resize_exact(160, 120, image::imageops::Triangle)
        })
        .collect();
    let options = ExtractOptions {
        max_keypoints: Some(128),
        resize: None,
        detection_threshold: None,
    };
    let disk = Disk::depth(&r.gpu).unwrap();
    let aliked = Aliked::pretrained(&r.gpu, AlikedModel::N16).unwrap();
    let aliked_matcher = Matcher::new(
        &r.gpu,
        &common::aliked_lightglue(),
        MatcherConfig::default(),
    )
    .unwrap();
    let sets: [(&dyn Extractor, &Matcher); 2] = [(&disk, &r.tiled), (&aliked, &aliked_matcher)];
    for (ex, m) in sets {
        let f: Vec<GpuFeatures> = frames
            .iter()
            .map(|im| {
                drive(Pending::new(async {
                    let rgb = im.to_rgb8();
                    ex.extract_gpu_rgb8_async(rgb.as_raw(), rgb.width(), rgb.height(), &options)
                        .await
                }))
                .unwrap()
            })
            .collect();
        assert!(
            f[0].count > 32 && f[1].count > 32,
            "{:?}: too few keypoints",
            ex.kind()
        );
        assert_list_is_the_readback(m, [&f[0], &f[1]], ex.kind().name());
    }
}

/// With the caller driving the device, polling a match to completion starts no thread: the
/// process's thread count stays what it was (`/proc/self/status`).
#[test]
fn a_polled_match_starts_no_thread() {
    let (_one, r) = rig();
    let p = Pair::load(&fixture("disk_synth_easy_256"));
    let f = [upload(&r.gpu, &p, 0), upload(&r.gpu, &p, 1)];
    let out = GpuMatches::new(&r.gpu, 256, 2).unwrap();
    let run = || Pending::new(r.tiled.match_gpu_features_into_async(&f[0], &f[1], &out));
    drive(run()).unwrap();
    let threads = || -> usize {
        let s = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = s.lines().find(|l| l.starts_with("Threads:")).unwrap();
        line[8..].trim().parse().unwrap()
    };
    let before = threads();
    let mut task = run();
    let mut most = before;
    let mut polls = 0;
    while task.poll().is_none() {
        most = most.max(threads());
        polls += 1;
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    // lavapipe runs a submission inside `queue.submit`, so there the counts are ready at the
    // first poll (polls = 0); on a GPU the future waits here, and no thread may wait for it.
    assert_eq!(
        most, before,
        "threads while the match was polled ({polls} polls)"
    );
}

#[test]
fn bad_lists_and_empty_inputs() {
    let (_one, r) = rig();
    let p = Pair::load(&fixture("disk_synth_tiny_32"));
    let f = [upload(&r.gpu, &p, 0), upload(&r.gpu, &p, 1)];
    // Too small for min(m, n) matches: an error before any GPU work.
    let small = GpuMatches::new(&r.gpu, 31, 2).unwrap();
    let e = r.tiled.match_gpu_features_into(&f[0], &f[1], &small);
    assert!(matches!(e, Err(Error::InvalidInput(_))), "{e:?}");
    // An image without points: no match, and the draw block says so.
    let out = GpuMatches::new(&r.gpu, 32, 2).unwrap();
    r.tiled.match_gpu_features_into(&f[0], &f[1], &out).unwrap();
    assert!(r.gpu.read::<u32>(&out.draw, 4, 1).unwrap()[0] > 0);
    let none = GpuFeatures {
        count: 0,
        ..f[1].clone()
    };
    let info = r.tiled.match_gpu_features_into(&f[0], &none, &out).unwrap();
    assert_eq!(info.stop_layer, 0);
    assert_eq!(
        r.gpu.read::<u32>(&out.draw, 0, 8).unwrap(),
        [2, 0, 0, 0, 0, 0, 0, 0]
    );
    // Features of another model's width.
    let wide = GpuFeatures {
        descriptor_dim: 64,
        ..f[0].clone()
    };
    let e = r.tiled.match_gpu_features_into(&wide, &f[1], &out);
    assert!(matches!(e, Err(Error::InvalidInput(_))), "{e:?}");
}
