//! Matches two feature files with LightGlue and writes the result as JSON.
//!
//! ```sh
//! cargo run --release --example match_features -- A.safetensors B.safetensors --output matches.json
//! ```
//! Each input holds `keypoints` (f32 [N, 2], pixels x, y), `descriptors` (f32 [N, D]) and
//! `image_size` (f32 [2], width, height), as `lightglue_wgpu::pipeline::ImageFeatures::write`
//! and `match_pairs --features DIR` write them. The JSON is the crate's pair report
//! (`lightglue_wgpu::io::report`, version 1) with `matches0` and `matches1`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use lightglue_wgpu::io::report::{ConfigReport, DeviceReport, ImageReport, PairReport, Timings};
use lightglue_wgpu::{
    GpuContext, ImageFeatures, KernelChoice, Matcher, MatcherConfig, Precision, Weights,
};

#[derive(Parser)]
#[command(about = "Match two feature files (safetensors) with LightGlue on the GPU")]
struct Args {
    /// Features of image 0: `keypoints` [N,2], `descriptors` [N,D], `image_size` [2].
    features0: PathBuf,
    /// Features of image 1.
    features1: PathBuf,
    /// Where to write the JSON result.
    #[arg(long, default_value = "matches.json")]
    output: PathBuf,
    /// LightGlue weights (safetensors; default: the released DISK LightGlue from the weights
    /// cache, filled by tools/fetch_weights.sh or downloaded on first use).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Early-exit confidence α; negative disables early exit.
    #[arg(long, default_value_t = 0.95, allow_negative_numbers = true)]
    depth_confidence: f32,
    /// Pruning confidence; negative disables pruning.
    #[arg(long, default_value_t = 0.99, allow_negative_numbers = true)]
    width_confidence: f32,
    /// Minimum match score.
    #[arg(long, default_value_t = 0.1)]
    filter_threshold: f32,
    /// Prune an image only while it has at least this many points (0 = always, the official
    /// CPU behaviour).
    #[arg(long, default_value_t = 0)]
    prune_min_points: usize,
    /// Matcher kernels: `gpu` (tiled, for GPUs), `cpu` (tuned for software Vulkan) or `auto`
    /// (`LIGHTGLUE_KERNELS` when set, else by adapter).
    #[arg(long, default_value = "auto")]
    kernels: KernelChoice,
    /// Storage of the gpu kernels' activations: `f32` (the official model's results) or
    /// `f16` (half the activation traffic, close but not identical matches; needs the gpu
    /// kernels and SHADER_F16).
    #[arg(long, default_value = "f32")]
    precision: Precision,
}

fn run(args: Args) -> Result<(), String> {
    let t0 = Instant::now();
    let a = ImageFeatures::read(&args.features0).map_err(|e| e.to_string())?;
    let b = ImageFeatures::read(&args.features1).map_err(|e| e.to_string())?;
    let weights = match &args.weights {
        Some(p) => Weights::from_file(p),
        None => Weights::disk(),
    }
    .map_err(|e| e.to_string())?;
    let t_load = t0.elapsed();
    let gpu = GpuContext::new().map_err(|e| e.to_string())?;
    // Says so while a cold driver compiles the kernels (minutes on lavapipe's first run).
    gpu.set_prepare_hook(Some(lightglue_wgpu::gpu::stderr_progress()));
    let cfg = MatcherConfig::default()
        .with_depth_confidence(args.depth_confidence)
        .with_width_confidence(args.width_confidence)
        .with_filter_threshold(args.filter_threshold)
        .with_prune_min_points(args.prune_min_points)
        .with_kernels(args.kernels)
        .with_precision(args.precision);
    let matcher = Matcher::new(&gpu, &weights, cfg.clone()).map_err(|e| e.to_string())?;
    let t_setup = t0.elapsed() - t_load;
    let t1 = Instant::now();
    let m = matcher
        .match_features(&a.features(), &b.features())
        .map_err(|e| e.to_string())?;
    let t_match = t1.elapsed();
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let mut out = PairReport::new(
        &m,
        cfg.n_layers,
        ConfigReport::from_matcher(&cfg),
        DeviceReport::of(&gpu),
    );
    for (entry, (path, f)) in [&mut out.image0, &mut out.image1]
        .into_iter()
        .zip([(&args.features0, &a), (&args.features1, &b)])
    {
        *entry = ImageReport {
            path: path.display().to_string(),
            width: f.image_size[0],
            height: f.image_size[1],
            keypoints: f.keypoints.len(),
        };
    }
    out.matches0 = Some(m.matches0.clone());
    out.matches1 = Some(m.matches1.clone());
    out.timings_ms = Timings {
        load: Some(ms(t_load)),
        setup: Some(ms(t_setup)),
        matching: ms(t_match),
        ..Timings::default()
    };
    let json = serde_json::to_string(&out).map_err(|e| e.to_string())?;
    // Write beside the target and rename, so a failure never leaves a partial file.
    let tmp = args.output.with_extension("json.tmp");
    std::fs::write(&tmp, json).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &args.output)
        .map_err(|e| format!("cannot write {}: {e}", args.output.display()))?;
    println!(
        "{} matches (stopped after layer {}) in {:.1} ms; wrote {}",
        out.num_matches,
        out.stop_layer,
        out.timings_ms.matching,
        args.output.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
