//! `lightglue pairs`: many image pairs matched with DISK + LightGlue into a COLMAP database
//! (as hloc's `match_features` + `import_features/matches` would) and/or hloc's own
//! `features.h5` and `matches.h5` (feature `hdf5`, module `hloc`).
//!
//! ```sh
//! lightglue pairs --images DIR --pairs pairs.txt --database out.db [--json DIR] [--features DIR] [--shard i/n]
//! lightglue pairs --images DIR --pairs pairs.txt --h5 OUT [--database out.db] [--h5-half]
//! ```
//!
//! Then COLMAP verifies and maps: `colmap matches_importer --database_path out.db
//! --match_list_path pairs.txt --match_type pairs` (or `pycolmap.verify_matches`), then
//! `colmap mapper` (or `pycolmap.incremental_mapping`).
//!
//! - Pairs: `--pairs FILE` in hloc's format (`name0 name1` per line, names relative to
//!   `--images`; blank lines and `#` comments skipped), `--exhaustive` (every two images), or
//!   `--sequential K` (each image with the next K, by name).
//! - Resumable: a rerun skips the pairs already in every output; writes are committed in
//!   batches, so a job killed at any moment leaves the database as of its last commit and a
//!   rerun completes it. The h5 files are written only at those commits and closed in
//!   between (HDF5 has no journal). The job's settings are recorded and a rerun with others
//!   is refused.
//! - `--shard i/n` takes the i-th of n contiguous blocks of the pair list (`--shard auto`:
//!   from a Slurm array's or Kubernetes Indexed Job's environment, docs/JOBS.md); image ids are
//!   the ranks of the names in the whole list's images, so shards agree and `merge` joins
//!   them (matching images by name, renumbering where ids collide).
//! - Several pairs in flight (`--workers`, each with its own matcher workspace), and one
//!   thread extracting the next images while the pairs before them are matched; each image
//!   is extracted once (and kept in `--features DIR` across runs when given).
//! - Bad input (a malformed line, a pair naming a missing or unreadable image, a self pair, a
//!   duplicate pair) gets one message each; the rest of the job goes on. Exit status: 0 when
//! - Test hook: `LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS=K` aborts the process right after the K-th
//!   pair's matches are written into the (uncommitted) transaction (module `job`).

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::Precision;
use lightglue_wgpu::io::report::DeviceReport;
use lightglue_wgpu::pipeline::{FeatureStore, Pipeline};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::GpuContext;

use crate::job::{Job, ReportBase, Tally};
use crate::job_outputs::Outputs;
use crate::model_args::ModelArgs;
use crate::pair_list;
use crate::progress::{self, Progress};
use crate::shard::ShardSpec;
use crate::Outcome;

/// What starts the job's messages on standard error.
pub const PREFIX: &str = "lightglue pairs";

/// Match image pairs with DISK + LightGlue into a COLMAP database and/or hloc's h5 files.
///
/// A rerun resumes: pairs already in every output are skipped. Exit status 2 when some
/// pairs failed or input lines were rejected (each reported) and the rest was matched.
#[derive(clap::Args, Debug)]
#[command(group = clap::ArgGroup::new("mode").required(true))]
pub struct Args {
    /// Folder of the images (JPEG or PNG); names are paths relative to it.
    #[arg(long)]
    pub images: PathBuf,
    /// Pairs file: `name0 name1` per line (hloc's format).
    #[arg(long, group = "mode")]
    pub pairs: Option<PathBuf>,
    /// Every two images of the folder.
    #[arg(long, group = "mode")]
    pub exhaustive: bool,
    /// Each image with the next K (by name).
    #[arg(long, group = "mode", value_name = "K")]
    pub sequential: Option<usize>,
    /// The COLMAP database to write (created, or resumed).
    #[arg(long)]
    pub database: Option<PathBuf>,
    /// Write hloc's features.h5 and matches.h5 into this folder (created, or resumed).
    #[cfg(feature = "hdf5")]
    #[arg(long, value_name = "DIR")]
    pub h5: Option<PathBuf>,
    /// Store features.h5's floats as float16 (hloc's `as_half`, its Python default).
    #[cfg(feature = "hdf5")]
    #[arg(long, requires = "h5")]
    pub h5_half: bool,
    /// Also write each pair's report (JSON) here, as `NAME0_NAME1.json` ('/' → '-').
    #[arg(long, value_name = "DIR")]
    pub json: Option<PathBuf>,
    /// Keep each image's features here (safetensors, read instead of extracting again).
    #[arg(long, value_name = "DIR")]
    pub features: Option<PathBuf>,
    /// Take the i-th of n contiguous blocks of the pairs (0 ≤ i < n); `auto` takes i and n
    /// from a Slurm array task's environment, `auto/n` i from Slurm's or a Kubernetes
    /// Indexed Job's (`JOB_COMPLETION_INDEX`).
    #[arg(long, value_name = "i/n|auto[/n]")]
    pub shard: Option<ShardSpec>,
    /// Pairs matched at once.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Runs the job; [`Outcome::Partial`] when some pairs failed or were rejected.
pub fn run(args: &Args, quiet: bool) -> anyhow::Result<Outcome> {
    // First: a job array task without its index should fail before anything else.
    let env: HashMap<String, String> = std::env::vars().collect();
    let shard = args.shard.map(|s| s.resolve(&env)).transpose()?;
    let images = &args.images;
    #[cfg(feature = "hdf5")]
    let h5_dir = args.h5.as_ref();
    #[cfg(not(feature = "hdf5"))]
    let h5_dir: Option<&PathBuf> = None;
    if args.database.is_none() && h5_dir.is_none() {
        bail!(if cfg!(feature = "hdf5") {
            "--database OUT.db or --h5 DIR (or both) is required"
        } else {
            "--database OUT.db is required"
        });
    }
    if !images.is_dir() {
        bail!("{}: not a folder", images.display());
    }
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    let (all_pairs, rejected) = pair_list::build_pairs(args, images)?;
    #[cfg(feature = "hdf5")]
    let (all_pairs, rejected) = {
        let mut all_pairs = all_pairs;
        let r = match h5_dir {
            Some(_) => pair_list::reject_key_collisions(&mut all_pairs),
            None => 0,
        };
        (all_pairs, rejected + r)
    };

    // Image ids: the rank of each name among all the job's images, so that shards agree.
    let canonical: BTreeMap<String, u32> = all_pairs
        .iter()
        .flat_map(|(a, b)| [a, b])
        .map(|n| (n.clone(), 0))
        .collect::<BTreeMap<_, _>>()
        .into_keys()
        .enumerate()
        .map(|(i, n)| (n, i as u32 + 1))
        .collect();
    let pairs = match shard {
        Some(s) => &all_pairs[s.range(all_pairs.len())],
        None => &all_pairs[..],
    };

    let config = args.model.pipeline();
    let settings = job_settings(&args.model, &config);
    let mut outputs = Outputs::open(args.database.as_deref(), &settings, &canonical)?;
    #[cfg(feature = "hdf5")]
    if let Some(dir) = h5_dir {
        // hloc's feature files hold OpenCV's keypoints; the +0.5 is COLMAP's.
        let mut settings = settings.clone();
        settings.insert("keypoints".into(), "opencv".into());
        let precision = if args.h5_half {
            Precision::Float16
        } else {
            Precision::Float32
        };
        outputs.open_h5(dir, precision, &settings, pairs, config.disk.resize)?;
    }
    let remaining: Vec<(String, String)> = pairs
        .iter()
        .filter(|(a, b)| !outputs.has(a, b))
        .cloned()
        .collect();
    let skipped = pairs.len() - remaining.len();
    if !quiet {
        eprintln!(
            "{PREFIX}: {} pairs{}{}, {} to match",
            pairs.len(),
            shard
                .map(|s| format!(" in shard {}/{} (of {})", s.index, s.count, all_pairs.len()))
                .unwrap_or_default(),
            if skipped > 0 {
                format!(", {skipped} already in {}", outputs.names())
            } else {
                String::new()
            },
            remaining.len()
        );
    }
    let outcome = if rejected == 0 {
        Outcome::Done
    } else {
        Outcome::Partial
    };
    if remaining.is_empty() {
        println!(
            "0 pairs matched, 0 failed, {rejected} input lines rejected; {} unchanged",
            outputs.names()
        );
        return Ok(outcome);
    }
    if let Some(d) = &args.json {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }

    let t_setup = Instant::now();
    let gpu = GpuContext::new()?;
    progress::show_compilation(&gpu, quiet);
    let pipeline = Pipeline::from_files(
        &gpu,
        args.model.weights_file(Pretrained::DiskDepth)?,
        args.model.weights_file(Pretrained::DiskLightGlue)?,
        config.clone(),
    )?;
    let store = match &args.features {
        Some(d) => FeatureStore::with_dir(d),
        None => FeatureStore::in_memory(),
    };
    let job = Job {
        pipeline: &pipeline,
        store: &store,
        images,
        pairs: &remaining,
        workers: args.workers,
        json: args.json.as_deref(),
        report: ReportBase {
            device: DeviceReport::of(&gpu),
            config: args.model.report(&config),
            setup_ms: t_setup.elapsed().as_secs_f64() * 1e3,
        },
    };
    let t_run = Instant::now();
    let mut progress = Progress::new(remaining.len(), quiet, PREFIX);
    let tally = job.run(&mut outputs, &mut progress);
    progress.finish();
    let Tally { matched, failed } = tally?;
    let secs = t_run.elapsed().as_secs_f64();
    println!(
        "{matched} pairs matched, {failed} failed, {rejected} input lines rejected, {skipped} already there; {:.1} s, {:.3} pairs/s with {} workers on {} ({})",
        secs,
        matched as f64 / secs.max(1e-9),
        args.workers,
        job.report.device.adapter,
        job.report.device.backend
    );
    println!("wrote {}", outputs.names());
    Ok(if failed == 0 {
        outcome
    } else {
        Outcome::Partial
    })
}

/// The settings that decide the outputs' contents, recorded in them: a rerun or a shard with
/// other settings is refused rather than mixed in.
fn job_settings(
    model: &ModelArgs,
    config: &lightglue_wgpu::pipeline::PipelineConfig,
) -> BTreeMap<String, String> {
    let m = &model.matcher;
    [
        ("extractor", "disk".to_string()),
        ("max_keypoints", model.max_keypoints.to_string()),
        ("resize", format!("{:?}", config.disk.resize)),
        ("depth_confidence", m.depth_confidence.to_string()),
        ("width_confidence", m.width_confidence.to_string()),
        ("filter_threshold", m.filter_threshold.to_string()),
        ("n_layers", config.matcher.n_layers.to_string()),
        ("exif_orientation", (!model.ignore_exif).to_string()),
        ("keypoints", "opencv+0.5".to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}
