//! The matcher on the small fixtures (`tests/fixtures/disk_synth_*`), both kernel sets, on
//! this machine's adapter: the native side of `tests/web/bench.mjs` (the same pairs in a
//! browser). Median of `LGW_BENCH_REPS` (3) after one warm-up; writes
//! `target/bench/fixtures.json`.
//!
//! ```sh
//! cargo bench --bench fixtures
//! ```

use std::time::Instant;

#[path = "../tests/common/pair.rs"]
mod pair;

use lightglue_wgpu::{GpuContext, KernelChoice, Matcher, MatcherConfig, TensorFile, Weights};

fn main() {
    let reps: usize = std::env::var("LGW_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    println!(
        "adapter: {} ({:?}), driver {}",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().driver
    );
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let weights = Weights::disk().expect("the DISK LightGlue weights (tools/fetch_weights.sh)");
    let mut rows = Vec::new();
    for kernels in [KernelChoice::Tiled, KernelChoice::PerPoint] {
        let m = Matcher::new(
            &gpu,
            &weights,
            MatcherConfig::default().with_kernels(kernels),
        )
        .unwrap();
        for name in [
            "disk_synth_tiny_32",
            "disk_synth_easy_256",
            "disk_synth_hard_256",
        ] {
            let f =
                TensorFile::open(root.join(format!("tests/fixtures/{name}.safetensors"))).unwrap();
            let p = pair::Pair::load(&f);
            let (f0, f1) = (p.features(0), p.features(1));
            let mut ms: Vec<f64> = (0..=reps)
                .map(|_| {
                    let t = Instant::now();
                    m.match_features(&f0, &f1).unwrap();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let warm_up = ms.remove(0);
            ms.sort_by(f64::total_cmp);
            let median = ms[ms.len() / 2];
            let r = m.match_features(&f0, &f1).unwrap();
            println!(
                "{name} {:?}: {}×{} points, stop {}, {} matches, median {median:.0} ms of {reps} (warm-up {warm_up:.0} ms)",
                m.kernels(), p.kpts[0].len(), p.kpts[1].len(), r.stop_layer, r.matches.len()
            );
            rows.push(serde_json::json!({
                "fixture": name, "kernels": format!("{:?}", m.kernels()), "median_ms": median,
                "warm_up_ms": warm_up, "stop_layer": r.stop_layer, "matches": r.matches.len(),
            }));
        }
    }
    let dir = root.join("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    let report = serde_json::json!({"adapter": gpu.adapter().name, "reps": reps, "cases": rows});
    std::fs::write(
        dir.join("fixtures.json"),
        serde_json::to_string_pretty(&report).unwrap(),
    )
    .unwrap();
}
