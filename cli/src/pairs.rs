//! `lightglue pairs`: many image pairs matched with DISK, ALIKED or SuperPoint (`--extractor`) +
//! LightGlue into a COLMAP database (as hloc's `match_features` + `import_features/matches`
//! would) and/or hloc's own `features.h5` and `matches.h5` (feature `hdf5`, module `hloc`).
//!
//! ```sh
//! lightglue pairs --images DIR --pairs pairs.txt --database out.db [--json DIR] [--features DIR] [--shard i/n]
//! lightglue pairs --images DIR --pairs pairs.txt --h5 OUT [--database out.db] [--h5-half]
//! lightglue pairs --images DIR --exhaustive --database out.db --extractor aliked-n16
//! lightglue pairs --input-features colmap.db --exhaustive      # COLMAP's SIFT, matched in place
//! lightglue pairs --input-features features.h5 --pairs pairs.txt --matcher superpoint --matches matches.h5
//! ```
//!
//! With `--input-features`, the features another tool extracted are matched instead
//! (module `given`).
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
//!   between (HDF5 has no journal). The job's settings (the extractor and its options
//!   first) are recorded and a rerun with others is refused, before any image is read; so
//!   are the feature files of `--features DIR` (each records the settings it was extracted
//!   with; one without counts as DISK's).
//! - `--shard i/n` takes the i-th of n contiguous blocks of the pair list (`--shard auto`:
//!   from a Slurm array's or Kubernetes Indexed Job's environment, docs/JOBS.md); image ids are
//!   the ranks of the names in the whole list's images, so shards agree and `merge` joins
//!   them (matching images by name, renumbering where ids collide).
//! - Several pairs in flight (`--workers`, each with its own matcher workspace), each worker
//!   matching `--batch` pairs as one batch on the GPU (the tiled kernels: every dispatch
//!   serves all of them, each pair keeping its own exit and pruning), and one thread
//!   extracting the next images while the pairs before them are matched; each image is
//!   extracted once (and kept in `--features DIR` across runs when given).
//! - Bad input (a malformed line, a pair naming a missing or unreadable image, a self pair, a
//!   duplicate pair) gets one message each; the rest of the job goes on. Exit status: 0 when
//!   every pair was matched, 2 when some failed or were rejected.
//! - Test hook: `LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS=K` aborts the process right after the K-th
//!   pair's matches are written into the (uncommitted) transaction (module `job`); soak
//!   hook: `LIGHTGLUE_WGPU_SOAK_LOG=FILE` appends the pairs done, resident memory and GPU
//!   workspace bytes after each commit (`tools/soak_pairs.sh`).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::Precision;
use lightglue_wgpu::io::report::DeviceReport;
use lightglue_wgpu::pipeline::{FeatureStore, Pipeline, PipelineConfig};
use lightglue_wgpu::{GpuContext, KernelChoice};

use crate::job::{Job, ReportBase, Tally, PREFIX};
use crate::job_outputs::Outputs;
use crate::model_args::ModelArgs;
use crate::pair_list::{self, Catalog, PairSource};
use crate::progress::{self, Progress};
use crate::shard::ShardSpec;
use crate::Outcome;

/// The largest `--batch`.
const MOST_BATCH: usize = 256;

/// Match image pairs with DISK, ALIKED or SuperPoint + LightGlue into a COLMAP database
/// and/or hloc's h5 files (or the features another tool extracted: --input-features).
///
/// A rerun resumes: pairs already in every output are skipped. Exit status 2 when some
/// pairs failed or input lines were rejected (each reported) and the rest was matched.
#[derive(clap::Args, Debug)]
#[command(group = clap::ArgGroup::new("mode").required(true))]
pub struct Args {
    /// Folder of the images (JPEG or PNG); names are paths relative to it.
    #[arg(long, required_unless_present = "input_features")]
    pub images: Option<PathBuf>,
    /// Match the features this file holds instead of extracting any: a COLMAP database
    /// from `colmap feature_extractor` (SIFT or ALIKED; the matches go into it) or hloc's
    /// features.h5 (the matches go to --matches). Names are the file's image names.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["images", "features", "json", "shard"])]
    pub input_features: Option<PathBuf>,
    /// The LightGlue for --input-features: superpoint, disk, aliked, sift or doghardnet
    /// (default for a database: sift for SIFT descriptors, aliked for ALIKED ones).
    #[arg(long, value_name = "NAME", requires = "input_features", value_parser = crate::given::matcher_parser())]
    pub matcher: Option<String>,
    /// hloc's matches.h5 to write the matches of --input-features features.h5 into.
    #[arg(long, value_name = "FILE", requires = "input_features")]
    pub matches: Option<PathBuf>,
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
    /// Threads matching pairs at once, each with its own matcher workspace.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Pairs a worker matches as one batch on the GPU (each keeps its own early exit and
    /// pruning; results are those of one pair at a time). Default: 16 on the tiled (GPU)
    /// kernels, 1 on the per-point ones (a CPU adapter, which one pair fills).
    #[arg(long, value_name = "B")]
    pub batch: Option<usize>,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Runs the job; [`Outcome::Partial`] when some pairs failed or were rejected.
pub fn run(args: &Args, quiet: bool) -> anyhow::Result<Outcome> {
    // First: a job array task without its index should fail before anything else.
    let env: HashMap<String, String> = std::env::vars().collect();
    let shard = args.shard.map(|s| s.resolve(&env)).transpose()?;
    let source = match (&args.pairs, args.sequential) {
        (Some(file), _) => PairSource::File(file),
        (None, Some(k)) => PairSource::Sequential(k),
        (None, None) => PairSource::Exhaustive,
    };
    if let Some(input) = &args.input_features {
        return crate::given::run(
            &crate::given::Request {
                input,
                source,
                matcher: args.matcher.as_deref(),
                database: args.database.as_deref(),
                matches: args.matches.as_deref(),
                batch: args.batch,
                model: &args.model,
            },
            quiet,
        );
    }
    // Then what the released weights cannot run (aliked-t16), before any output exists.
    let config = args.model.pipeline()?;
    let images = args.images.as_ref().expect("clap requires --images here");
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
    if let Some(b) = args.batch {
        if !(1..=MOST_BATCH).contains(&b) {
            bail!("--batch must be between 1 and {MOST_BATCH}");
        }
    }
    let (all_pairs, rejected) = pair_list::build_pairs(source, Catalog::Folder(images))?;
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

    let settings = job_settings(&config);
    let store = match &args.features {
        Some(d) => FeatureStore::with_dir(d).with_settings(config.feature_settings()),
        None => FeatureStore::in_memory(),
    };
    check_feature_files(&store, pairs)?;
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
        outputs.open_h5(dir, precision, &settings, pairs, config.extract.resize)?;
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
    let (extractor_file, matcher_file) = args.model.weights_files()?;
    let pipeline = Pipeline::from_files(&gpu, extractor_file, matcher_file, config.clone())?;
    let batch = args.batch.unwrap_or(match pipeline.matcher().kernels() {
        KernelChoice::Tiled => 16,
        _ => 1,
    });
    let job = Job {
        pipeline: &pipeline,
        store: &store,
        images,
        pairs: &remaining,
        workers: args.workers,
        batch,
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
        "{matched} pairs matched, {failed} failed, {rejected} input lines rejected, {skipped} already there; {:.1} s, {:.3} pairs/s with {} workers, batches of {batch} on {} ({})",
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
/// other settings is refused rather than mixed in. The extraction's
/// ([`PipelineConfig::feature_settings`]: `extractor`, `max_keypoints`, `resize`,
/// `detection_threshold`, `exif_orientation`), the matcher's, and the keypoints' convention.
fn job_settings(config: &PipelineConfig) -> BTreeMap<String, String> {
    let m = &config.matcher;
    let mut settings = config.feature_settings();
    settings.extend(
        [
            ("depth_confidence", m.depth_confidence.to_string()),
            ("width_confidence", m.width_confidence.to_string()),
            ("filter_threshold", m.filter_threshold.to_string()),
            ("n_layers", m.n_layers.to_string()),
            ("keypoints", "opencv+0.5".to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v)),
    );
    settings
}

/// Refuses, before any work, a `--features` folder holding a file of the job's images
/// extracted with other settings (another extractor first): only the files' headers are
/// read.
fn check_feature_files(store: &FeatureStore, pairs: &[(String, String)]) -> anyhow::Result<()> {
    let names: BTreeSet<&str> = pairs
        .iter()
        .flat_map(|(a, b)| [a.as_str(), b.as_str()])
        .collect();
    for name in names {
        let Some(path) = store.path_for(name).filter(|p| p.is_file()) else {
            continue;
        };
        let recorded = header_metadata(&path)?;
        store
            .check_recorded(&path, |k| recorded.get(k).map(String::as_str))
            .map_err(|e| match e {
                lightglue_wgpu::Error::InvalidInput(m) => anyhow::anyhow!(m),
                e => e.into(),
            })?;
    }
    Ok(())
}

/// The `__metadata__` of a safetensors file, from its header alone.
fn header_metadata(path: &Path) -> anyhow::Result<BTreeMap<String, String>> {
    let bad = |what: &str| anyhow::anyhow!("{}: not a feature file ({what})", path.display());
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|_| bad("too short"))?;
    let len = u64::from_le_bytes(len);
    if len > 100_000_000 {
        return Err(bad("header too large"));
    }
    let mut header = vec![0u8; len as usize];
    file.read_exact(&mut header)
        .map_err(|_| bad("truncated header"))?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|_| bad("bad header"))?;
    Ok(header
        .get("__metadata__")
        .and_then(|m| m.as_object())
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| Some((k.clone(), v.as_str()?.to_string())))
                .collect()
        })
        .unwrap_or_default())
}
