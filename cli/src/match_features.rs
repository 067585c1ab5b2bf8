//! `lightglue match-features`: two feature files → their matches as JSON.
//!
//! Each input holds `keypoints` (f32 `[N, 2]`, pixels x, y), `descriptors` (f32 `[N, D]`)
//! and `image_size` (f32 `[2]`, width, height), as `lightglue_wgpu::ImageFeatures::write`
//! and `lightglue pairs --features DIR` write them. The JSON is the crate's pair report
//! (`lightglue_wgpu::io::report`, version 1) with `matches0` and `matches1`.
//!
//! The matcher follows the features' extractor: the one the files record (metadata
//! `extractor`, as `lightglue pairs --features` writes it), else `--extractor` (default
//! `disk`); `aliked_lightglue` for every ALIKED model. Files recording two extractors, or
//! one other than `--extractor`, are refused, as is aliked-t16 (no released LightGlue takes
//! its 64-D descriptors) unless `--weights` gives a matcher that does.

use std::path::{Path, PathBuf};
use std::time::Instant;

use lightglue_wgpu::extract::recorded_extractor;
use lightglue_wgpu::io::report::{ConfigReport, DeviceReport, ImageReport, PairReport, Timings};
use lightglue_wgpu::pipeline::check_released_matcher;
use lightglue_wgpu::{ExtractorKind, GpuContext, ImageFeatures, Matcher, TensorFile, Weights};

use crate::model_args::{bad_input, extractor_parser, MatcherArgs};
use crate::output::Output;
use crate::progress::{self, Steps};
use crate::{BadInput, Outcome};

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
    /// The extractor that made the features, for files that do not record it (default:
    /// disk); it picks the matcher: disk_lightglue, or aliked_lightglue for every ALIKED
    /// model.
    #[arg(long, value_name = "NAME", ignore_case = true, value_parser = extractor_parser())]
    extractor: Option<ExtractorKind>,
    /// LightGlue weights (safetensors; default: the released LightGlue of the features'
    /// extractor from the weights cache, downloaded on first use).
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
    let (a, tag0) = read(&args.features0)?;
    let (b, tag1) = read(&args.features1)?;
    let extractor = extractor_of(
        [(&args.features0, tag0), (&args.features1, tag1)],
        args.extractor,
    )?;
    if args.weights.is_none() {
        check_released_matcher(extractor).map_err(bad_input)?;
    }
    steps.step("Weights");
    let weights = match &args.weights {
        Some(p) => Weights::from_file(p),
        None => Weights::from_file(extractor.matcher_weights().path()?),
    }?;
    let input_dim = weights.variant.input_dim;
    for (path, f) in [(&args.features0, &a), (&args.features1, &b)] {
        if f.descriptor_dim != input_dim && !f.is_empty() {
            return Err(BadInput(format!(
                "{}: {}-D descriptors, but the matcher takes {input_dim}-D ones",
                path.display(),
                f.descriptor_dim
            ))
            .into());
        }
    }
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
        ConfigReport {
            extractor: Some(extractor.name().to_string()),
            ..ConfigReport::from_matcher(&cfg)
        },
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

/// A feature file and the extractor it records, if any.
fn read(path: &Path) -> anyhow::Result<(ImageFeatures, Option<ExtractorKind>)> {
    let file = TensorFile::open(path)?;
    Ok((
        ImageFeatures::from_tensors(&file)?,
        recorded_extractor(&file)?,
    ))
}

/// The features' extractor: the one the files record, else `flag`, else DISK. Refused
/// (exit status 2) when the files record two, or one other than `flag`.
fn extractor_of(
    files: [(&PathBuf, Option<ExtractorKind>); 2],
    flag: Option<ExtractorKind>,
) -> anyhow::Result<ExtractorKind> {
    let recorded: Vec<(&PathBuf, ExtractorKind)> = files
        .iter()
        .filter_map(|(p, k)| Some((*p, (*k)?)))
        .collect();
    if let [(p0, k0), (p1, k1)] = recorded[..] {
        if k0 != k1 {
            return Err(BadInput(format!(
                "{} records extractor {k0}, {} records {k1}: LightGlue matches the features of one extractor",
                p0.display(),
                p1.display()
            ))
            .into());
        }
    }
    match (recorded.first(), flag) {
        (Some((p, k)), Some(f)) if *k != f => Err(BadInput(format!(
            "{} records extractor {k}, but --extractor is {f}",
            p.display()
        ))
        .into()),
        (Some((_, k)), _) => Ok(*k),
        (None, f) => Ok(f.unwrap_or_default()),
    }
}
