//! Per-frame latency of the real-time path (`examples/track`): a frame of a camera path over
//! a bundled photo is extracted (DISK or ALIKED), matched to the previous frame into a
//! `GpuMatches` list and drawn from it, at 512 and 1024 keypoints. Per stage (extract, match,
//! draw, each waited for): median and 95th percentile; the GPU's busy time per frame from
//! timestamp queries (extraction and matcher passes) and so its idle share between frames;
//! the example's own loop (tasks polled while frames are drawn) in frames per second; and the
//! cost model's estimate for two GPU classes against 30 and 60 FPS budgets. Writes
//! `target/bench/frame.json`.
//!
//! ```sh
//! cargo bench --bench frame
//! LGW_BENCH_MODELS=disk LGW_BENCH_SIZES=512 LGW_BENCH_FRAMES=6 cargo bench --bench frame
//! LGW_BENCH_FRAMES=0 LGW_BENCH_STOP=2 cargo bench --bench frame   # the estimates alone
//! ```

#[path = "../examples/track/draw.rs"]
#[allow(dead_code)]
mod draw;
#[path = "../examples/track/frames.rs"]
#[allow(dead_code)]
mod frames;
#[path = "../examples/track/tracker.rs"]
#[allow(dead_code)]
mod tracker;

#[path = "support/cost.rs"]
#[allow(dead_code)]
mod cost;

use std::sync::Arc;
use std::time::{Duration, Instant};

use lightglue_wgpu::extract::{self, ExtractOptions, Extractor, ExtractorKind};
use lightglue_wgpu::{GpuContext, GpuMatches, Matcher, MatcherConfig, Weights};

const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

fn env_list<T: std::str::FromStr>(name: &str, default: &str) -> Vec<T>
where
    T::Err: std::fmt::Debug,
{
    std::env::var(name)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .map(|s| s.trim().parse().unwrap())
        .collect()
}

/// Median and 95th percentile (nearest rank) in milliseconds.
fn stats(v: &[Duration]) -> (f64, f64) {
    let mut ms: Vec<f64> = v.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((q * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
    (at(0.5), at(0.95))
}

fn main() {
    let kinds: Vec<ExtractorKind> = env_list("LGW_BENCH_MODELS", "disk,aliked-n16");
    let points: Vec<usize> = env_list("LGW_BENCH_SIZES", "512,1024");
    let frames: usize = env_list("LGW_BENCH_FRAMES", "8")[0];
    let (w, h) = (640, 480);
    if frames == 0 {
        // The estimates alone, at the stop layer LGW_BENCH_STOP (no GPU work).
        let stop: usize = env_list("LGW_BENCH_STOP", "2")[0];
        for &kind in &kinds {
            for &k in &points {
                estimate(kind, k, stop, (w as f64, h as f64));
            }
        }
        return;
    }
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    println!(
        "adapter: {} ({:?}), driver {}; {w}×{h} frames, {frames} per case after one warm-up",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().driver
    );
    let photo = root().join("assets/DSC_0410.JPG");
    let renderer = draw::Renderer::new(gpu.device(), FORMAT);
    let target = draw::target(gpu.device(), (w, h), FORMAT);
    let view = target.create_view(&Default::default());
    let mut rows = Vec::new();
    for &kind in &kinds {
        let ex: Arc<dyn Extractor> = Arc::from(extract::pretrained(&gpu, kind).unwrap());
        let weights = Weights::from_file(kind.matcher_weights().path().unwrap()).unwrap();
        let matcher = Arc::new(Matcher::new(&gpu, &weights, MatcherConfig::default()).unwrap());
        for &k in &points {
            let source = frames::Source::synth(&photo, (w, h)).unwrap();
            let options = ExtractOptions {
                max_keypoints: Some(k),
                resize: None,
                detection_threshold: None,
            };
            let case = Case {
                gpu: &gpu,
                ex: ex.as_ref(),
                matcher: &matcher,
                renderer: &renderer,
                view: &view,
                source: &source,
                options,
            };
            let staged = case.stages(frames);
            let busy = case.busy(frames);
            let looped = case.pipelined(ex.clone(), matcher.clone(), frames);
            let mut row = report(kind, k, &staged, &busy, looped);
            let mut stops = staged.stops.clone();
            stops.sort();
            row["gpu_estimate"] = estimate(kind, k, stops[stops.len() / 2], (w as f64, h as f64));
            rows.push(row);
        }
    }
    let report = serde_json::json!({
        "adapter": gpu.adapter().name, "driver": gpu.adapter().driver,
        "frame": [w, h], "frames": frames, "cases": rows,
    });
    let dir = root().join("target/bench");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("frame.json"),
        serde_json::to_string_pretty(&report).unwrap(),
    )
    .unwrap();
}

struct Case<'a> {
    gpu: &'a GpuContext,
    ex: &'a dyn Extractor,
    matcher: &'a Matcher,
    renderer: &'a draw::Renderer,
    view: &'a wgpu::TextureView,
    source: &'a frames::Source,
    options: ExtractOptions,
}

/// Each frame's stages, each waited for.
#[derive(Default)]
struct Staged {
    host: Vec<Duration>,
    extract: Vec<Duration>,
    matching: Vec<Duration>,
    draw: Vec<Duration>,
    total: Vec<Duration>,
    keypoints: Vec<usize>,
    stops: Vec<usize>,
}

impl Case<'_> {
    fn wait(&self, index: wgpu::SubmissionIndex) {
        let poll = wgpu::PollType::Wait {
            submission_index: Some(index),
            timeout: None,
        };
        self.gpu.device().poll(poll).unwrap();
    }

    /// Frames 0..=n: frame 0 warms up (and has no previous frame).
    fn stages(&self, n: usize) -> Staged {
        let mut s = Staged::default();
        let mut previous = None;
        let k = self.options.max_keypoints.unwrap();
        let list = GpuMatches::new(self.gpu, k, draw::VERTICES_PER_MATCH).unwrap();
        for t in 0..=n {
            let started = Instant::now();
            let frame = self.source.frame(t).unwrap();
            let image = self
                .renderer
                .frame(self.gpu.device(), self.gpu.queue(), &frame);
            let host = started.elapsed();
            let at = Instant::now();
            let f = self
                .ex
                .extract_gpu_rgb8(&frame.rgb, frame.width, frame.height, &self.options)
                .unwrap();
            let extract = at.elapsed();
            let Some(p) = previous.replace(f.clone()) else {
                continue;
            };
            let at = Instant::now();
            let info = self.matcher.match_gpu_features_into(&p, &f, &list).unwrap();
            self.wait(info.submission.clone().expect("a list was written"));
            let matching = at.elapsed();
            let at = Instant::now();
            let link = self.renderer.link(self.gpu.device(), list.clone(), &p, &f);
            let style = draw::trail_style(image.size, 0, 1);
            let mut enc = self
                .gpu
                .device()
                .create_command_encoder(&Default::default());
            self.renderer.draw(
                self.gpu.queue(),
                &mut enc,
                self.view,
                &image,
                &[(&link, style)],
            );
            self.wait(self.gpu.queue().submit([enc.finish()]));
            let draw = at.elapsed();
            s.host.push(host);
            s.extract.push(extract);
            s.matching.push(matching);
            s.draw.push(draw);
            s.total.push(started.elapsed());
            s.keypoints.push(f.count);
            s.stops.push(info.stop_layer);
        }
        s
    }

    /// GPU milliseconds of each frame's extraction and match (timestamp queries; the draw's
    /// few triangles are left out), over the same frames.
    fn busy(&self, n: usize) -> Vec<f64> {
        if !self.gpu.has_timestamps() {
            return Vec::new();
        }
        let mut out = Vec::new();
        let mut previous: Option<lightglue_wgpu::ImageFeatures> = None;
        let total = |p: std::collections::BTreeMap<&'static str, (f64, u32)>| {
            p.values().map(|v| v.0).sum::<f64>()
        };
        for t in 0..=n {
            let frame = self.source.frame(t).unwrap();
            self.ex.set_profiling(true);
            let f = self
                .ex
                .extract_rgb8(&frame.rgb, frame.width, frame.height, &self.options)
                .unwrap();
            let extract = total(self.ex.profile_ms());
            self.ex.set_profiling(false);
            if let Some(p) = previous.replace(f.clone()) {
                let (_, stats) = self
                    .matcher
                    .match_profiled(&p.features(), &f.features(), true)
                    .unwrap();
                out.push(extract + total(stats.gpu_ms));
            }
        }
        out
    }

    /// The example's loop, headless: each frame's work a task polled while the newest
    /// finished frame is drawn. Frames per second over `n` frames after the first.
    fn pipelined(&self, ex: Arc<dyn Extractor>, matcher: Arc<Matcher>, n: usize) -> f64 {
        let source = self.source.clone();
        let gpu = self.gpu.clone();
        let settings = tracker::Settings {
            options: self.options,
            trail: 8,
            keyframe: None,
        };
        let renderer = draw::Renderer::new(gpu.device(), FORMAT);
        let mut tr = tracker::Tracker::new(gpu.clone(), (ex, matcher), renderer, source, settings);
        let mut done = 0;
        let mut started = None;
        while done <= n {
            if tr.step().unwrap().is_some() {
                done += 1;
                if done == 1 {
                    started = Some(Instant::now());
                }
            }
            tr.draw(self.view);
        }
        // Back to the blocking mode the other cases use.
        gpu.set_caller_polls(false);
        n as f64 / started.unwrap().elapsed().as_secs_f64()
    }
}

fn report(kind: ExtractorKind, k: usize, s: &Staged, busy: &[f64], fps: f64) -> serde_json::Value {
    let parts = [
        ("host", &s.host),
        ("extract", &s.extract),
        ("match", &s.matching),
        ("draw", &s.draw),
        ("total", &s.total),
    ];
    let mut line = format!("{kind} {k} keypoints:");
    let mut json = serde_json::Map::new();
    for (name, v) in parts {
        let (median, p95) = stats(v);
        line += &format!(" {name} {median:.0}/{p95:.0}");
        json.insert(
            name.into(),
            serde_json::json!({"median_ms": median, "p95_ms": p95}),
        );
    }
    let total = stats(&s.total).0;
    let busy_ms = {
        let mut b = busy.to_vec();
        b.sort_by(f64::total_cmp);
        b.get(b.len() / 2).copied()
    };
    let idle = busy_ms.map(|b| 1.0 - b / total);
    println!(
        "{line} ms (median/p95); GPU busy {:?} ms, idle {:?}; loop {fps:.2} frames/s; stops {:?}, keypoints {:?}",
        busy_ms.map(|b| b.round()),
        idle.map(|v| (v * 100.0).round() / 100.0),
        s.stops,
        s.keypoints
    );
    serde_json::json!({
        "extractor": kind.name(), "max_keypoints": k, "stages": json,
        "gpu_busy_median_ms": busy_ms, "gpu_idle_share": idle, "loop_fps": fps,
        "stop_layers": s.stops, "keypoints": s.keypoints,
    })
}

/// The cost model's frame on two GPU classes: the extraction, the match at the measured
/// stop layer and at its worst (9 layers), nothing pruned (4 µs per dispatch, a 30 µs counts
/// round trip per layer), the draw left out (a few thousand triangles); against 30 and 60
/// FPS. A model, not a measurement.
fn estimate(kind: ExtractorKind, k: usize, stop: usize, (w, h): (f64, f64)) -> serde_json::Value {
    let k = k as f64;
    let extraction = match kind {
        ExtractorKind::Disk => cost::disk(w, h, k),
        ExtractorKind::Aliked(m) => {
            let wd = m.widths();
            let a = cost::AlikedWidths {
                c: wd.c.map(|v| v as f64),
                dim: wd.dim as f64,
                m: wd.m as f64,
            };
            cost::aliked(a, (w / 32.0).ceil() * 32.0, (h / 32.0).ceil() * 32.0, k)
        }
        ExtractorKind::SuperPoint => {
            return serde_json::json!({"note": "the cost model has no SuperPoint"});
        }
    };
    let mut out = Vec::new();
    for g in cost::GPUS {
        let sum = |ks: Vec<cost::KernelCost>, tiled| -> f64 {
            ks.iter().map(|c| cost::seconds(tiled, c, &g, 4e-6)).sum()
        };
        let ex = sum(extraction.clone(), false);
        let layer = sum(cost::layer(true, k, k), true);
        let head = sum(cost::assignment(true, k, k), true);
        let matching = |layers: f64| layers * (layer + 30e-6) + head;
        let (adaptive, full) = (matching(stop as f64), matching(9.0));
        let frame = |m: f64| (ex + m) * 1e3;
        let fits = |ms: f64| match (ms <= 1e3 / 60.0, ms <= 1e3 / 30.0) {
            (true, _) => "fits 60 FPS",
            (false, true) => "fits 30 FPS",
            _ => "misses 30 FPS",
        };
        println!(
            "estimate {kind} {k} keypoints, {}: extract {:.2} ms, match {:.2} ms at stop {stop} \
             ({:.2} ms at 9), frame {:.2} ms ({}), worst {:.2} ms ({})",
            g.name,
            ex * 1e3,
            adaptive * 1e3,
            full * 1e3,
            frame(adaptive),
            fits(frame(adaptive)),
            frame(full),
            fits(frame(full)),
        );
        out.push(serde_json::json!({
            "gpu": g.name, "extract_ms": ex * 1e3, "stop_layer": stop,
            "match_ms": adaptive * 1e3, "match_9_layers_ms": full * 1e3,
            "frame_ms": frame(adaptive), "frame_9_layers_ms": frame(full),
        }));
    }
    serde_json::Value::Array(out)
}

/// The repository: `CARGO_MANIFEST_DIR` as cargo sets it when it runs the bench, or as
/// tools/gpu_run.sh sets it for the packed binary on another machine; else where it was built.
fn root() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(Into::into)
        .unwrap_or_else(|| env!("CARGO_MANIFEST_DIR").into())
}
