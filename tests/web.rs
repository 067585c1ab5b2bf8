//! The matcher in a browser (WebGPU, wasm32): the official matches, stop layer and pruning on
//! the small fixtures, and bad input as errors. Run by `tools/web_test.sh` (headless Chromium
//! through `wasm-bindgen-test-runner`); natively this file is empty.
#![cfg(target_arch = "wasm32")]

use lightglue_wgpu::{
    ContextOptions, Error, Features, GpuContext, KernelChoice, Matcher, MatcherConfig, TensorFile,
    Weights,
};
use wasm_bindgen_test::{wasm_bindgen_test, wasm_bindgen_test_configure};

#[path = "common/pair.rs"]
mod pair;
use pair::Pair;

wasm_bindgen_test_configure!(run_in_browser);

/// The released DISK LightGlue weights, put there by tools/web_test.sh (a browser has no
/// weights cache to read).
const WEIGHTS: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/target/web/disk_lightglue.safetensors"
));
const TINY: &[u8] = include_bytes!("fixtures/disk_synth_tiny_32.safetensors");
/// The small fixtures: an easy and a hard pair (stop layers 2 and 7, points pruned).
const PAIRS: [(&str, &[u8]); 3] = [
    ("disk_synth_tiny_32", TINY),
    (
        "disk_synth_easy_256",
        include_bytes!("fixtures/disk_synth_easy_256.safetensors"),
    ),
    (
        "disk_synth_hard_256",
        include_bytes!("fixtures/disk_synth_hard_256.safetensors"),
    ),
];

async fn gpu() -> GpuContext {
    GpuContext::new_async(ContextOptions::default())
        .await
        .unwrap_or_else(|e| {
            panic!("no WebGPU adapter: {e} (Chromium needs --enable-unsafe-webgpu)")
        })
}

fn ints(f: &TensorFile, name: &str) -> Vec<i32> {
    f.i32(name).unwrap().1
}

#[wasm_bindgen_test]
async fn small_fixtures_give_the_official_matches_on_both_kernel_sets() {
    let gpu = gpu().await;
    web_sys_log(&format!("adapter: {:?}", gpu.adapter()));
    let weights = Weights::from_bytes(WEIGHTS).unwrap();
    for kernels in [KernelChoice::Tiled, KernelChoice::PerPoint] {
        let cfg = MatcherConfig::default().with_kernels(kernels);
        let m = Matcher::new(&gpu, &weights, cfg).unwrap();
        for (name, bytes) in PAIRS {
            let f = TensorFile::from_bytes(bytes, name).unwrap();
            let p = Pair::load(&f);
            let got = m
                .match_features_async(&p.features(0), &p.features(1))
                .await
                .unwrap();
            let what = format!("{name} on {:?}", m.kernels());
            let stop = ints(&f, "adaptive.stop")[0];
            assert_eq!(got.stop_layer as i32, stop, "{what}: stop layer");
            assert_eq!(
                got.matches0,
                ints(&f, "adaptive.matches0"),
                "{what}: matches0"
            );
            assert_eq!(
                got.matches1,
                ints(&f, "adaptive.matches1"),
                "{what}: matches1"
            );
            let prune = |n: &str| ints(&f, n).iter().map(|&v| v as u32).collect::<Vec<_>>();
            assert_eq!(got.prune0, prune("adaptive.prune0"), "{what}: prune0");
            assert_eq!(got.prune1, prune("adaptive.prune1"), "{what}: prune1");
            let s = f.f32("adaptive.mscores0").unwrap().data;
            let worst = got
                .scores0
                .iter()
                .zip(&s)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            // Natively (tests/matcher.rs) within 1e-3. WGSL lets exp() err by 3 + 2|x| ULP and
            // SwiftShader takes that room: 2.25e-3 on the hard pair's 7 tiled layers, with the
            // same matches, stop layer and pruning.
            assert!(worst < 3e-3, "{what}: scores0 differ by {worst}");
            web_sys_log(&format!(
                "{what}: {} matches, stop {}",
                got.matches.len(),
                got.stop_layer
            ));
        }
    }
}

#[wasm_bindgen_test]
async fn bad_inputs_are_errors() {
    let gpu = gpu().await;
    let weights = Weights::from_bytes(WEIGHTS).unwrap();
    let m = Matcher::new(&gpu, &weights, MatcherConfig::default()).unwrap();
    let f = TensorFile::from_bytes(TINY, "disk_synth_tiny_32").unwrap();
    let p = Pair::load(&f);
    // Descriptors of the wrong width.
    let short = Features::new(&p.kpts[0], &p.desc[0][..p.desc[0].len() / 2], p.size[0]);
    let e = m.match_features_async(&short, &p.features(1)).await;
    assert!(matches!(e, Err(Error::InvalidInput(_))), "{e:?}");
    // A NaN keypoint.
    let mut k = p.kpts[0].clone();
    k[3][0] = f32::NAN;
    let nan = Features::new(&k, &p.desc[0], p.size[0]);
    let e = m.match_features_async(&nan, &p.features(1)).await;
    assert!(matches!(e, Err(Error::InvalidInput(_))), "{e:?}");
    // Not a weights file.
    assert!(Weights::from_bytes(b"not safetensors").is_err());
    // An empty side: no match, no GPU work.
    let none = Features::new(&[], &[], p.size[0]);
    let got = m.match_features_async(&none, &p.features(1)).await.unwrap();
    assert!(got.matches.is_empty());
}

fn web_sys_log(s: &str) {
    wasm_bindgen_test::console_log!("{s}");
}
