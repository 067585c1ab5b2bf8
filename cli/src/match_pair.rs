//! `lightglue match`: two images → their matches as JSON and as a picture.
//!
//! A thin user of the library: `image_io` reads the images, `pipeline` extracts and matches,
//! `viz` draws, `report` is the JSON.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use lightglue_wgpu::io::image as image_io;
use lightglue_wgpu::io::report::{self, DeviceReport, ImageReport, PairReport, Timings};
use lightglue_wgpu::io::viz;
use lightglue_wgpu::pipeline::Pipeline;
use lightglue_wgpu::GpuContext;

use crate::model_args::ModelArgs;
use crate::output::Output;
use crate::progress::{self, Steps};
use crate::Outcome;

/// Match two images with DISK, ALIKED or SuperPoint (`--extractor`) + LightGlue.
///
/// Reads JPEG and PNG, turned upright by their EXIF orientation as the official pipeline's
/// cv2.imread does (`--ignore-exif`: as stored, IMREAD_IGNORE_ORIENTATION). The JSON follows
/// the crate's pair report schema (`lightglue_wgpu::io::report`, version 1).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// First image (JPEG or PNG).
    image0: PathBuf,
    /// Second image (JPEG or PNG).
    image1: PathBuf,
    /// Where the JSON goes.
    #[arg(long, default_value = "matches.json")]
    output: PathBuf,
    /// Where the picture goes (PNG: both images side by side, matches coloured by score).
    #[arg(long, default_value = "matches.png")]
    viz: PathBuf,
    /// Write no picture.
    #[arg(long)]
    no_viz: bool,
    #[command(flatten)]
    model: ModelArgs,
}

/// Milliseconds since `t`, to a tenth.
fn ms(t: Instant) -> f64 {
    (t.elapsed().as_secs_f64() * 1e4).round() / 10.0
}

/// Runs `lightglue match`.
pub fn run(args: &Args, quiet: bool) -> anyhow::Result<Outcome> {
    let t_total = Instant::now();
    let steps = Steps::new(quiet);
    let config = args.model.pipeline()?;
    let json_out = Output::check(&args.output)?;
    let png_out = (!args.no_viz)
        .then(|| Output::check(&args.viz))
        .transpose()?;
    let extractor = config.extractor;

    let t = Instant::now();
    let paths = [&args.image0, &args.image1];
    let images = [
        image_io::load(paths[0], &config.load)?,
        image_io::load(paths[1], &config.load)?,
    ];
    let t_load = ms(t);

    let t = Instant::now();
    steps.step("Weights");
    let (extractor_file, matcher_file) = args.model.weights_files()?;
    steps.step("Opening the GPU");
    let gpu = GpuContext::new()?;
    progress::show_compilation(&gpu, quiet);
    steps.step(&format!("Building {extractor} and LightGlue"));
    let pipeline = Pipeline::from_files(&gpu, extractor_file, matcher_file, config.clone())?;
    let t_setup = ms(t);

    let mut t_extract = [0.0; 2];
    let mut feats = Vec::new();
    for (i, img) in images.iter().enumerate() {
        steps.step(&format!(
            "Extracting {extractor} keypoints of {}",
            file_name(paths[i])
        ));
        let t = Instant::now();
        let f = pipeline
            .extract(&img.rgb)
            .with_context(|| paths[i].display().to_string())?;
        t_extract[i] = ms(t);
        feats.push(f);
    }

    steps.step("Matching");
    let t = Instant::now();
    let m = pipeline.match_features(&feats[0], &feats[1])?;
    let t_match = ms(t);

    let n_layers = config.matcher.n_layers;
    let t_viz = Instant::now();
    if let Some(png) = &png_out {
        steps.step(&format!("Drawing {}", png.path().display()));
        let bytes = viz::render_png(
            [&images[0].rgb, &images[1].rgb],
            [&feats[0].keypoints, &feats[1].keypoints],
            &m,
            &viz::Caption {
                names: [file_name(paths[0]), file_name(paths[1])],
                stop_layer: m.stop_layer,
                n_layers,
                keypoints: [feats[0].len(), feats[1].len()],
            },
        )?;
        png.write(&bytes)?;
    }
    let t_viz = ms(t_viz);

    let mut doc = PairReport::new(
        &m,
        n_layers,
        args.model.report(&config),
        DeviceReport::of(&gpu),
    );
    for (i, entry) in [&mut doc.image0, &mut doc.image1].into_iter().enumerate() {
        *entry = ImageReport {
            path: paths[i].display().to_string(),
            width: images[i].rgb.width(),
            height: images[i].rgb.height(),
            keypoints: feats[i].len(),
        };
    }
    doc.keypoints0 = Some(report::rounded(&feats[0].keypoints));
    doc.keypoints1 = Some(report::rounded(&feats[1].keypoints));
    doc.viz = png_out.as_ref().map(|p| p.path().display().to_string());
    doc.timings_ms = Timings {
        load: Some(t_load),
        setup: Some(t_setup),
        extract: Some(t_extract[0] + t_extract[1]),
        extract0: Some(t_extract[0]),
        extract1: Some(t_extract[1]),
        matching: t_match,
        viz: Some(t_viz),
        total: Some(ms(t_total)),
    };
    json_out.write(serde_json::to_string_pretty(&doc)?.as_bytes())?;
    steps.done();
    let adapter = gpu.adapter();
    println!(
        "{} matches ({} / {} keypoints, stop layer {}/{n_layers}); extract {:.0} ms, match {:.0} ms on {} ({:?})",
        m.matches.len(),
        feats[0].len(),
        feats[1].len(),
        m.stop_layer,
        t_extract[0] + t_extract[1],
        t_match,
        adapter.name,
        adapter.backend
    );
    println!("wrote {}", args.output.display());
    if let Some(p) = &png_out {
        println!("wrote {}", p.path().display());
    }
    Ok(Outcome::Done)
}

/// The name shown in the picture's caption.
fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}
