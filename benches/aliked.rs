//! ALIKED extraction benchmark, each model beside DISK and SuperPoint in the same run (SuperPoint
//! with the seeded weights of `tests/fixtures/superpoint_extract_small.safetensors`: the
//! released ones are not reachable here; the same shapes take the same time), at 640×480 and
//! 1024×768 (no resize; 2048 keypoints at most): median wall time, GPU time per stage,
//! workspace memory. Writes `target/bench/aliked.json` and the images it used
//! (`target/bench/aliked_WxH.png`), on which `tools/bench_aliked_reference.py` times the
//! official models on the same CPU cores; `tools/bench_aliked.sh` runs both and prints the
//! table.
//!
//! ```sh
//! cargo bench --bench aliked                      # all four models, DISK and SuperPoint
//! LGW_BENCH_MODELS=aliked-n16,disk cargo bench --bench aliked
//! ```

use std::time::{Duration, Instant};

#[path = "support/cost.rs"]
#[allow(dead_code)]
mod cost;
#[path = "../tests/common/seeded.rs"]
mod seeded;

use lightglue_wgpu::extract::{self, ExtractOptions, Extractor, ExtractorKind};
use lightglue_wgpu::{GpuContext, TensorFile};

fn main() {
    let reps: usize = std::env::var("LGW_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let kinds: Vec<ExtractorKind> = match std::env::var("LGW_BENCH_MODELS") {
        Ok(s) => s.split(',').map(|n| n.trim().parse().unwrap()).collect(),
        Err(_) => ExtractorKind::ALL.to_vec(),
    };
    let sizes: Vec<(u32, u32)> = match std::env::var("LGW_BENCH_SIZES") {
        Ok(s) => s
            .split(',')
            .map(|wh| {
                let (w, h) = wh.split_once('x').expect("sizes: WxH,WxH");
                (w.parse().unwrap(), h.parse().unwrap())
            })
            .collect(),
        Err(_) => vec![(640, 480), (1024, 768)],
    };
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    let root = env!("CARGO_MANIFEST_DIR");
    let photo = image::open(format!("{root}/assets/sacre_coeur1.jpg")).unwrap();
    println!(
        "adapter: {} ({:?}), driver {}",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().driver
    );
    let dir = std::path::Path::new(root).join("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    // The official models read the same pixels (tools/bench_aliked_reference.py).
    for &(w, h) in &sizes {
        let img = photo.resize_exact(w, h, image::imageops::FilterType::Triangle);
        img.save(dir.join(format!("aliked_{w}x{h}.png"))).unwrap();
    }
    let mut rows = Vec::new();
    for kind in kinds {
        let ex = match kind {
            ExtractorKind::SuperPoint => seeded_superpoint(&gpu, root),
            _ => extract::pretrained(&gpu, kind).unwrap(),
        };
        for &(w, h) in &sizes {
            let img = photo.resize_exact(w, h, image::imageops::FilterType::Triangle);
            let options = ExtractOptions {
                max_keypoints: Some(2048),
                resize: None,
                detection_threshold: None,
            };
            let k = ex.extract(&img, &options).unwrap(); // warm-up: workspace
            let mut times: Vec<Duration> = (0..reps)
                .map(|_| {
                    let t = Instant::now();
                    ex.extract(&img, &options).unwrap();
                    t.elapsed()
                })
                .collect();
            times.sort();
            let median = times[times.len() / 2];
            let (prof, bytes) = profile(ex.as_ref(), &img, &options);
            let gpu_total: f64 = prof.iter().map(|v| v.1).sum();
            println!(
                "{kind} {w}×{h}: {:.1} ms median of {reps}, {} keypoints, GPU {gpu_total:.1} ms, workspace {:.1} MiB",
                median.as_secs_f64() * 1e3,
                k.len(),
                bytes as f64 / (1 << 20) as f64
            );
            for (stage, ms, passes) in &prof {
                println!("      {stage:<22} {ms:>8.1} ms  ({passes} passes)");
            }
            rows.push(serde_json::json!({
                "extractor": kind.name(), "size": [w, h], "median_ms": median.as_secs_f64() * 1e3,
                "reps": reps, "keypoints": k.len(),
                "gpu_ms": prof.iter().map(|(k, v, _)| (k.to_string(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
                "workspace_bytes": bytes,
            }));
        }
    }
    let report = serde_json::json!({
        "adapter": gpu.adapter().name, "driver": gpu.adapter().driver, "cases": rows,
        "gpu_estimate": estimate(&sizes),
    });
    std::fs::write(
        dir.join("aliked.json"),
        serde_json::to_string_pretty(&report).unwrap(),
    )
    .unwrap();
}

/// SuperPoint with the parity fixtures' seeded weights (tools/reference_superpoint.py times
/// the official code with the same ones).
fn seeded_superpoint(gpu: &GpuContext, root: &str) -> Box<dyn Extractor> {
    let fx = format!("{root}/tests/fixtures/superpoint_extract_small.safetensors");
    let fx = TensorFile::open(fx).unwrap();
    let recipe = fx.metadata("seeded_weights").expect("the fixture's recipe");
    let file = TensorFile::from_bytes(&seeded::safetensors(recipe, &[]), "seeded").unwrap();
    extract::from_tensors(gpu, ExtractorKind::SuperPoint, &file).unwrap()
}

/// GPU time per stage of one extraction, and the workspace's bytes.
fn profile(
    ex: &dyn Extractor,
    img: &image::DynamicImage,
    options: &ExtractOptions,
) -> (Vec<(String, f64, u32)>, u64) {
    ex.set_profiling(true);
    ex.extract(img, options).unwrap();
    let rows = ex
        .profile_ms()
        .iter()
        .map(|(k, v)| (k.to_string(), v.0, v.1))
        .collect();
    ex.set_profiling(false);
    (rows, ex.workspace_bytes())
}

/// The cost model's estimate of each ALIKED model on the two GPU classes (from the shapes, not
/// a measurement), at 2048 keypoints and ~4 µs per dispatch (about 60).
fn estimate(sizes: &[(u32, u32)]) -> serde_json::Value {
    use lightglue_wgpu::AlikedModel;
    let mut out = Vec::new();
    for m in AlikedModel::ALL {
        let wd = m.widths();
        let a = cost::AlikedWidths {
            c: wd.c.map(|v| v as f64),
            dim: wd.dim as f64,
            m: wd.m as f64,
        };
        for &(w, h) in sizes {
            let (pw, ph) = (w.next_multiple_of(32) as f64, h.next_multiple_of(32) as f64);
            let ks = cost::aliked(a, pw, ph, 2048.0);
            let gflop: f64 = ks.iter().map(|k| k.flops).sum::<f64>() / 1e9;
            let mib: f64 = ks.iter().map(|k| k.bytes).sum::<f64>() / (1 << 20) as f64;
            let mut est = serde_json::Map::new();
            let mut line = format!(
                "model, {} {w}×{h}: {gflop:.2} GFLOP, {mib:.0} MiB;",
                m.name()
            );
            for g in cost::GPUS {
                let t: f64 = ks
                    .iter()
                    .map(|k| cost::seconds(false, k, &g, 0.0))
                    .sum::<f64>()
                    + 60.0 * 4e-6;
                line += &format!(" {}: {:.1} ms", g.name, t * 1e3);
                est.insert(g.name.to_string(), serde_json::json!(t * 1e3));
            }
            println!("{line}");
            out.push(serde_json::json!({"extractor": m.name(), "size": [w, h], "gflop": gflop, "estimate_ms": est}));
        }
    }
    serde_json::Value::Array(out)
}
