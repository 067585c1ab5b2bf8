//! DISK extraction benchmark at 640×480 and 1024×768 (no resize, 2048 keypoints): median
//! wall time, GPU time per stage, workspace memory. Writes `target/bench/disk.json`.
//!
//! ```sh
//! cargo bench --bench disk
//! ```
//! A custom harness for the same reason as `benches/matcher.rs`: seconds per extraction on
//! lavapipe.

use std::time::{Duration, Instant};

use lightglue_wgpu::extract::Extractor;
use lightglue_wgpu::{Disk, DiskConfig, ExtractWith, GpuContext};

fn main() {
    let reps: usize = std::env::var("LGW_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    let root = env!("CARGO_MANIFEST_DIR");
    let disk = Disk::depth(&gpu).unwrap();
    let photo = image::open(format!("{root}/assets/sacre_coeur1.jpg")).unwrap();
    println!(
        "adapter: {} ({:?}), driver {}",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().driver
    );
    let mut rows = Vec::new();
    for (w, h) in [(640u32, 480u32), (1024, 768)] {
        let img = photo.resize_exact(w, h, image::imageops::FilterType::Triangle);
        let cfg = DiskConfig {
            resize: None,
            ..DiskConfig::default()
        };
        disk.set_profiling(false);
        let k = disk.extract_with(&img, &cfg).unwrap(); // warm-up: shader compilation, workspace
        let mut times: Vec<Duration> = (0..reps)
            .map(|_| {
                let t = Instant::now();
                disk.extract_with(&img, &cfg).unwrap();
                t.elapsed()
            })
            .collect();
        times.sort();
        let median = times[times.len() / 2];
        disk.set_profiling(true);
        disk.extract_with(&img, &cfg).unwrap();
        let prof = disk.profile_ms();
        disk.set_profiling(false);
        let gpu_total: f64 = prof.values().map(|v| v.0).sum();
        println!(
            "DISK {w}×{h}: {:.1} ms median of {reps}, {} keypoints, GPU {gpu_total:.1} ms, workspace {:.1} MiB",
            median.as_secs_f64() * 1e3,
            k.len(),
            disk.workspace_bytes() as f64 / (1 << 20) as f64
        );
        for (stage, (ms, passes)) in &prof {
            println!("      {stage:<20} {ms:>8.1} ms  ({passes} passes)");
        }
        rows.push(serde_json::json!({
            "size": [w, h], "median_ms": median.as_secs_f64() * 1e3, "reps": reps,
            "keypoints": k.len(), "gpu_ms": prof.iter().map(|(k, v)| (k.to_string(), v.0)).collect::<std::collections::BTreeMap<_, _>>(),
            "workspace_bytes": disk.workspace_bytes(),
        }));
    }
    let dir = std::path::Path::new(root).join("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    let report = serde_json::json!({"adapter": gpu.adapter().name, "driver": gpu.adapter().driver, "cases": rows});
    std::fs::write(
        dir.join("disk.json"),
        serde_json::to_string_pretty(&report).unwrap(),
    )
    .unwrap();
}
