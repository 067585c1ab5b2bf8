//! Matcher benchmark: time, FLOPs, GFLOP/s, GPU time per stage, readback share, memory, and
//! the sgemm ceiling of this adapter at the model's shapes, all in one run.
//!
//! ```sh
//! cargo bench --bench matcher                          # all cases
//! LGW_BENCH_SIZES=1024,2048 LGW_BENCH_REPS=3 LGW_BENCH_KERNELS=cpu,gpu,gpu-f16 cargo bench --bench matcher
//! ```
//! Both kernel variants run side by side by default (`LGW_BENCH_KERNELS`); `gpu-f16` adds the
//! gpu kernels with f16 activations (`Precision::F16`), skipped where the device has no
//! SHADER_F16. Each JSON row names its `kernels` and `precision`. `LGW_BENCH_PROFILE=0` skips
//! the run with GPU timestamps (per-stage times; as long as the timed runs on lavapipe).
//! Writes `target/bench/matcher.json` (read by `tools/bench_compare.sh`) and prints a table.
//!
//! `LGW_BENCH_BATCH=1,4,16,64` runs batches instead ([`Matcher::match_batch`]): per size of
//! `LGW_BENCH_SIZES` (512 and 1024 by default there) and kernel set, B pairs (the case's pair,
//! each copy's descriptors perturbed differently so that the pairs stop and prune apart),
//! timed beside the same B pairs matched one at a time; rows carry `batch`, `pairs_per_s`,
//! the dispatches and passes per layer, and the cost model's GPU estimate for that batch.
//!
//! A custom harness rather than criterion: one 2048-point forward takes most of a minute on
//! lavapipe, and criterion's minimum of 10 samples per case would take hours; the median of a
//! few repetitions after a warm-up is reported instead.

use std::time::{Duration, Instant};

use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::matcher::kernels::linear::{LinearKernel, Product};
use lightglue_wgpu::matcher::kernels::MatView;
use lightglue_wgpu::{
    Features, GpuContext, KernelChoice, Matcher, MatcherConfig, Precision, Weights,
};

struct Case {
    name: String,
    source: &'static str,
    kpts: [Vec<[f32; 2]>; 2],
    desc: [Vec<f32>; 2],
    size: [[f32; 2]; 2],
}

// The tests' fixture helpers (paths relative to the crate root at run time, the inputs of a
// matcher fixture).
#[path = "../tests/common/mod.rs"]
mod common;
// The cost model's ALIKED half is the extractor bench's.
#[allow(dead_code)]
#[path = "support/cost.rs"]
mod cost;

fn fixture_case(file: &str, source: &'static str) -> Case {
    let pair = common::Pair::load(&common::fixture(file));
    Case {
        name: file.to_string(),
        source,
        kpts: pair.kpts,
        desc: pair.desc,
        size: pair.size,
    }
}

/// 4096 points per image: no real fixture has that many, so the difficult pair's 2048 are
/// doubled with a 1.5-pixel shift and descriptors perturbed and renormalised.
fn doubled(c: &Case) -> Case {
    let mut out = Case {
        name: format!("{}x2", c.name),
        source: "synthetic: sacre_coeur 2048 doubled (shifted, perturbed)",
        kpts: [Vec::new(), Vec::new()],
        desc: [Vec::new(), Vec::new()],
        size: c.size,
    };
    for i in 0..2 {
        out.kpts[i] = c.kpts[i]
            .iter()
            .copied()
            .chain(c.kpts[i].iter().map(|k| [k[0] + 1.5, k[1] + 1.5]))
            .collect();
        let mut d2 = c.desc[i].clone();
        for (j, row) in d2.chunks_mut(128).enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v += 0.05 * (((j * 131 + k * 17) % 97) as f32 / 97.0 - 0.5);
            }
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            row.iter_mut().for_each(|v| *v /= norm);
        }
        out.desc[i] = c.desc[i].iter().copied().chain(d2).collect();
    }
    out
}

/// FLOPs of the work done: per layer run, with the live points of that layer.
/// Projections and FFN are 2·rows·in·out; attention is 2·n_q·n_k·256 for the scores and
/// again for the values; cross-attention computes one similarity and two value products;
/// the assignment head is two projections and one similarity. Softmax, norms and
/// element-wise work are not counted (a few % at these sizes).
fn flops(points: &[[u32; 2]], final_points: [u32; 2], input: [usize; 2]) -> f64 {
    let d = 256.0;
    let lin = |rows: f64, i: f64, o: f64| 2.0 * rows * i * o;
    let ffn = |n: f64| lin(n, 2.0 * d, 2.0 * d) + lin(n, 2.0 * d, d);
    let mut total = lin((input[0] + input[1]) as f64, 128.0, d);
    for p in points {
        let (m, n) = (p[0] as f64, p[1] as f64);
        for x in [m, n] {
            total += lin(x, d, 3.0 * d) + 4.0 * x * x * d + lin(x, d, d) + ffn(x);
        }
        total += 3.0 * lin(m + n, d, d) + 3.0 * 2.0 * m * n * d + ffn(m) + ffn(n);
    }
    let (m, n) = (final_points[0] as f64, final_points[1] as f64);
    total + lin(m + n, d, d) + 2.0 * m * n * d
}

/// The cost model (`benches/support/cost.rs`) of both variants at 1024² and 2048², per
/// kernel, and the roofline estimate of a full 9-layer forward on two GPU classes. A model
/// from the shapes, not a measurement; returned as JSON for `target/bench/matcher.json`.
fn cost_model() -> serde_json::Value {
    use crate::cost;
    let mut out = Vec::new();
    for tiled in [false, true] {
        let variant = if tiled { "gpu" } else { "cpu" };
        for n in [1024.0, 2048.0] {
            let layer = cost::layer(tiled, n, n);
            let head = cost::assignment(tiled, n, n);
            println!("model, {variant} kernels, {n}×{n}: one full layer, then the assignment head");
            println!("      {:<44} {:>9} {:>10}", "kernel", "GFLOP", "MiB");
            for k in layer.iter().chain(&head) {
                println!(
                    "      {:<44} {:>9.2} {:>10.1}",
                    k.name,
                    k.flops / 1e9,
                    k.bytes / (1 << 20) as f64
                );
            }
            let dispatches = if tiled { 12.0 } else { 37.0 };
            let mut est = serde_json::Map::new();
            for g in cost::GPUS {
                // ~4 µs between dependent dispatches of one pass.
                let t: f64 = 9.0
                    * layer
                        .iter()
                        .map(|k| cost::seconds(tiled, k, &g, 0.0))
                        .sum::<f64>()
                    + head
                        .iter()
                        .map(|k| cost::seconds(tiled, k, &g, 0.0))
                        .sum::<f64>()
                    + 9.0 * dispatches * 4e-6;
                println!("      estimate, 9 layers, {}: {:.1} ms", g.name, t * 1e3);
                est.insert(g.name.to_string(), serde_json::json!(t * 1e3));
            }
            out.push(serde_json::json!({
                "kernels": variant, "points": n,
                "layer": layer.iter().map(|k| serde_json::json!({"kernel": k.name, "gflop": k.flops / 1e9, "bytes": k.bytes})).collect::<Vec<_>>(),
                "assignment": head.iter().map(|k| serde_json::json!({"kernel": k.name, "gflop": k.flops / 1e9, "bytes": k.bytes})).collect::<Vec<_>>(),
                "estimate_ms_full_forward": est,
            }));
        }
    }
    serde_json::Value::Array(out)
}

/// A value of `LGW_BENCH_KERNELS`: `cpu`, `gpu`, `auto`, or one of them with a precision
/// (`gpu-f16`).
fn bench_variant(s: &str) -> (KernelChoice, Precision) {
    let (k, p) = s.split_once('-').unwrap_or((s, "f32"));
    match (k.parse(), p.parse()) {
        (Ok(k), Ok(p)) => (k, p),
        (Err(e), _) | (_, Err(e)) => {
            panic!("LGW_BENCH_KERNELS `{s}`: {e} (e.g. cpu,gpu,gpu-f16)")
        }
    }
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// The product kernel alone at the model's shapes: GFLOP/s of the crate's best matmul.
fn sgemm_ceiling(gpu: &GpuContext, n: u32, tile: (u32, u32)) -> Vec<(String, f64)> {
    let k = LinearKernel::with_tile(gpu, tile).unwrap();
    let shapes = [
        (n, 256u32, 256u32, "N×256·256×256"),
        (n, 512, 512, "N×512·512×512"),
        (n, 64, n, "N×64·64×N"),
    ];
    let mut out = Vec::new();
    for (rows, inner, cols, label) in shapes {
        let x = gpu
            .upload("x", &vec![0.01f32; (rows * inner) as usize])
            .unwrap();
        let w = gpu
            .upload("w", &vec![0.02f32; (cols * inner) as usize])
            .unwrap();
        let y = gpu.storage("y", rows as u64 * cols as u64 * 4).unwrap();
        let mut binds = RecorderState::default();
        let run = |binds: &mut RecorderState| {
            let mut rec = Recorder::new(gpu, binds, "sgemm");
            k.record(
                &mut rec,
                &Product {
                    x: MatView::full(&x, inner),
                    w: MatView::full(&w, inner),
                    y: MatView::full(&y, cols),
                    rows,
                    out: cols,
                    heads: 1,
                    shift: (0, 0, 0),
                    scale: 1.0,
                    bias: None,
                    accumulate: false,
                },
            );
            rec.submit().unwrap();
            gpu.device()
                .poll(wgpu::PollType::wait_indefinitely())
                .unwrap();
        };
        run(&mut binds);
        let times: Vec<Duration> = (0..5)
            .map(|_| {
                let t = Instant::now();
                run(&mut binds);
                t.elapsed()
            })
            .collect();
        let f = 2.0 * rows as f64 * inner as f64 * cols as f64;
        out.push((
            format!("{label} (N={n}, tile {}x{})", tile.0, tile.1),
            f / median(times).as_secs_f64() / 1e9,
        ));
    }
    out
}

/// Copy `k` of a case: image 1's descriptors perturbed by `k`-dependent noise and
/// renormalised, so that the copies of a batch stop and prune at their own layers.
fn copy(c: &Case, k: usize) -> Case {
    let mut out = Case {
        name: c.name.clone(),
        source: c.source,
        kpts: c.kpts.clone(),
        desc: c.desc.clone(),
        size: c.size,
    };
    let amp = 0.04 * (k % 5) as f32;
    for (j, row) in out.desc[1].chunks_mut(128).enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            *v += amp * (((j * 131 + i * 17 + k * 29) % 97) as f32 / 97.0 - 0.5);
        }
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        row.iter_mut().for_each(|v| *v /= norm);
    }
    out
}

/// The cost model's estimate of one batch of `b` pairs of `n` points on a GPU: each of the
/// 9 layers' kernels at b times the work, slowed where the batch's rows do not fill the
/// device ([`cost::rows_to_fill`]), plus 4 µs per dispatch and a 30 µs counts round trip
/// per layer; then the head. Milliseconds.
fn batch_estimate_ms(b: f64, n: f64, g: &cost::Gpu) -> f64 {
    let occupancy = (b * 2.0 * n / cost::rows_to_fill(g)).min(1.0);
    let scaled = |k: &cost::KernelCost| cost::KernelCost {
        flops: k.flops * b / occupancy,
        bytes: k.bytes * b / occupancy,
        ..*k
    };
    let layer: f64 = cost::layer(true, n, n)
        .iter()
        .map(|k| cost::seconds(true, &scaled(k), g, 4e-6))
        .sum();
    let head: f64 = cost::assignment(true, n, n)
        .iter()
        .map(|k| cost::seconds(true, &scaled(k), g, 4e-6))
        .sum();
    (9.0 * (layer + 30e-6) + head) * 1e3
}

/// The `LGW_BENCH_BATCH` rows: for each size, kernel set and B, a batch of B pairs against
/// the same pairs one at a time.
fn batch_rows(
    gpu: &GpuContext,
    weights: &Weights,
    sizes: &[usize],
    batches: &[usize],
) -> Vec<serde_json::Value> {
    // Empty: the estimates alone.
    let kernels: Vec<(KernelChoice, Precision)> = std::env::var("LGW_BENCH_KERNELS")
        .unwrap_or_else(|_| "cpu,gpu".into())
        .split(',')
        .filter(|s| !s.is_empty())
        .map(bench_variant)
        .collect();
    let mut rows = Vec::new();
    for &size in sizes {
        for &b in batches {
            let est: Vec<String> = cost::GPUS
                .iter()
                .map(|g| {
                    let ms = batch_estimate_ms(b as f64, size as f64, g);
                    format!("{}: {ms:.2} ms, {:.0} pairs/s", g.name, b as f64 / ms * 1e3)
                })
                .collect();
            println!("estimate {size:>4} B={b:<3} {}", est.join("; "));
        }
    }
    for &size in sizes {
        let case = match size {
            512 => fixture_case("disk_synth_medium_512", "synthetic homography (medium)"),
            1024 => fixture_case("disk_dsc_1024", "real: DSC_0410/0411 (easy)"),
            other => panic!("no batch case for {other} points"),
        };
        let most = batches.iter().copied().max().unwrap_or(1);
        let copies: Vec<Case> = (0..most).map(|k| copy(&case, k)).collect();
        let all: Vec<(Features, Features)> = copies
            .iter()
            .map(|c| {
                (
                    Features::new(&c.kpts[0], &c.desc[0], c.size[0]),
                    Features::new(&c.kpts[1], &c.desc[1], c.size[1]),
                )
            })
            .collect();
        for &(k, p) in &kernels {
            let cfg = MatcherConfig::default().with_kernels(k).with_precision(p);
            let matcher = match Matcher::new(gpu, weights, cfg) {
                Ok(m) => m,
                Err(e) => {
                    println!("batch {size}: skipped {k:?}/{p:?}: {e}");
                    continue;
                }
            };
            let kname = matcher.kernels().name();
            for &b in batches {
                let pairs = &all[..b];
                // Untimed: the workspace of this batch's shape.
                let _ = matcher.match_batch(pairs);
                let t = Instant::now();
                let (got, stats) = matcher.match_batch_profiled(pairs);
                let batched = t.elapsed();
                let t = Instant::now();
                let alone: Vec<_> = pairs
                    .iter()
                    .map(|(a, b)| matcher.match_features(a, b).unwrap())
                    .collect();
                let one_at_a_time = t.elapsed();
                let same = got
                    .iter()
                    .zip(&alone)
                    .filter(|(g, a)| g.as_ref().is_ok_and(|g| g.matches == a.matches))
                    .count();
                let stops: Vec<usize> = alone.iter().map(|m| m.stop_layer).collect();
                let per_layer =
                    |f: fn(&(u32, u32, u32)) -> u32| stats.layers.iter().map(f).max().unwrap_or(0);
                let est: serde_json::Map<String, serde_json::Value> = cost::GPUS
                    .iter()
                    .map(|g| {
                        let ms = batch_estimate_ms(b as f64, size as f64, g);
                        (
                            g.name.to_string(),
                            serde_json::json!({"batch_ms": ms, "pairs_per_s": b as f64 / ms * 1e3}),
                        )
                    })
                    .collect();
                let pps = b as f64 / batched.as_secs_f64();
                let pps_alone = b as f64 / one_at_a_time.as_secs_f64();
                println!(
                    "batch {size:>4} {kname:<9} B={b:<3} {pps:>7.2} pairs/s batched, {pps_alone:>7.2} one at a time ({:.2}x); {} dispatches in {} passes per layer; {} batch(es); {same}/{b} identical; stops {stops:?}",
                    pps / pps_alone,
                    per_layer(|l| l.1),
                    per_layer(|l| l.2),
                    stats.batches,
                );
                rows.push(serde_json::json!({
                    "case": case.name, "points": size, "kernels": kname, "batch": b,
                    "pairs_per_s": pps, "pairs_per_s_one_at_a_time": pps_alone,
                    "batch_ms": batched.as_secs_f64() * 1e3,
                    "dispatches_per_layer": per_layer(|l| l.1), "passes_per_layer": per_layer(|l| l.2),
                    "layers": stats.layers, "batches": stats.batches,
                    "largest_buffer_bytes": stats.largest_buffer_bytes,
                    "identical_pairs": same, "stop_layers": stops,
                    "estimate_gpu": est,
                }));
            }
        }
    }
    rows
}

fn main() {
    let batches: Vec<usize> = std::env::var("LGW_BENCH_BATCH")
        .unwrap_or_default()
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let default_sizes = if batches.is_empty() {
        "512,1024,2048,4096"
    } else {
        "512,1024"
    };
    let sizes: Vec<usize> = std::env::var("LGW_BENCH_SIZES")
        .unwrap_or_else(|_| default_sizes.into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let reps: usize = std::env::var("LGW_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    let weights = Weights::disk().unwrap();
    let weight_bytes = weights.parameter_count() as u64 * 4;
    println!(
        "adapter: {} ({:?}, {:?}), driver {}",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().device_type,
        gpu.adapter().driver
    );
    if !batches.is_empty() {
        let rows = batch_rows(&gpu, &weights, &sizes, &batches);
        let report = serde_json::json!({
            "adapter": gpu.adapter().name, "backend": format!("{:?}", gpu.adapter().backend),
            "driver": gpu.adapter().driver, "batches": rows,
        });
        let dir = common::path("target/bench");
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("matcher_batch.json");
        std::fs::write(&file, serde_json::to_string_pretty(&report).unwrap()).unwrap();
        println!("wrote {}", file.display());
        return;
    }
    let sacre = fixture_case("disk_sacre_2048", "real: sacre_coeur (difficult)");
    let mut cases = Vec::new();
    for &s in &sizes {
        cases.push(match s {
            512 => fixture_case("disk_synth_medium_512", "synthetic homography (medium)"),
            1024 => fixture_case("disk_dsc_1024", "real: DSC_0410/0411 (easy)"),
            2048 => fixture_case("disk_sacre_2048", "real: sacre_coeur (difficult)"),
            4096 => doubled(&sacre),
            other => panic!("no case for {other} points"),
        });
    }
    let kernels: Vec<(KernelChoice, Precision)> = std::env::var("LGW_BENCH_KERNELS")
        .unwrap_or_else(|_| "cpu,gpu".into())
        .split(',')
        .map(bench_variant)
        .collect();
    let profile = std::env::var("LGW_BENCH_PROFILE").map_or(true, |v| v != "0");
    let mut rows = Vec::new();
    for case in &cases {
        let f0 = Features::new(&case.kpts[0], &case.desc[0], case.size[0]);
        let f1 = Features::new(&case.kpts[1], &case.desc[1], case.size[1]);
        let runs = kernels.iter().flat_map(|&(k, p)| {
            [
                (
                    "off",
                    MatcherConfig::full().with_kernels(k).with_precision(p),
                ),
                (
                    "on",
                    MatcherConfig::default().with_kernels(k).with_precision(p),
                ),
            ]
        });
        for (mode, cfg) in runs {
            let matcher = match Matcher::new(&gpu, &weights, cfg.clone()) {
                Ok(m) => m,
                // f16 where the device lacks SHADER_F16: a row that cannot exist, not a failure.
                Err(e) if cfg.precision == Precision::F16 => {
                    println!("{:<24} skipped gpu-f16: {e}", case.name);
                    continue;
                }
                Err(e) => panic!("{e}"),
            };
            let kernels = matcher.kernels().name();
            let precision = matcher.precision().name();
            // Warm up on a few points: lavapipe compiles each shader at its first dispatch,
            // whatever the size; the full-size workspace is then allocated by the first
            // repetition (milliseconds).
            let s0 = Features::new(&case.kpts[0][..64], &case.desc[0][..64 * 128], case.size[0]);
            let s1 = Features::new(&case.kpts[1][..64], &case.desc[1][..64 * 128], case.size[1]);
            let (_, mut last) = matcher.match_profiled(&s0, &s1, false).unwrap();
            let mut walls = Vec::new();
            let mut waits = Vec::new();
            let mut matches = 0;
            for _ in 0..reps {
                let (m, st) = matcher.match_profiled(&f0, &f1, false).unwrap();
                walls.push(st.wall);
                waits.push(st.readback_wait);
                matches = m.matches.len();
                last = st;
            }
            // The per-stage GPU times need a run that waits for every submission; on
            // lavapipe it costs as much as the timed runs, so LGW_BENCH_PROFILE=0 skips it.
            let (m, prof) = if profile {
                matcher.match_profiled(&f0, &f1, true).unwrap()
            } else {
                (matcher.match_features(&f0, &f1).unwrap(), last.clone())
            };
            let final_pts = *last.points.last().unwrap();
            let fl = flops(
                &last.points,
                final_pts,
                [case.kpts[0].len(), case.kpts[1].len()],
            );
            let wall = median(walls);
            let wait = median(waits);
            // The most of any layer: the first (no pruning yet, the confidence of an adaptive
            // run included).
            let per_layer =
                |f: fn(&(u32, u32)) -> u32| last.layer_work.iter().map(f).max().unwrap_or(0);
            let row = serde_json::json!({
                "case": case.name, "source": case.source, "kernels": kernels, "precision": precision,
                "dispatches_per_layer": per_layer(|w| w.0), "passes_per_layer": per_layer(|w| w.1),
                "largest_buffer_bytes": last.largest_buffer_bytes,
                "speculative_layers": last.speculative_layers, "discarded_layers": last.discarded_layers,
                "points": [case.kpts[0].len(), case.kpts[1].len()], "adaptive": mode,
                "median_ms": wall.as_secs_f64() * 1e3, "reps": reps,
                "gflop": fl / 1e9, "gflops": fl / wall.as_secs_f64() / 1e9,
                "stop_layer": m.stop_layer, "matches": matches,
                "points_per_layer": last.points,
                "readback_wait_share": wait.as_secs_f64() / wall.as_secs_f64(),
                "gpu_busy_ms": profile.then(|| prof.gpu_ms.values().map(|v| v.0).sum::<f64>()),
                "idle_share": profile.then(|| 1.0 - prof.gpu_ms.values().map(|v| v.0).sum::<f64>() / (wall.as_secs_f64() * 1e3)),
                "gpu_ms": prof.gpu_ms.iter().map(|(k, v)| (k.to_string(), v.0)).collect::<std::collections::BTreeMap<_, _>>(),
                "workspace_bytes": matcher.workspace_bytes(), "weight_bytes": weight_bytes,
            });
            println!(
                "{:<24} {kernels} kernels {precision} {:>5}x{:<5} adaptive {:<3}: {:>9.1} ms  {:>7.1} GFLOP  {:>6.2} GFLOP/s  stop {}  {} matches  waiting on readbacks {:>4.1} %  mem {:.1} MiB",
                case.name,
                case.kpts[0].len(),
                case.kpts[1].len(),
                mode,
                wall.as_secs_f64() * 1e3,
                fl / 1e9,
                fl / wall.as_secs_f64() / 1e9,
                m.stop_layer,
                matches,
                100.0 * wait.as_secs_f64() / wall.as_secs_f64(),
                (matcher.workspace_bytes() + weight_bytes) as f64 / (1 << 20) as f64
            );
            println!(
                "      per layer: {} dispatches in {} passes; largest buffer {:.1} MiB; {} layers recorded ahead of the counts, {} discarded",
                per_layer(|w| w.0),
                per_layer(|w| w.1),
                last.largest_buffer_bytes as f64 / (1 << 20) as f64,
                last.speculative_layers,
                last.discarded_layers
            );
            let total_gpu: f64 = prof.gpu_ms.values().map(|v| v.0).sum();
            if profile {
                println!(
                    "      GPU busy {total_gpu:.1} ms of {:.1} ms wall: host, readback round trips and idle {:.1} %",
                    wall.as_secs_f64() * 1e3,
                    100.0 * (1.0 - total_gpu / (wall.as_secs_f64() * 1e3))
                );
            }
            for (stage, (ms, passes)) in &prof.gpu_ms {
                println!(
                    "      {stage:<16} {ms:>9.1} ms GPU  {:>5.1} %  ({passes} passes)",
                    100.0 * ms / total_gpu.max(1e-9)
                );
            }
            rows.push(row);
        }
    }
    let n_ceiling = sizes.iter().copied().max().unwrap_or(2048).min(2048) as u32;
    let tiles: Vec<(u32, u32)> = std::env::var("LGW_BENCH_TILES")
        .unwrap_or_else(|_| "4x4,8x8,16x8,16x16".into())
        .split(',')
        .filter_map(|t| {
            t.split_once('x')
                .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
        })
        .collect();
    let ceiling: Vec<(String, f64)> = tiles
        .iter()
        .flat_map(|&t| sgemm_ceiling(&gpu, n_ceiling, t))
        .collect();
    for (label, g) in &ceiling {
        println!("sgemm {label}: {g:.2} GFLOP/s");
    }
    let model = cost_model();
    let report = serde_json::json!({
        "cost_model": model,
        "adapter": gpu.adapter().name, "backend": format!("{:?}", gpu.adapter().backend),
        "driver": gpu.adapter().driver, "cases": rows,
        "sgemm_gflops": ceiling.iter().map(|(l, g)| serde_json::json!({"shape": l, "gflops": g})).collect::<Vec<_>>(),
    });
    let dir = common::path("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("matcher.json"),
        serde_json::to_string_pretty(&report).unwrap(),
    )
    .unwrap();
    println!("wrote {}", dir.join("matcher.json").display());
}
