//! The threads of a `pairs` job: one extracting the images in the order the pairs first
//! need them, `--workers` matching `--batch` pairs at a time (one batch on the GPU, each pair
//! with its own exit and pruning), and this thread writing the outputs, the only one that
//! touches them.
//!
//! Each image is extracted once and forgotten after its last pair; extraction runs at most
//! [`WINDOW`] pairs (or the pairs all workers' batches hold) ahead of the oldest unfinished
//! one, so memory stays bounded on long lists. Writes are committed every [`BATCH_PAIRS`] pairs or [`BATCH_SECS`] seconds, so a
//! job killed at any moment leaves the outputs as of their last commit.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex};
use std::time::Instant;

use anyhow::anyhow;
use lightglue_wgpu::io::colmap::Camera;
use lightglue_wgpu::io::image as image_io;
use lightglue_wgpu::io::report::{
    self, ConfigReport, DeviceReport, ImageReport, PairReport, Timings,
};
use lightglue_wgpu::pipeline::{FeatureStore, Pipeline};
use lightglue_wgpu::ImageFeatures;
use lightglue_wgpu::Matches;

use crate::job_outputs::Outputs;
use crate::progress::Progress;

/// What starts the job's messages on standard error.
pub const PREFIX: &str = "lightglue pairs";

/// Test hook: aborts the process right after the K-th pair's matches are written into the
/// (uncommitted) transaction, as a kill would.
const ABORT_ENV: &str = "LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS";
/// Soak hook: after every commit, appends `pairs_done resident_kib gpu_workspace_bytes` to
/// this file (the matcher's and the extractor's workspaces), so that a long run's memory can
/// be followed (`tools/soak_pairs.sh`).
const SOAK_LOG_ENV: &str = "LIGHTGLUE_WGPU_SOAK_LOG";
/// Pairs per transaction at most, and seconds between commits at most.
const BATCH_PAIRS: usize = 32;
const BATCH_SECS: f64 = 2.0;
/// How far (in pairs) extraction runs ahead of the oldest unfinished pair.
const WINDOW: usize = 64;

/// What a job matches, with what, and where the per-pair reports go.
pub struct Job<'a> {
    /// The extractor and matcher.
    pub pipeline: &'a Pipeline,
    /// Features by image name (kept in `--features DIR` across runs when given).
    pub store: &'a FeatureStore,
    /// The folder the image names are relative to.
    pub images: &'a Path,
    /// The pairs to match, none of them done yet.
    pub pairs: &'a [(String, String)],
    /// Threads matching batches.
    pub workers: usize,
    /// Pairs a worker matches as one batch.
    pub batch: usize,
    /// Where each pair's report (JSON) goes, when asked.
    pub json: Option<&'a Path>,
    /// What the reports say of the device and the settings.
    pub report: ReportBase,
}

/// The parts of a pair's report that all pairs share.
pub struct ReportBase {
    /// The adapter.
    pub device: DeviceReport,
    /// The extraction and matching settings.
    pub config: ConfigReport,
    /// How long building the pipeline took.
    pub setup_ms: f64,
}

/// How the pairs went.
pub struct Tally {
    /// Pairs matched and written.
    pub matched: usize,
    /// Pairs that could not be (each reported).
    pub failed: usize,
}

/// An extracted image, or why it could not be (shared by every pair that needs it).
type Ready = Result<Arc<ImageFeatures>, Arc<anyhow::Error>>;

/// What the threads tell the writer.
enum Msg {
    /// An image extracted, with its camera, before any worker can use it.
    Image {
        name: String,
        result: anyhow::Result<(Arc<ImageFeatures>, Camera)>,
    },
    /// The `index`-th pair matched (or not).
    Pair {
        index: usize,
        result: anyhow::Result<Matches>,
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
    /// The image's features once extracted.
    fn wait(&self, name: &str) -> Ready {
        let mut g = self.ready.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(r) = g.get(name) {
                return r.clone();
            }
            if self.stop.load(Ordering::Acquire) {
                return Err(Arc::new(anyhow!("the job stopped")));
            }
            g = self.changed.wait(g).unwrap_or_else(|p| p.into_inner());
        }
    }
}

/// The state the threads share.
struct Shared {
    shelf: Shelf,
    /// The oldest unfinished pair; the extractor waits on it.
    frontier: AtomicUsize,
    frontier_moved: (Mutex<()>, Condvar),
    /// The next pair a worker takes.
    next_pair: AtomicUsize,
}

/// However the writer leaves, the other threads are told to stop waiting.
struct Release<'a>(&'a Shared);

impl Drop for Release<'_> {
    fn drop(&mut self) {
        let s = self.0;
        s.shelf.stop.store(true, Ordering::Release);
        drop(s.shelf.ready.lock());
        s.shelf.changed.notify_all();
        drop(s.frontier_moved.0.lock());
        s.frontier_moved.1.notify_all();
    }
}

impl Job<'_> {
    /// Matches the pairs into `outputs`, reporting through `progress`.
    pub fn run(&self, outputs: &mut Outputs, progress: &mut Progress) -> anyhow::Result<Tally> {
        // Images in the order the pairs first need them; how many pairs use each.
        let mut order: Vec<(String, usize)> = Vec::new();
        let mut uses: HashMap<String, usize> = HashMap::new();
        for (k, (a, b)) in self.pairs.iter().enumerate() {
            for n in [a, b] {
                let u = uses.entry(n.clone()).or_insert(0);
                if *u == 0 {
                    order.push((n.clone(), k));
                }
                *u += 1;
            }
        }
        let shared = Shared {
            shelf: Shelf {
                ready: Mutex::new(HashMap::new()),
                changed: Condvar::new(),
                stop: AtomicBool::new(false),
            },
            frontier: AtomicUsize::new(0),
            frontier_moved: (Mutex::new(()), Condvar::new()),
            next_pair: AtomicUsize::new(0),
        };
        let (tx, rx) = mpsc::channel::<Msg>();
        std::thread::scope(|s| {
            {
                let (tx, shared, order) = (tx.clone(), &shared, &order);
                s.spawn(move || self.extract(order, shared, &tx));
            }
            for _ in 0..self.workers.min(self.pairs.len()) {
                let (tx, shared) = (tx.clone(), &shared);
                s.spawn(move || self.match_pairs(shared, &tx));
            }
            drop(tx);
            let _release = Release(&shared);
            self.write(rx, &shared, uses, outputs, progress)
        })
    }

    /// The extractor: images in first-need order, at most [`WINDOW`] pairs ahead.
    fn extract(&self, order: &[(String, usize)], shared: &Shared, tx: &mpsc::Sender<Msg>) {
        let (shelf, moved) = (&shared.shelf, &shared.frontier_moved);
        // Every worker's batch must be extractable, or the oldest pair never finishes.
        let window = WINDOW.max(self.workers * self.batch);
        for (name, first) in order {
            {
                let mut g = moved.0.lock().unwrap_or_else(|p| p.into_inner());
                while *first >= shared.frontier.load(Ordering::Acquire) + window
                    && !shelf.stop.load(Ordering::Acquire)
                {
                    g = moved.1.wait(g).unwrap_or_else(|p| p.into_inner());
                }
            }
            if shelf.stop.load(Ordering::Acquire) {
                return;
            }
            let result = self.image(name);
            let ready: Ready = match &result {
                Ok((f, _)) => Ok(f.clone()),
                Err(e) => Err(Arc::new(anyhow!("{e:#}"))),
            };
            // The writer hears of the image before any worker can use it.
            let sent = tx.send(Msg::Image {
                name: name.clone(),
                result,
            });
            if sent.is_err() {
                return;
            }
            shelf
                .ready
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(name.clone(), ready);
            shelf.changed.notify_all();
        }
    }

    /// One image's features (from the store, or extracted) and camera.
    fn image(&self, name: &str) -> anyhow::Result<(Arc<ImageFeatures>, Camera)> {
        let path = self.images.join(name);
        if let Some(f) = self.store.get(name)? {
            let h = image_io::read_header(&path, &self.pipeline.config().load)?;
            return Ok((f, Camera::for_image(h.size, h.exif.as_deref())));
        }
        let (img, f) = self.pipeline.load_and_extract(&path)?;
        let cam = Camera::for_image([img.rgb.width(), img.rgb.height()], img.exif.as_deref());
        Ok((self.store.insert(name, f)?, cam))
    }

    /// A worker: takes the next batch of pairs until none is left.
    fn match_pairs(&self, shared: &Shared, tx: &mpsc::Sender<Msg>) {
        loop {
            let first = shared.next_pair.fetch_add(self.batch, Ordering::AcqRel);
            if first >= self.pairs.len() {
                return;
            }
            let last = (first + self.batch).min(self.pairs.len());
            for (index, result) in (first..last).zip(self.match_batch(&shared.shelf, first..last)) {
                if tx.send(Msg::Pair { index, result }).is_err() {
                    return;
                }
            }
        }
    }

    /// The matches of the pairs `range`, once their images are ready (a pair with an
    /// unusable image fails alone); each report written when asked.
    fn match_batch(
        &self,
        shelf: &Shelf,
        range: std::ops::Range<usize>,
    ) -> Vec<anyhow::Result<Matches>> {
        let unusable = |n: &str, e: Arc<anyhow::Error>| anyhow!("image {n} unusable: {e:#}");
        let ready = |n: &str| shelf.wait(n).map_err(|e| unusable(n, e));
        let inputs: Vec<anyhow::Result<[Arc<ImageFeatures>; 2]>> = self.pairs[range.clone()]
            .iter()
            .map(|(a, b)| Ok([ready(a)?, ready(b)?]))
            .collect();
        let runnable: Vec<(&ImageFeatures, &ImageFeatures)> = inputs
            .iter()
            .filter_map(|r| r.as_ref().ok())
            .map(|[a, b]| (&**a, &**b))
            .collect();
        let t = Instant::now();
        let mut matched = self.pipeline.match_batch(&runnable).into_iter();
        // The batch's time, shared out over its pairs.
        let ms = t.elapsed().as_secs_f64() * 1e3 / runnable.len().max(1) as f64;
        inputs
            .into_iter()
            .zip(&self.pairs[range])
            .map(|(input, (a, b))| {
                let [fa, fb] = input?;
                let m = matched.next().expect("one result per runnable pair")?;
                if let Some(dir) = self.json {
                    let r = self.pair_report(&m, [(a, &fa), (b, &fb)], ms);
                    let text = serde_json::to_string(&r)?;
                    crate::output::write(&dir.join(json_name(a, b)), text.as_bytes())?;
                }
                Ok(m)
            })
            .collect()
    }

    /// A pair's report, with both images' keypoints.
    fn pair_report(&self, m: &Matches, images: [(&str, &ImageFeatures); 2], ms: f64) -> PairReport {
        let base = &self.report;
        let n_layers = self.pipeline.matcher().config().n_layers;
        let mut r = PairReport::new(m, n_layers, base.config.clone(), base.device.clone());
        for (entry, (n, f)) in [&mut r.image0, &mut r.image1].into_iter().zip(images) {
            *entry = ImageReport {
                path: n.to_string(),
                width: f.image_size[0],
                height: f.image_size[1],
                keypoints: f.len(),
            };
        }
        r.keypoints0 = Some(report::rounded(&images[0].1.keypoints));
        r.keypoints1 = Some(report::rounded(&images[1].1.keypoints));
        r.timings_ms = Timings {
            matching: ms,
            setup: Some(base.setup_ms),
            ..Timings::default()
        };
        r
    }

    /// The writer: this thread, the only one that touches the outputs.
    fn write(
        &self,
        rx: mpsc::Receiver<Msg>,
        shared: &Shared,
        mut uses: HashMap<String, usize>,
        outputs: &mut Outputs,
        progress: &mut Progress,
    ) -> anyhow::Result<Tally> {
        let abort_after: Option<usize> = std::env::var(ABORT_ENV).ok().and_then(|v| v.parse().ok());
        let mut finished = vec![false; self.pairs.len()];
        let mut tally = Tally {
            matched: 0,
            failed: 0,
        };
        let mut since_commit = (0usize, Instant::now());
        outputs.begin()?;
        for msg in rx {
            let index = match msg {
                Msg::Image { name, result } => {
                    match result {
                        Ok((f, cam)) => {
                            if let Err(e) = outputs.image(&name, &f, &cam) {
                                outputs.abandon();
                                return Err(e);
                            }
                        }
                        Err(e) => progress.say(&format!("{PREFIX}: {e:#}")),
                    }
                    continue;
                }
                Msg::Pair { index, result } => {
                    let (a, b) = &self.pairs[index];
                    match result {
                        Ok(m) => {
                            outputs.pair(a, b, &m)?;
                            tally.matched += 1;
                            since_commit.0 += 1;
                            if abort_after == Some(tally.matched) {
                                eprintln!("{PREFIX}: {ABORT_ENV}={}: aborting", tally.matched);
                                std::process::abort();
                            }
                        }
                        Err(e) => {
                            tally.failed += 1;
                            progress.say(&format!("{PREFIX}: pair {a} {b} failed: {e:#}"));
                        }
                    }
                    index
                }
            };
            finished[index] = true;
            let (a, b) = &self.pairs[index];
            for n in [a, b] {
                let u = uses.get_mut(n).expect("counted");
                *u -= 1;
                if *u == 0 {
                    self.store.forget(n);
                    let mut ready = shared.shelf.ready.lock().unwrap_or_else(|p| p.into_inner());
                    ready.remove(n);
                }
            }
            let mut f = shared.frontier.load(Ordering::Acquire);
            while f < finished.len() && finished[f] {
                f += 1;
            }
            {
                let moved = &shared.frontier_moved;
                let _g = moved.0.lock().unwrap_or_else(|p| p.into_inner());
                shared.frontier.store(f, Ordering::Release);
            }
            shared.frontier_moved.1.notify_all();
            progress.set(tally.matched + tally.failed);
            if since_commit.0 >= BATCH_PAIRS || since_commit.1.elapsed().as_secs_f64() >= BATCH_SECS
            {
                outputs.commit()?;
                self.log_memory(tally.matched + tally.failed);
                outputs.begin()?;
                since_commit = (0, Instant::now());
            }
        }
        outputs.commit()?;
        self.log_memory(tally.matched + tally.failed);
        Ok(tally)
    }

    /// The soak hook's line ([`SOAK_LOG_ENV`]), when asked for; a failure to write it is
    /// the soak's problem, not the job's.
    fn log_memory(&self, done: usize) {
        let Ok(path) = std::env::var(SOAK_LOG_ENV) else {
            return;
        };
        // VmRSS of /proc/self/status, in KiB (0 where there is none).
        let rss = std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
                line.split_whitespace().nth(1)?.parse::<u64>().ok()
            })
            .unwrap_or(0);
        let gpu =
            self.pipeline.matcher().workspace_bytes() + self.pipeline.extractor().workspace_bytes();
        let line = format!("{done} {rss} {gpu}\n");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path);
        if let Ok(mut f) = file {
            let _ = std::io::Write::write_all(&mut f, line.as_bytes());
        }
    }
}

/// A pair's report file: `NAME0_NAME1.json`, '/' in names as '-'.
fn json_name(a: &str, b: &str) -> String {
    format!("{}_{}.json", a.replace('/', "-"), b.replace('/', "-"))
}
