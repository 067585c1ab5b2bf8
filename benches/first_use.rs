//! First use on a cold driver cache: how long each pipeline of DISK, ALIKED and of the matcher takes
//! to create and to compile (its first dispatch, where lavapipe compiles), summed per kernel
//! family (shader file). Writes `target/bench/first_use.json`.
//!
//! ```sh
//! cargo bench --bench first_use                       # the system's driver (Mesa 25 here)
//! old=$(bash tools/install_mesa.sh --old target/mesa-22.3.6)
//! VK_DRIVER_FILES=$old VK_ICD_FILENAMES=$old cargo bench --bench first_use   # Mesa 22.3.6
//! ```
//!
//! Mesa's shader cache is turned off for the process (`MESA_SHADER_CACHE_DISABLE=true`, set
//! before the driver loads) and wgpu's pipeline cache file is not used, so every number is a
//! cold compile, as on a new machine. `LGW_BENCH_KERNELS=cpu,gpu` (default: `auto`, what the
//! adapter gets) also builds the other kernel set, each on a device of its own.

use std::collections::BTreeMap;
use std::time::Instant;

use lightglue_wgpu::gpu::{ContextOptions, PipelineTiming};
use lightglue_wgpu::{Disk, GpuContext, KernelChoice, Matcher, MatcherConfig};

#[path = "../tests/common/mod.rs"]
mod common;

fn context() -> GpuContext {
    pollster::block_on(GpuContext::new_async(ContextOptions {
        pipeline_cache_dir: Some("".into()),
        ..Default::default()
    }))
    .expect("no adapter: apt-get install mesa-vulkan-drivers")
}

/// Seconds per family: (pipelines, create, first dispatch).
fn families(timings: &[PipelineTiming]) -> BTreeMap<String, (usize, f64, f64)> {
    let mut out: BTreeMap<String, (usize, f64, f64)> = BTreeMap::new();
    for t in timings {
        let family = t.name.split(':').next().unwrap_or(&t.name);
        let family = family
            .trim_start_matches("shaders/")
            .trim_end_matches(".wgsl");
        let e = out.entry(family.to_string()).or_default();
        e.0 += 1;
        e.1 += t.create.as_secs_f64();
        e.2 += t.first_dispatch.unwrap_or_default().as_secs_f64();
    }
    out
}

fn report(what: &str, built_s: f64, timings: &[PipelineTiming]) -> serde_json::Value {
    let total: f64 = timings.iter().map(|t| t.total().as_secs_f64()).sum();
    println!(
        "{what}: built in {built_s:.1} s, {} pipelines, {total:.1} s creating and compiling",
        timings.len()
    );
    println!(
        "  {:<28} {:>4} {:>9} {:>9}",
        "family", "n", "create s", "compile s"
    );
    let fams = families(timings);
    for (f, (n, c, d)) in &fams {
        println!("  {f:<28} {n:>4} {c:>9.2} {d:>9.2}");
    }
    let mut slow: Vec<&PipelineTiming> = timings.iter().collect();
    slow.sort_by_key(|t| std::cmp::Reverse(t.total()));
    println!("  slowest:");
    for t in slow.iter().take(5) {
        println!("    {:>7.2} s  {}", t.total().as_secs_f64(), t.name);
    }
    serde_json::json!({
        "what": what,
        "built_s": built_s,
        "compile_s": total,
        "families": fams.iter().map(|(f, (n, c, d))| serde_json::json!({
            "family": f, "pipelines": n, "create_s": c, "first_dispatch_s": d,
        })).collect::<Vec<_>>(),
        "pipelines": timings.iter().map(|t| serde_json::json!({
            "name": t.name,
            "create_s": t.create.as_secs_f64(),
            "first_dispatch_s": t.first_dispatch.map(|d| d.as_secs_f64()),
        })).collect::<Vec<_>>(),
    })
}

fn main() {
    // Before the driver loads: Mesa reads it when the device is created.
    std::env::set_var("MESA_SHADER_CACHE_DISABLE", "true");
    let kernels: Vec<KernelChoice> = std::env::var("LGW_BENCH_KERNELS")
        .unwrap_or_else(|_| "auto".into())
        .split(',')
        .map(|k| k.parse().expect("LGW_BENCH_KERNELS: auto, gpu or cpu"))
        .collect();
    let weights = common::disk_lightglue();
    let mut rows = Vec::new();

    let gpu = context();
    let adapter = gpu.adapter().clone();
    println!(
        "adapter: {} ({:?}), driver {}; Mesa's shader cache off",
        adapter.name, adapter.backend, adapter.driver
    );
    let t = Instant::now();
    let disk = Disk::depth(&gpu).expect("DISK weights (tools/fetch_weights.sh)");
    rows.push(report(
        "DISK",
        t.elapsed().as_secs_f64(),
        &gpu.pipelines().timings(),
    ));
    drop(disk);

    // ALIKED on a device of its own (its models share the kernels: one is enough).
    let gpu = context();
    let t = Instant::now();
    let aliked = lightglue_wgpu::Aliked::pretrained(&gpu, lightglue_wgpu::AlikedModel::N16)
        .expect("ALIKED weights (tools/fetch_weights.sh)");
    rows.push(report(
        "ALIKED",
        t.elapsed().as_secs_f64(),
        &gpu.pipelines().timings(),
    ));
    drop(aliked);

    for choice in kernels {
        // A device of its own: nothing compiled for DISK (or the other set) is reused.
        let gpu = context();
        let t = Instant::now();
        let config = MatcherConfig::default().with_kernels(choice);
        let matcher = Matcher::new(&gpu, &weights, config).expect("matcher");
        let what = format!("matcher ({} kernels)", matcher.kernels().name());
        rows.push(report(
            &what,
            t.elapsed().as_secs_f64(),
            &gpu.pipelines().timings(),
        ));
    }

    let report = serde_json::json!({
        "adapter": adapter.name,
        "driver": adapter.driver,
        "rows": rows,
    });
    let dir = common::path("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("first_use.json");
    std::fs::write(&file, serde_json::to_string_pretty(&report).unwrap()).unwrap();
    println!("wrote {}", file.display());
}
