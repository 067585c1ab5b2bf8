//! One versioned JSON schema for a matched pair, written by the `match_pair`,
//! `match_features` and `match_pairs` examples (cargo feature `serde`).
//!
//! A document names its schema and version (`"schema": "lightglue-wgpu/pair"`,
//! `"version": 1`); fields a tool does not know are absent rather than null
//! (`keypoints0` when the keypoints came from files, `matches0` when not asked for).
//! Scores and thresholds print as the shortest decimal that reads back as the same f32.

use serde::{Deserialize, Serialize};

use crate::gpu::GpuContext;
use crate::matcher::{MatcherConfig, Matches};

/// The schema's name, the `schema` field of every document.
pub const SCHEMA: &str = "lightglue-wgpu/pair";
/// The schema's version, the `version` field; raised when a field changes meaning or goes.
pub const VERSION: u32 = 1;

/// One image of the pair.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImageReport {
    /// The image or feature file as given (a path, or a name under the image folder).
    pub path: String,
    /// Width in pixels (as matched: after the EXIF orientation, when applied).
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Number of keypoints.
    pub keypoints: usize,
}

/// Which points were pruned, and when.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PruningReport {
    /// Points of image 0 dropped before the last layer run.
    pub pruned0: usize,
    /// Points of image 1 dropped before the last layer run.
    pub pruned1: usize,
    /// Layers each point of image 0 took part in (official `prune0`).
    pub prune0: Vec<u32>,
    /// Same for image 1 (official `prune1`).
    pub prune1: Vec<u32>,
}

/// The settings the pair was matched with.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ConfigReport {
    /// The extractor (`disk`, `aliked-n16`, `aliked-n16rot`, `aliked-n32`): the one that
    /// extracted the images, or that the feature files record (absent in older documents).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub extractor: Option<String>,
    /// Keypoints per image at most (absent when the features came from files).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub max_keypoints: Option<usize>,
    /// The extractor's resize of the long side (null: the image's own size; absent for
    /// files).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub resize: Option<Option<u32>>,
    /// The extractor's detection threshold, its default included (absent for files).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub detection_threshold: Option<f32>,
    /// Early-exit confidence α (negative: off).
    pub depth_confidence: f32,
    /// Pruning confidence (negative: off).
    pub width_confidence: f32,
    /// Minimum match score.
    pub filter_threshold: f32,
    /// Prune only images with at least this many points.
    pub prune_min_points: usize,
    /// Whether the images were turned upright by their EXIF orientation (absent for files).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub exif_orientation: Option<bool>,
}

impl ConfigReport {
    /// The matcher's part of the settings (the extractor's fields unset).
    pub fn from_matcher(c: &MatcherConfig) -> Self {
        Self {
            extractor: None,
            max_keypoints: None,
            resize: None,
            detection_threshold: None,
            depth_confidence: c.depth_confidence,
            width_confidence: c.width_confidence,
            filter_threshold: c.filter_threshold,
            prune_min_points: c.prune_min_points,
            exif_orientation: None,
        }
    }
}

/// Milliseconds per stage; a stage a tool does not have is absent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Reading the inputs (images or feature files).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub load: Option<f64>,
    /// Device, weights and kernels.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub setup: Option<f64>,
    /// Both extractions.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub extract: Option<f64>,
    /// Extraction of image 0.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub extract0: Option<f64>,
    /// Extraction of image 1.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub extract1: Option<f64>,
    /// The matcher's call.
    #[serde(rename = "match")]
    pub matching: f64,
    /// Drawing and encoding the picture.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub viz: Option<f64>,
    /// The whole run.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub total: Option<f64>,
}

/// The adapter that ran it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DeviceReport {
    /// Adapter name (`llvmpipe (LLVM 19.1.7, 256 bits)`, a GPU's name).
    pub adapter: String,
    /// wgpu backend (`Vulkan`, `Metal`, `Dx12`).
    pub backend: String,
    /// `Cpu`, `DiscreteGpu`, ...
    pub device_type: String,
    /// Driver and version, as the adapter reports them.
    #[serde(default)]
    pub driver: String,
}

impl DeviceReport {
    /// What `gpu`'s adapter says about itself.
    pub fn of(gpu: &GpuContext) -> Self {
        let a = gpu.adapter();
        Self {
            adapter: a.name.clone(),
            backend: format!("{:?}", a.backend),
            device_type: format!("{:?}", a.device_type),
            driver: a.driver.clone(),
        }
    }
}

/// One matched pair: the document the examples write.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    /// [`SCHEMA`].
    pub schema: String,
    /// [`VERSION`].
    pub version: u32,
    /// Image 0.
    pub image0: ImageReport,
    /// Image 1.
    pub image1: ImageReport,
    /// Number of matches.
    pub num_matches: usize,
    /// Layers run (official `stop`).
    pub stop_layer: usize,
    /// Layers of the model.
    pub n_layers: usize,
    /// Pruned points.
    pub pruning: PruningReport,
    /// Matched pairs (index in image 0, index in image 1), by increasing first index.
    pub matches: Vec<[u32; 2]>,
    /// Score of each match.
    pub scores: Vec<f32>,
    /// Per point of image 0, its match or −1 (official `matches0`), when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub matches0: Option<Vec<i32>>,
    /// Per point of image 1, its match or −1 (official `matches1`), when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub matches1: Option<Vec<i32>>,
    /// Keypoints of image 0 in pixels (OpenCV's convention: pixel centres at integers),
    /// rounded to 1/1000 pixel; absent when they came from files.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub keypoints0: Option<Vec<[f32; 2]>>,
    /// Keypoints of image 1.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub keypoints1: Option<Vec<[f32; 2]>>,
    /// The settings.
    pub config: ConfigReport,
    /// Where the time went.
    pub timings_ms: Timings,
    /// The adapter.
    pub device: DeviceReport,
    /// The picture written, if any.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub viz: Option<String>,
}

/// Keypoints rounded to 1/1000 pixel, as the report stores them.
pub fn rounded(k: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let r = |v: f32| ((v as f64 * 1000.0).round() / 1000.0) as f32;
    k.iter().map(|p| [r(p[0]), r(p[1])]).collect()
}

impl PairReport {
    /// The report of `m`, with the image entries, settings, timings and device to fill in
    /// (their defaults are empty).
    pub fn new(m: &Matches, n_layers: usize, config: ConfigReport, device: DeviceReport) -> Self {
        let stop = m.stop_layer;
        let pruned = |p: &[u32]| p.iter().filter(|&&l| (l as usize) < stop).count();
        Self {
            schema: SCHEMA.to_string(),
            version: VERSION,
            image0: ImageReport {
                keypoints: m.matches0.len(),
                ..Default::default()
            },
            image1: ImageReport {
                keypoints: m.matches1.len(),
                ..Default::default()
            },
            num_matches: m.matches.len(),
            stop_layer: stop,
            n_layers,
            pruning: PruningReport {
                pruned0: pruned(&m.prune0),
                pruned1: pruned(&m.prune1),
                prune0: m.prune0.clone(),
                prune1: m.prune1.clone(),
            },
            matches: m.matches.clone(),
            scores: m.scores.clone(),
            matches0: None,
            matches1: None,
            keypoints0: None,
            keypoints1: None,
            config,
            timings_ms: Timings::default(),
            device,
            viz: None,
        }
    }

    /// Checks the schema name and version of a parsed document.
    pub fn check_version(&self) -> Result<(), String> {
        if self.schema != SCHEMA || self.version != VERSION {
            return Err(format!(
                "schema {} version {}; this build reads {SCHEMA} version {VERSION}",
                self.schema, self.version
            ));
        }
        Ok(())
    }
}
