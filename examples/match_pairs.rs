//! Matches many image pairs with DISK + LightGlue and writes a COLMAP database (cargo
//! feature `colmap`), as hloc's `match_features` + `import_features/matches` would, and/or
//! hloc's own `features.h5` and `matches.h5` (feature `hdf5`, module `hloc`).
//!
//! ```sh
//! cargo run --release --features colmap --example match_pairs -- \
//!     --images DIR --pairs pairs.txt --database out.db [--json DIR] [--features DIR] [--shard i/n]
//! cargo run --release --features colmap --example match_pairs -- merge --database all.db a.db b.db
//! cargo run --release --features colmap,hdf5 --example match_pairs -- \
//!     --images DIR --pairs pairs.txt --h5 OUT [--database out.db] [--h5-half]
//! cargo run --release --features colmap,hdf5 --example match_pairs -- merge --h5 all a b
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
//! - `--shard i/n` takes the i-th of n contiguous blocks of the pair list; image ids are
//!   the ranks of the names in the whole list's images, so shards agree and `merge` joins
//!   them (matching images by name, renumbering where ids collide).
//! - Several pairs in flight (`--workers`, each with its own matcher workspace), and one
//!   thread extracting the next images while the pairs before them are matched; each image
//!   is extracted once (and kept in `--features DIR` across runs when given).
//! - Bad input (a malformed line, a pair naming a missing or unreadable image, a self pair, a
//!   duplicate pair) gets one message each; the rest of the job goes on. Exit status: 0 when
//!   every pair was matched, 2 when some failed or were rejected, 1 when the job could not run.
//! - Test hook: `LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS=K` aborts the process right after the K-th
//!   pair's matches are written into the (uncommitted) transaction.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex};
use std::time::Instant;

#[path = "shared/model_args.rs"]
mod model_args;

use clap::{Parser, Subcommand};
use lightglue_wgpu::io::colmap::{colmap_keypoints, pair_id, Camera, Database};
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::{self, HlocFiles, ImageEntry, PairData, PairEntry, Precision};
use lightglue_wgpu::io::image::{self as image_io, LoadOptions};
use lightglue_wgpu::io::report::{
    self, ConfigReport, DeviceReport, ImageReport, PairReport, Timings,
};
use lightglue_wgpu::pipeline::{FeatureStore, Pipeline, PipelineConfig};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::ImageFeatures;
use lightglue_wgpu::{GpuContext, Matches};
use model_args::ModelArgs;

/// Match image pairs with DISK + LightGlue into a COLMAP database and/or hloc's h5 files.
#[derive(Parser, Debug)]
#[command(name = env!("CARGO_BIN_NAME"), version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    job: JobArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Join shard databases (or shard `--h5` folders) into one (images matched by name).
    Merge {
        /// The database to write (created, or added to); the inputs are databases.
        #[arg(long, group = "merge_out")]
        database: Option<PathBuf>,
        /// The h5 folder to write (created, or added to); the inputs are h5 folders.
        #[cfg(feature = "hdf5")]
        #[arg(long, value_name = "DIR", group = "merge_out")]
        h5: Option<PathBuf>,
        /// The databases (or folders) to join.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
    },
}

#[derive(clap::Args, Debug)]
struct JobArgs {
    /// Folder of the images (JPEG or PNG); names are paths relative to it.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Pairs file: `name0 name1` per line (hloc's format).
    #[arg(long, group = "mode")]
    pairs: Option<PathBuf>,
    /// Every two images of the folder.
    #[arg(long, group = "mode")]
    exhaustive: bool,
    /// Each image with the next K (by name).
    #[arg(long, group = "mode", value_name = "K")]
    sequential: Option<usize>,
    /// The COLMAP database to write (created, or resumed).
    #[arg(long)]
    database: Option<PathBuf>,
    /// Write hloc's features.h5 and matches.h5 into this folder (created, or resumed).
    #[cfg(feature = "hdf5")]
    #[arg(long, value_name = "DIR")]
    h5: Option<PathBuf>,
    /// Store features.h5's floats as float16 (hloc's `as_half`, its Python default).
    #[cfg(feature = "hdf5")]
    #[arg(long, requires = "h5")]
    h5_half: bool,
    /// Also write each pair's report (JSON) here, as `NAME0_NAME1.json` ('/' → '-').
    #[arg(long, value_name = "DIR")]
    json: Option<PathBuf>,
    /// Keep each image's features here (safetensors, read instead of extracting again).
    #[arg(long, value_name = "DIR")]
    features: Option<PathBuf>,
    /// Take the i-th of n contiguous blocks of the pairs (0 ≤ i < n).
    #[arg(long, value_name = "i/n")]
    shard: Option<String>,
    /// Pairs matched at once.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    #[command(flatten)]
    model: ModelArgs,
}

type Res<T> = Result<T, String>;

const ABORT_ENV: &str = "LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS";
/// Pairs per transaction at most, and seconds between commits at most.
const BATCH_PAIRS: usize = 32;
const BATCH_SECS: f64 = 2.0;
/// How far (in pairs) extraction runs ahead of the oldest unfinished pair.
const WINDOW: usize = 64;

/// The job's entry point (also that of the `lightglue-match-pairs` binary, feature `cli`).
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        #[cfg(feature = "hdf5")]
        Some(Command::Merge {
            h5: Some(dir),
            inputs,
            ..
        }) => merge_h5(&dir, &inputs).map(|_| true),
        Some(Command::Merge {
            database, inputs, ..
        }) => match database {
            Some(db) => merge(&db, &inputs).map(|_| true),
            None => Err(if cfg!(feature = "hdf5") {
                "merge needs --database OUT.db or --h5 DIR".into()
            } else {
                "merge needs --database OUT.db".into()
            }),
        },
        None => run(&cli.job),
    };
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(e) => {
            eprintln!("match_pairs: {}", e.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

fn merge(out: &Path, inputs: &[PathBuf]) -> Res<()> {
    let mut db = Database::open(out).map_err(|e| e.to_string())?;
    for p in inputs {
        let s = db.merge_from(p).map_err(|e| e.to_string())?;
        println!(
            "{}: {} images, {} keypoint sets, {} pairs added ({} already there){}",
            p.display(),
            s.images,
            s.keypoints,
            s.pairs,
            s.duplicate_pairs,
            if s.dropped_geometries > 0 {
                format!(
                    "; {} two-view geometries dropped (image order flipped: verify again)",
                    s.dropped_geometries
                )
            } else {
                String::new()
            }
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// Joins shard h5 folders: the output takes the first input's settings when it is new.
#[cfg(feature = "hdf5")]
fn merge_h5(out: &Path, inputs: &[PathBuf]) -> Res<()> {
    let (first, settings) = HlocFiles::existing(&inputs[0]).map_err(|e| e.to_string())?;
    let files = HlocFiles::open(out, first.precision(), &settings).map_err(|e| e.to_string())?;
    for p in inputs {
        let s = files.merge_from(p).map_err(|e| e.to_string())?;
        println!(
            "{}: {} images, {} pairs added ({} images, {} pairs already there)",
            p.display(),
            s.images,
            s.pairs,
            s.images_present,
            s.pairs_present
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// The images of a folder (JPEG and PNG, recursively), as sorted names with '/'.
fn list_images(dir: &Path) -> Res<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> Res<()> {
        let rd =
            std::fs::read_dir(dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))?;
        for e in rd {
            let e = e.map_err(|e| format!("cannot read {}: {e}", dir.display()))?;
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out)?;
            } else if p
                .extension()
                .map(|x| {
                    let x = x.to_string_lossy().to_ascii_lowercase();
                    x == "jpg" || x == "jpeg" || x == "png"
                })
                .unwrap_or(false)
            {
                let rel = p.strip_prefix(root).expect("under the root");
                let name: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push(name.join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// The job's pairs, and how many input lines were rejected (each reported).
fn build_pairs(args: &JobArgs, images: &Path) -> Res<(Vec<(String, String)>, usize)> {
    let mut rejected = 0;
    let mut pairs = Vec::new();
    if let Some(file) = &args.pairs {
        let text = std::fs::read_to_string(file)
            .map_err(|e| format!("cannot read {}: {e}", file.display()))?;
        let mut seen: HashMap<(String, String), usize> = HashMap::new();
        let mut exists: HashMap<String, bool> = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let at = format!("{}:{}", file.display(), i + 1);
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts.len() != 2 {
                eprintln!(
                    "{at}: expected two image names, found {}; line skipped",
                    parts.len()
                );
                rejected += 1;
                continue;
            }
            let (a, b) = (parts[0].to_string(), parts[1].to_string());
            if a == b {
                eprintln!("{at}: {a} is paired with itself; line skipped");
                rejected += 1;
                continue;
            }
            let key = if a < b {
                (a.clone(), b.clone())
            } else {
                (b.clone(), a.clone())
            };
            if let Some(first) = seen.get(&key) {
                eprintln!("{at}: {a} {b} duplicates line {first}; line skipped");
                rejected += 1;
                continue;
            }
            let mut missing = None;
            for n in [&a, &b] {
                let ok = *exists
                    .entry(n.clone())
                    .or_insert_with(|| images.join(n).is_file());
                if !ok {
                    missing = Some(n.clone());
                    break;
                }
            }
            if let Some(n) = missing {
                eprintln!(
                    "{at}: no image {n} in {}; pair {a} {b} skipped",
                    images.display()
                );
                rejected += 1;
                continue;
            }
            seen.insert(key, i + 1);
            pairs.push((a, b));
        }
    } else {
        let names = list_images(images)?;
        let k = if args.exhaustive {
            names.len()
        } else {
            args.sequential.unwrap_or(0)
        };
        for i in 0..names.len() {
            for j in i + 1..names.len().min(i + 1 + k) {
                pairs.push((names[i].clone(), names[j].clone()));
            }
        }
    }
    Ok((pairs, rejected))
}

fn parse_shard(s: &str) -> Res<(usize, usize)> {
    let bad = || format!("--shard {s}: expected i/n with 0 ≤ i < n");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// An extracted image, or why it could not be.
type Ready = Result<Arc<ImageFeatures>, String>;

enum Msg {
    Image {
        name: String,
        result: Result<(Arc<ImageFeatures>, Camera), String>,
    },
    Pair {
        index: usize,
        result: Result<(Matches, f64), String>,
    },
}

/// What the extractor has finished, shared with the workers.
struct Shelf {
    ready: Mutex<HashMap<String, Ready>>,
    changed: Condvar,
    /// Set when the writer stops early: waits end.
    stop: AtomicBool,
}

impl Shelf {
    fn wait(&self, name: &str) -> Ready {
        let mut g = self.ready.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(r) = g.get(name) {
                return r.clone();
            }
            if self.stop.load(Ordering::Acquire) {
                return Err("the job stopped".into());
            }
            g = self.changed.wait(g).unwrap_or_else(|p| p.into_inner());
        }
    }
}

fn json_name(a: &str, b: &str) -> String {
    format!("{}_{}.json", a.replace('/', "-"), b.replace('/', "-"))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Res<()> {
    let tmp = path.with_extension(format!("tmp.{}", std::process::id()));
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            format!("cannot write {}: {e}", path.display())
        })
}

/// Progress on stderr: a bar on a terminal, a line every few seconds otherwise.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    total: usize,
    start: Instant,
    last_line: Instant,
}

impl Progress {
    fn new(total: usize) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(total as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} pairs, {per_sec}, ETA {eta} {msg}",
                )
                .expect("template"),
            );
            b
        });
        Self {
            bar,
            total,
            start: Instant::now(),
            last_line: Instant::now(),
        }
    }

    fn say(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    fn set(&mut self, done: usize) {
        if let Some(b) = &self.bar {
            b.set_position(done as u64);
            return;
        }
        if self.last_line.elapsed().as_secs_f64() >= 5.0 || done == self.total {
            self.last_line = Instant::now();
            let t = self.start.elapsed().as_secs_f64();
            let rate = done as f64 / t.max(1e-9);
            let eta = if rate > 0.0 {
                (self.total - done) as f64 / rate
            } else {
                f64::NAN
            };
            eprintln!(
                "match_pairs: {done}/{} pairs, {rate:.2} pairs/s, ETA {eta:.0} s",
                self.total
            );
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// The COLMAP database output, and what it already holds.
struct DbOut {
    db: Database,
    path: PathBuf,
    /// Image ids by name: the database's for names it has, else the canonical one when free.
    ids: HashMap<String, u32>,
    with_keypoints: HashSet<u32>,
    done: HashSet<i64>,
}

impl DbOut {
    fn open(
        path: &Path,
        settings: &BTreeMap<String, String>,
        canonical: &BTreeMap<String, u32>,
    ) -> Res<Self> {
        let e = |e: lightglue_wgpu::io::colmap::DbError| e.to_string();
        let mut db = Database::open(path).map_err(e)?;
        db.begin().map_err(e)?;
        db.check_job_settings(settings).map_err(e)?;
        db.commit().map_err(e)?;
        let done = db.matched_pairs().map_err(e)?;
        let mut ids: HashMap<String, u32> = HashMap::new();
        let mut taken: HashSet<u32> = HashSet::new();
        for r in db.images().map_err(e)? {
            taken.insert(r.image_id);
            ids.insert(r.name, r.image_id);
        }
        let mut next_free = taken
            .iter()
            .max()
            .copied()
            .unwrap_or(0)
            .max(canonical.len() as u32)
            + 1;
        for (n, &c) in canonical {
            if !ids.contains_key(n) {
                let id = if taken.contains(&c) {
                    next_free += 1;
                    next_free - 1
                } else {
                    c
                };
                taken.insert(id);
                ids.insert(n.clone(), id);
            }
        }
        let with_keypoints = db.images_with_keypoints().map_err(e)?;
        Ok(Self {
            db,
            path: path.to_path_buf(),
            ids,
            with_keypoints,
            done,
        })
    }

    fn has(&self, a: &str, b: &str) -> bool {
        self.done.contains(&pair_id(self.ids[a], self.ids[b]))
    }

    fn image(&mut self, name: &str, f: &ImageFeatures, cam: &Camera) -> Res<()> {
        let e = |e: lightglue_wgpu::io::colmap::DbError| e.to_string();
        let id = self.ids[name];
        let kp = colmap_keypoints(&f.keypoints);
        if self.with_keypoints.contains(&id) {
            if self.db.keypoints(id).map_err(e)?.as_ref() != Some(&kp) {
                return Err(format!(
                    "{}: the keypoints of {name} there differ from this run's extraction (other settings or another device); use a new database",
                    self.path.display()
                ));
            }
            return Ok(());
        }
        if self.db.image_id(name).map_err(e)?.is_none() {
            self.db.add_image(id, name, cam).map_err(e)?;
        }
        self.db.write_keypoints(id, &kp).map_err(e)
    }

    fn pair(&mut self, a: &str, b: &str, m: &Matches) -> Res<()> {
        if self.has(a, b) {
            return Ok(());
        }
        self.db
            .write_matches(self.ids[a], self.ids[b], &m.matches)
            .map_err(|e| e.to_string())
    }
}

/// hloc's h5 files, with this batch's images and pairs held until the next commit: HDF5
/// has no transactions, so the files are written (and closed) only where the database
/// commits, and a job killed in between leaves both as of the last commit.
#[cfg(feature = "hdf5")]
struct H5Out {
    files: HlocFiles,
    done: HashSet<(String, String)>,
    resize: Option<u32>,
    images: Vec<(String, Arc<ImageFeatures>)>,
    pairs: Vec<(String, String, PairData)>,
}

#[cfg(feature = "hdf5")]
impl H5Out {
    fn flush(&mut self) -> Res<()> {
        let images: Vec<ImageEntry> = self
            .images
            .iter()
            .map(|(n, f)| {
                let u = hloc::keypoint_uncertainty(f.image_size, self.resize);
                (n.as_str(), f.as_ref(), u)
            })
            .collect();
        let pairs: Vec<PairEntry> = self
            .pairs
            .iter()
            .map(|(a, b, d)| (a.as_str(), b.as_str(), d))
            .collect();
        self.files
            .write_batch(&images, &pairs)
            .map_err(|e| e.to_string())?;
        self.images.clear();
        self.pairs.clear();
        Ok(())
    }
}

/// Where the job writes: a COLMAP database, hloc's h5 files, or both. A pair is done when
/// every output has it, and each output is written only what it lacks.
struct Outputs {
    db: Option<DbOut>,
    #[cfg(feature = "hdf5")]
    h5: Option<H5Out>,
}

impl Outputs {
    fn has(&self, a: &str, b: &str) -> bool {
        #[cfg(feature = "hdf5")]
        if let Some(h) = &self.h5 {
            if !h.done.contains(&(a.to_string(), b.to_string())) {
                return false;
            }
        }
        self.db.as_ref().is_none_or(|d| d.has(a, b))
    }

    /// The outputs' paths, for messages.
    fn names(&self) -> String {
        let names = self.db.iter().map(|d| d.path.display().to_string());
        #[cfg(feature = "hdf5")]
        let names = names.chain(self.h5.iter().flat_map(|h| {
            [hloc::FEATURES_FILE, hloc::MATCHES_FILE]
                .map(|f| h.files.dir().join(f).display().to_string())
        }));
        names.collect::<Vec<_>>().join(", ")
    }

    fn begin(&mut self) -> Res<()> {
        match &mut self.db {
            Some(d) => d.db.begin().map_err(|e| e.to_string()),
            None => Ok(()),
        }
    }

    /// Commits the database's transaction, then writes the h5 files' batch.
    fn commit(&mut self) -> Res<()> {
        if let Some(d) = &mut self.db {
            d.db.commit().map_err(|e| e.to_string())?;
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = &mut self.h5 {
            h.flush()?;
        }
        Ok(())
    }

    /// After a fatal error: what the database was written is kept (each row is whole).
    fn abandon(&mut self) {
        if let Some(d) = &mut self.db {
            drop(d.db.commit());
        }
    }

    fn image(&mut self, name: &str, f: &Arc<ImageFeatures>, cam: &Camera) -> Res<()> {
        if let Some(d) = &mut self.db {
            d.image(name, f, cam)?;
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = &mut self.h5 {
            h.images.push((name.to_string(), f.clone()));
        }
        Ok(())
    }

    fn pair(&mut self, a: &str, b: &str, m: &Matches) -> Res<()> {
        if let Some(d) = &mut self.db {
            d.pair(a, b, m)?;
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = &mut self.h5 {
            if !h.done.contains(&(a.to_string(), b.to_string())) {
                let data = PairData::of(&m.matches0, &m.scores0);
                h.pairs.push((a.to_string(), b.to_string(), data));
            }
        }
        Ok(())
    }
}

/// Rejects each pair whose hloc key another pair of the list already has (each
/// reported); returns how many.
#[cfg(feature = "hdf5")]
fn reject_key_collisions(pairs: &mut Vec<(String, String)>) -> usize {
    let bad = hloc::key_collisions(pairs);
    for (i, key, j) in &bad {
        let ((a, b), (c, d)) = (&pairs[*i], &pairs[*j]);
        eprintln!("match_pairs: pair {a} {b} has hloc's key {key}, as pair {c} {d}; pair skipped");
    }
    let drop: HashSet<usize> = bad.iter().map(|b| b.0).collect();
    let mut k = 0;
    pairs.retain(|_| {
        k += 1;
        !drop.contains(&(k - 1))
    });
    drop.len()
}

/// Runs the job; `Ok(false)` when some pairs failed or were rejected.
fn run(args: &JobArgs) -> Res<bool> {
    let images = args
        .images
        .as_ref()
        .ok_or("--images DIR is required (or use `match_pairs merge`)")?;
    #[cfg(feature = "hdf5")]
    let h5_dir = args.h5.as_ref();
    #[cfg(not(feature = "hdf5"))]
    let h5_dir: Option<&PathBuf> = None;
    if args.database.is_none() && h5_dir.is_none() {
        return Err(if cfg!(feature = "hdf5") {
            "--database OUT.db or --h5 DIR (or both) is required".into()
        } else {
            "--database OUT.db is required".into()
        });
    }
    if args.pairs.is_none() && !args.exhaustive && args.sequential.is_none() {
        return Err("one of --pairs FILE, --exhaustive or --sequential K is required".into());
    }
    if !images.is_dir() {
        return Err(format!("{}: not a folder", images.display()));
    }
    if args.workers == 0 {
        return Err("--workers must be at least 1".into());
    }
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
    let (all_pairs, rejected) = build_pairs(args, images)?;
    #[cfg(feature = "hdf5")]
    let (all_pairs, rejected) = {
        let mut all_pairs = all_pairs;
        let r = match h5_dir {
            Some(_) => reject_key_collisions(&mut all_pairs),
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
    let pairs: Vec<(String, String)> = match shard {
        Some((i, n)) => {
            let len = all_pairs.len();
            all_pairs[i * len / n..(i + 1) * len / n].to_vec()
        }
        None => all_pairs.clone(),
    };

    let disk = args.model.disk();
    let matcher = args.model.matcher();
    let load = if args.model.ignore_exif {
        LoadOptions::ignore_exif()
    } else {
        LoadOptions::default()
    };
    let settings: BTreeMap<String, String> = [
        ("extractor", "disk".to_string()),
        ("max_keypoints", args.model.max_keypoints.to_string()),
        ("resize", format!("{:?}", disk.resize)),
        ("depth_confidence", args.model.depth_confidence.to_string()),
        ("width_confidence", args.model.width_confidence.to_string()),
        ("filter_threshold", args.model.filter_threshold.to_string()),
        ("n_layers", matcher.n_layers.to_string()),
        ("exif_orientation", (!args.model.ignore_exif).to_string()),
        ("keypoints", "opencv+0.5".to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();

    let mut outputs = Outputs {
        db: args
            .database
            .as_ref()
            .map(|p| DbOut::open(p, &settings, &canonical))
            .transpose()?,
        #[cfg(feature = "hdf5")]
        h5: None,
    };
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
        let files = HlocFiles::open(dir, precision, &settings).map_err(|e| e.to_string())?;
        let done = files.present(&pairs).map_err(|e| e.to_string())?;
        outputs.h5 = Some(H5Out {
            files,
            done,
            resize: disk.resize,
            images: Vec::new(),
            pairs: Vec::new(),
        });
    }
    let remaining: Vec<(String, String)> = pairs
        .iter()
        .filter(|(a, b)| !outputs.has(a, b))
        .cloned()
        .collect();
    let skipped = pairs.len() - remaining.len();
    eprintln!(
        "match_pairs: {} pairs{}{}, {} to match",
        pairs.len(),
        shard
            .map(|(i, n)| format!(" in shard {i}/{n} (of {})", all_pairs.len()))
            .unwrap_or_default(),
        if skipped > 0 {
            format!(", {skipped} already in {}", outputs.names())
        } else {
            String::new()
        },
        remaining.len()
    );
    if remaining.is_empty() {
        println!(
            "0 pairs matched, 0 failed, {rejected} input lines rejected; {} unchanged",
            outputs.names()
        );
        return Ok(rejected == 0);
    }
    if let Some(d) = &args.json {
        std::fs::create_dir_all(d).map_err(|e| format!("cannot create {}: {e}", d.display()))?;
    }

    // Images in the order the pairs first need them; how many pairs use each.
    let mut order: Vec<(String, usize)> = Vec::new();
    let mut uses: HashMap<String, usize> = HashMap::new();
    for (k, (a, b)) in remaining.iter().enumerate() {
        for n in [a, b] {
            let u = uses.entry(n.clone()).or_insert(0);
            if *u == 0 {
                order.push((n.clone(), k));
            }
            *u += 1;
        }
    }

    let t_setup = Instant::now();
    let gpu = GpuContext::new().map_err(|e| e.to_string())?;
    // Says so while a cold driver compiles the kernels (minutes on lavapipe's first run).
    gpu.set_prepare_hook(Some(lightglue_wgpu::gpu::stderr_progress()));
    let pipeline = Pipeline::from_files(
        &gpu,
        args.model.weights_file(Pretrained::DiskDepth)?,
        args.model.weights_file(Pretrained::DiskLightGlue)?,
        PipelineConfig {
            disk: disk.clone(),
            matcher: matcher.clone(),
            load: load.clone(),
        },
    )
    .map_err(|e| e.to_string())?;
    let setup_ms = t_setup.elapsed().as_secs_f64() * 1e3;
    let store = match &args.features {
        Some(d) => FeatureStore::with_dir(d),
        None => FeatureStore::in_memory(),
    };
    let shelf = Shelf {
        ready: Mutex::new(HashMap::new()),
        changed: Condvar::new(),
        stop: AtomicBool::new(false),
    };
    let frontier = AtomicUsize::new(0);
    let frontier_moved = (Mutex::new(()), Condvar::new());
    let next_pair = AtomicUsize::new(0);
    let abort_after: Option<usize> = std::env::var(ABORT_ENV).ok().and_then(|v| v.parse().ok());
    let device = DeviceReport::of(&gpu);
    let config_report = ConfigReport {
        max_keypoints: Some(args.model.max_keypoints),
        resize: Some(disk.resize),
        exif_orientation: Some(!args.model.ignore_exif),
        ..ConfigReport::from_matcher(&matcher)
    };

    let (tx, rx) = mpsc::channel::<Msg>();
    let t_run = Instant::now();
    let mut progress = Progress::new(remaining.len());
    let outcome = std::thread::scope(|s| -> Res<(usize, usize)> {
        // The extractor: images in first-need order, at most WINDOW pairs ahead.
        {
            let tx = tx.clone();
            let (pipeline, store, shelf, frontier, moved, order) = (
                &pipeline,
                &store,
                &shelf,
                &frontier,
                &frontier_moved,
                &order,
            );
            s.spawn(move || {
                for (name, first) in order {
                    {
                        let mut g = moved.0.lock().unwrap_or_else(|p| p.into_inner());
                        while *first >= frontier.load(Ordering::Acquire) + WINDOW
                            && !shelf.stop.load(Ordering::Acquire)
                        {
                            g = moved.1.wait(g).unwrap_or_else(|p| p.into_inner());
                        }
                    }
                    if shelf.stop.load(Ordering::Acquire) {
                        return;
                    }
                    let path = images.join(name);
                    let result = (|| -> Res<(Arc<ImageFeatures>, Camera)> {
                        if let Some(f) = store.get(name).map_err(|e| e.to_string())? {
                            let h = image_io::read_header(&path, &pipeline.config().load)
                                .map_err(|e| e.to_string())?;
                            return Ok((f, Camera::for_image(h.size, h.exif.as_deref())));
                        }
                        let (img, f) = pipeline
                            .load_and_extract(&path)
                            .map_err(|e| e.to_string())?;
                        let cam = Camera::for_image(
                            [img.rgb.width(), img.rgb.height()],
                            img.exif.as_deref(),
                        );
                        let f = store.insert(name, f).map_err(|e| e.to_string())?;
                        Ok((f, cam))
                    })();
                    let ready: Ready = result
                        .as_ref()
                        .map(|(f, _)| f.clone())
                        .map_err(|e| e.clone());
                    // The writer hears of the image before any worker can use it.
                    if tx
                        .send(Msg::Image {
                            name: name.clone(),
                            result,
                        })
                        .is_err()
                    {
                        return;
                    }
                    shelf
                        .ready
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(name.clone(), ready);
                    shelf.changed.notify_all();
                }
            });
        }
        // The matchers.
        for _ in 0..args.workers.min(remaining.len()) {
            let tx = tx.clone();
            let (pipeline, shelf, next_pair, remaining, device, config_report) = (
                &pipeline,
                &shelf,
                &next_pair,
                &remaining,
                &device,
                &config_report,
            );
            let json = args.json.as_ref();
            s.spawn(move || loop {
                let index = next_pair.fetch_add(1, Ordering::AcqRel);
                let Some((a, b)) = remaining.get(index) else {
                    return;
                };
                let result = (|| -> Res<(Matches, f64)> {
                    let fa = shelf
                        .wait(a)
                        .map_err(|e| format!("image {a} unusable: {e}"))?;
                    let fb = shelf
                        .wait(b)
                        .map_err(|e| format!("image {b} unusable: {e}"))?;
                    let t = Instant::now();
                    let m = pipeline
                        .match_features(&fa, &fb)
                        .map_err(|e| e.to_string())?;
                    let ms = t.elapsed().as_secs_f64() * 1e3;
                    if let Some(dir) = json {
                        let mut r = PairReport::new(
                            &m,
                            pipeline.matcher().config().n_layers,
                            config_report.clone(),
                            device.clone(),
                        );
                        for (entry, (n, f)) in [&mut r.image0, &mut r.image1]
                            .into_iter()
                            .zip([(a, &fa), (b, &fb)])
                        {
                            *entry = ImageReport {
                                path: n.clone(),
                                width: f.image_size[0],
                                height: f.image_size[1],
                                keypoints: f.len(),
                            };
                        }
                        r.keypoints0 = Some(report::rounded(&fa.keypoints));
                        r.keypoints1 = Some(report::rounded(&fb.keypoints));
                        r.timings_ms = Timings {
                            matching: ms,
                            setup: Some(setup_ms),
                            ..Timings::default()
                        };
                        let text = serde_json::to_string(&r).map_err(|e| e.to_string())?;
                        write_atomic(&dir.join(json_name(a, b)), text.as_bytes())?;
                    }
                    Ok((m, ms))
                })();
                if tx.send(Msg::Pair { index, result }).is_err() {
                    return;
                }
            });
        }
        drop(tx);

        // The writer: this thread, the only one that touches the database. However it
        // leaves, the other threads are told to stop waiting.
        struct Release<'a>(&'a Shelf, &'a (Mutex<()>, Condvar));
        impl Drop for Release<'_> {
            fn drop(&mut self) {
                self.0.stop.store(true, Ordering::Release);
                drop(self.0.ready.lock());
                self.0.changed.notify_all();
                drop(self.1 .0.lock());
                self.1 .1.notify_all();
            }
        }
        let _release = Release(&shelf, &frontier_moved);
        let mut finished = vec![false; remaining.len()];
        let (mut matched, mut failed, mut written) = (0usize, 0usize, 0usize);
        let mut since_commit = (0usize, Instant::now());
        let mut uses = uses;
        outputs.begin()?;
        for msg in rx {
            match msg {
                Msg::Image { name, result } => match result {
                    Ok((f, cam)) => {
                        if let Err(e) = outputs.image(&name, &f, &cam) {
                            outputs.abandon();
                            return Err(e);
                        }
                    }
                    Err(e) => progress.say(&format!("match_pairs: {e}")),
                },
                Msg::Pair { index, result } => {
                    let (a, b) = &remaining[index];
                    match result {
                        Ok((m, _)) => {
                            outputs.pair(a, b, &m)?;
                            matched += 1;
                            written += 1;
                            since_commit.0 += 1;
                            if abort_after == Some(written) {
                                eprintln!("match_pairs: {ABORT_ENV}={written}: aborting");
                                std::process::abort();
                            }
                        }
                        Err(e) => {
                            failed += 1;
                            progress.say(&format!("match_pairs: pair {a} {b} failed: {e}"));
                        }
                    }
                    finished[index] = true;
                    for n in [a, b] {
                        let u = uses.get_mut(n).expect("counted");
                        *u -= 1;
                        if *u == 0 {
                            store.forget(n);
                            shelf
                                .ready
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .remove(n);
                        }
                    }
                    let mut f = frontier.load(Ordering::Acquire);
                    while f < finished.len() && finished[f] {
                        f += 1;
                    }
                    {
                        let _g = frontier_moved.0.lock().unwrap_or_else(|p| p.into_inner());
                        frontier.store(f, Ordering::Release);
                    }
                    frontier_moved.1.notify_all();
                    progress.set(matched + failed);
                    if since_commit.0 >= BATCH_PAIRS
                        || since_commit.1.elapsed().as_secs_f64() >= BATCH_SECS
                    {
                        outputs.commit()?;
                        outputs.begin()?;
                        since_commit = (0, Instant::now());
                    }
                }
            }
        }
        outputs.commit()?;
        Ok((matched, failed))
    });
    progress.finish();
    let (matched, failed) = outcome?;
    let secs = t_run.elapsed().as_secs_f64();
    println!(
        "{matched} pairs matched, {failed} failed, {rejected} input lines rejected, {skipped} already there; {:.1} s, {:.3} pairs/s with {} workers on {} ({})",
        secs,
        matched as f64 / secs.max(1e-9),
        args.workers,
        device.adapter,
        device.backend
    );
    println!("wrote {}", outputs.names());
    Ok(failed == 0 && rejected == 0)
}
