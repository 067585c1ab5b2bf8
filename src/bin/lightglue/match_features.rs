//! `lightglue match-features`: two feature files → their matches as JSON.
//!
//! Each input holds `keypoints` (f32 `[N, 2]`, pixels x, y), `descriptors` (f32 `[N, D]`)
//! and `image_size` (f32 `[2]`, width, height), as `lightglue_wgpu::ImageFeatures::write`
//! and `lightglue pairs --features DIR` write them. The JSON is the crate's pair report
//! (`lightglue_wgpu::io::report`, version 1) with `matches0` and `matches1`.

use std::path::PathBuf;
use std::time::Instant;

use lightglue_wgpu::io::report::{ConfigReport, DeviceReport, ImageReport, PairReport, Timings};
use lightglue_wgpu::{GpuContext, ImageFeatures, Matcher, Weights};

use crate::model_args::MatcherArgs;
use crate::output::Output;
use crate::progress::{self, Steps};
use crate::Outcome;

/// Match two feature files (safetensors) with LightGlue.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Features of image 0: `keypoints` `[N, 2]`, `descriptors` `[N, D]`, `image_size` `[2]`.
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
    /// Prune an image only while it has at least this many points (0 = always, the official
    /// CPU behaviour).
    #[arg(long, default_value_t = 0)]
    prune_min_points: usize,
    #[command(flatten)]
    matcher: MatcherArgs,
}

/// Runs `lightglue match-features`.
pub fn run(args: &Args, quiet: bool) -> anyhow::Result<Outcome> {
    let t0 = Instant::now();
    let steps = Steps::new(quiet);
    let output = Output::check(&args.output)?;
    let a = ImageFeatures::read(&args.features0)?;
    let b = ImageFeatures::read(&args.features1)?;
    steps.step("Weights");
    let weights = match &args.weights {
        Some(p) => Weights::from_file(p),
        None => Weights::disk(),
    }?;
    let t_load = t0.elapsed();
    steps.step("Opening the GPU");
    let gpu = GpuContext::new()?;
    progress::show_compilation(&gpu, quiet);
    steps.step("Building LightGlue");
    let cfg = args
        .matcher
        .config()
        .with_prune_min_points(args.prune_min_points);
    let matcher = Matcher::new(&gpu, &weights, cfg.clone())?;
    let t_setup = t0.elapsed() - t_load;
    steps.step("Matching");
    let t1 = Instant::now();
    let m = matcher.match_features(&a.features(), &b.features())?;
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
    output.write(serde_json::to_string(&out)?.as_bytes())?;
    steps.done();
    println!(
        "{} matches (stopped after layer {}) in {:.1} ms; wrote {}",
        out.num_matches,
        out.stop_layer,
        out.timings_ms.matching,
        args.output.display()
    );
    Ok(Outcome::Done)
}
