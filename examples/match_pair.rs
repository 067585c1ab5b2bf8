//! Matches two images with DISK + LightGlue on the GPU and writes the matches as JSON and as a
//! picture.
//!
//! ```sh
//! cargo run --release --example match_pair -- assets/DSC_0410.JPG assets/DSC_0411.JPG
//! ```
//!
//! A thin user of the library: `image_io` reads the images, `pipeline` extracts and
//! matches, `viz` draws, `report` is the JSON.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[path = "shared/model_args.rs"]
mod model_args;

use clap::Parser;
use lightglue_wgpu::io::image::{self as image_io, LoadOptions};
use lightglue_wgpu::io::report::{
    self, ConfigReport, DeviceReport, ImageReport, PairReport, Timings,
};
use lightglue_wgpu::pipeline::{Pipeline, PipelineConfig};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{io::viz, GpuContext};
use model_args::ModelArgs;

/// Match two images with DISK + LightGlue (WGSL on wgpu).
///
/// Reads JPEG and PNG, turned upright by their EXIF orientation as the official pipeline's
/// cv2.imread does (`--ignore-exif`: as stored, IMREAD_IGNORE_ORIENTATION). The JSON follows
/// the crate's pair report schema (`lightglue_wgpu::io::report`, version 1).
#[derive(Parser, Debug)]
#[command(name = "match_pair", version)]
struct Args {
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

type Res<T> = Result<T, String>;

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("match_pair: {}", e.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

/// A file written under a temporary name beside its destination and renamed into place, so
/// a failed run leaves nothing half-written. Created up front: an unwritable path fails
/// before the work.
struct Pending {
    tmp: PathBuf,
    dst: PathBuf,
    file: Option<File>,
}

impl Pending {
    fn create(dst: &Path) -> Res<Self> {
        let name = dst
            .file_name()
            .ok_or_else(|| format!("{}: not a file path", dst.display()))?;
        let tmp = dst.with_file_name(format!(
            ".{}.{}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file =
            File::create(&tmp).map_err(|e| format!("cannot write {}: {e}", dst.display()))?;
        Ok(Self {
            tmp,
            dst: dst.to_path_buf(),
            file: Some(file),
        })
    }

    fn finish(mut self, bytes: &[u8]) -> Res<()> {
        let mut f = self.file.take().expect("open");
        f.write_all(bytes)
            .and_then(|_| f.sync_all())
            .map_err(|e| format!("cannot write {}: {e}", self.dst.display()))?;
        drop(f);
        std::fs::rename(&self.tmp, &self.dst)
            .map_err(|e| format!("cannot write {}: {e}", self.dst.display()))
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        // Still here: not renamed (an error, or a rename that failed).
        let _ = std::fs::remove_file(&self.tmp);
    }
}

fn ms(t: Instant) -> f64 {
    (t.elapsed().as_secs_f64() * 1e4).round() / 10.0
}

fn run(args: &Args) -> Res<()> {
    let t_total = Instant::now();
    let json_out = Pending::create(&args.output)?;
    let png_out = if args.no_viz {
        None
    } else {
        Some(Pending::create(&args.viz)?)
    };
    let load = if args.model.ignore_exif {
        LoadOptions::ignore_exif()
    } else {
        LoadOptions::default()
    };

    let t = Instant::now();
    let images = [
        image_io::load(&args.image0, &load).map_err(|e| e.to_string())?,
        image_io::load(&args.image1, &load).map_err(|e| e.to_string())?,
    ];
    let t_load = ms(t);

    let t = Instant::now();
    let disk_file = args.model.weights_file(Pretrained::DiskDepth)?;
    let matcher_file = args.model.weights_file(Pretrained::DiskLightGlue)?;
    let gpu = GpuContext::new().map_err(|e| e.to_string())?;
    // Says so while a cold driver compiles the kernels (minutes on lavapipe's first run).
    gpu.set_prepare_hook(Some(lightglue_wgpu::gpu::stderr_progress()));
    let config = PipelineConfig {
        disk: args.model.disk(),
        matcher: args.model.matcher(),
        load,
    };
    let pipeline = Pipeline::from_files(&gpu, disk_file, matcher_file, config.clone())
        .map_err(|e| e.to_string())?;
    let t_setup = ms(t);

    let paths = [&args.image0, &args.image1];
    let mut t_extract = [0.0; 2];
    let mut feats = Vec::new();
    for (i, img) in images.iter().enumerate() {
        let t = Instant::now();
        let f = pipeline
            .extract(&img.rgb)
            .map_err(|e| format!("{}: {e}", paths[i].display()))?;
        t_extract[i] = ms(t);
        feats.push(f);
    }

    let t = Instant::now();
    let m = pipeline
        .match_features(&feats[0], &feats[1])
        .map_err(|e| e.to_string())?;
    let t_match = ms(t);

    let n_layers = config.matcher.n_layers;
    let viz_note = png_out.as_ref().map(|p| p.dst.display().to_string());
    let t_viz = Instant::now();
    if let Some(png) = png_out {
        let bytes = viz::render_png(
            [&images[0].rgb, &images[1].rgb],
            [&feats[0].keypoints, &feats[1].keypoints],
            &m,
            &viz::Caption {
                names: [file_name(&args.image0), file_name(&args.image1)],
                stop_layer: m.stop_layer,
                n_layers,
                keypoints: [feats[0].len(), feats[1].len()],
            },
        )
        .map_err(|e| e.to_string())?;
        png.finish(&bytes)?;
    }
    let t_viz = ms(t_viz);

    let mut doc = PairReport::new(
        &m,
        n_layers,
        ConfigReport {
            max_keypoints: Some(args.model.max_keypoints),
            resize: Some(config.disk.resize),
            exif_orientation: Some(!args.model.ignore_exif),
            ..ConfigReport::from_matcher(&config.matcher)
        },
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
    doc.viz = viz_note.clone();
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
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    json_out.finish(text.as_bytes())?;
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
    if let Some(p) = viz_note {
        println!("wrote {p}");
    }
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}
