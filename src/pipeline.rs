//! Images in, matches out, for many pairs: one GPU context, one extractor ([`Extractor`]:
//! DISK or an ALIKED model, chosen by [`ExtractorKind`]) and the matcher trained on its
//! descriptors reused, and a [`FeatureStore`] so that each image is extracted once.
//!
//! ```no_run
//! use lightglue_wgpu::extract::{ExtractOptions, ExtractorKind};
//! use lightglue_wgpu::pipeline::{FeatureStore, Pipeline, PipelineConfig};
//! use lightglue_wgpu::GpuContext;
//!
//! let gpu = GpuContext::new()?;
//! // DISK by default; ALIKED with aliked_lightglue here.
//! let config = PipelineConfig {
//!     extractor: "aliked-n16".parse::<ExtractorKind>()?,
//!     extract: ExtractOptions {
//!         max_keypoints: Some(1024),
//!         ..ExtractOptions::default()
//!     },
//!     ..PipelineConfig::default()
//! };
//! let pipeline = Pipeline::pretrained(&gpu, config)?;
//! let settings = pipeline.config().feature_settings(); // recorded in each file
//! let store = FeatureStore::with_dir("features").with_settings(settings);
//! let a = pipeline.features(&store, "a.jpg", "images/a.jpg".as_ref())?;
//! let b = pipeline.features(&store, "b.jpg", "images/b.jpg".as_ref())?;
//! let m = pipeline.match_features(&a, &b)?;
//! println!("{} matches", m.matches.len());
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```
//!
//! The matcher follows the extractor ([`ExtractorKind::matcher_weights`]: `disk_lightglue`
//! for DISK, `aliked_lightglue` for every ALIKED model). An extractor whose descriptors the
//! matcher does not take is refused before anything is built: `aliked-t16` (64-D), since the
//! released LightGlue takes 128-D ALIKED descriptors ([`PipelineConfig::check`]).
//!
//! Feature files are safetensors with `keypoints` (f32 `[N, 2]`, pixels x, y), `descriptors`
//! (f32 `[N, D]`), `image_size` (f32 `[2]`, width, height) and `scores` (f32 `[N]`): what
//! [`ImageFeatures`] writes and reads. A store given settings
//! ([`FeatureStore::with_settings`], [`PipelineConfig::feature_settings`]) records them in
//! each file's metadata (`extractor = disk`, `max_keypoints = 2048`, ...) and refuses a file
//! recorded with others; a file without an `extractor` entry (written before it was
//! recorded, or by [`ImageFeatures::write`]) counts as DISK's.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::extract::{self, ExtractOptions, Extractor, ExtractorKind};
use crate::features::{ImageFeatures, EXTRACTOR_KEY};
use crate::gpu::GpuContext;
use crate::io::image::{self as image_io, LoadOptions, LoadedImage};
use crate::matcher::{Matcher, MatcherConfig, Matches};
use crate::tensors::TensorFile;
use crate::weights::Weights;

/// Descriptor width of the released matchers: `disk_lightglue` and `aliked_lightglue` both
/// take 128-D descriptors (`input_proj` `[256, 128]`).
const RELEASED_MATCHER_DIM: usize = 128;

/// Features by image name, in memory and optionally in a folder of feature files
/// (`DIR/<name>.safetensors`) that outlives the process: a later job reads them instead of
/// extracting again.
#[derive(Debug, Default)]
pub struct FeatureStore {
    dir: Option<PathBuf>,
    settings: BTreeMap<String, String>,
    mem: Mutex<HashMap<String, Arc<ImageFeatures>>>,
}

impl FeatureStore {
    /// A store in memory only.
    pub fn in_memory() -> Self {
        Self::default()
    }

    /// A store that also keeps each image's features in `dir` (created when needed).
    pub fn with_dir(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: Some(dir.into()),
            ..Self::default()
        }
    }

    /// The store, recording `settings` (what decided the features:
    /// [`PipelineConfig::feature_settings`]) in the metadata of each file it writes, and
    /// refusing a file that records others ([`FeatureStore::check_recorded`]).
    pub fn with_settings(mut self, settings: BTreeMap<String, String>) -> Self {
        self.settings = settings;
        self
    }

    /// The settings its files record and must agree with (empty: none).
    pub fn settings(&self) -> &BTreeMap<String, String> {
        &self.settings
    }

    /// Checks what the feature file `path` records (`recorded(key)`: its metadata entry)
    /// against the store's settings, the extractor first: a different value is refused,
    /// naming both. A file with no `extractor` entry counts as DISK's (the files written
    /// before it was recorded); any other entry it lacks is not checked.
    pub fn check_recorded<'a>(
        &self,
        path: &Path,
        recorded: impl Fn(&str) -> Option<&'a str>,
    ) -> Result<()> {
        let mut keys: Vec<(&String, &String)> = self.settings.iter().collect();
        keys.sort_by_key(|(k, _)| k.as_str() != EXTRACTOR_KEY);
        for (k, v) in keys {
            let was = match recorded(k) {
                Some(was) => was,
                None if k == EXTRACTOR_KEY => ExtractorKind::Disk.name(),
                None => continue,
            };
            if was != v {
                return Err(Error::InvalidInput(format!(
                    "{}: extracted with {k} = {was}, this run has {k} = {v}; use another feature folder or the same settings",
                    path.display()
                )));
            }
        }
        Ok(())
    }

    /// The feature file of `name`, when the store has a folder.
    pub fn path_for(&self, name: &str) -> Option<PathBuf> {
        self.dir
            .as_ref()
            .map(|d| d.join(format!("{name}.safetensors")))
    }

    fn mem(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<ImageFeatures>>> {
        self.mem.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The features of `name`: from memory, else from the folder's file (checked against the
    /// store's settings, then kept in memory); `None` when neither has them.
    pub fn get(&self, name: &str) -> Result<Option<Arc<ImageFeatures>>> {
        if let Some(f) = self.mem().get(name) {
            return Ok(Some(f.clone()));
        }
        match self.path_for(name) {
            Some(p) if p.exists() => {
                let file = TensorFile::open(&p)?;
                self.check_recorded(&p, |k| file.metadata(k))?;
                let f = Arc::new(ImageFeatures::from_tensors(&file)?);
                self.mem().insert(name.to_string(), f.clone());
                Ok(Some(f))
            }
            _ => Ok(None),
        }
    }

    /// Keeps `features` for `name` (and writes its file, with the store's settings, when the
    /// store has a folder).
    pub fn insert(&self, name: &str, features: ImageFeatures) -> Result<Arc<ImageFeatures>> {
        if let Some(p) = self.path_for(name) {
            features.write_with(p, &self.settings)?;
        }
        let f = Arc::new(features);
        self.mem().insert(name.to_string(), f.clone());
        Ok(f)
    }

    /// The features of `name`, computed by `make` when the store has none.
    pub fn get_or_insert_with(
        &self,
        name: &str,
        make: impl FnOnce() -> Result<ImageFeatures>,
    ) -> Result<Arc<ImageFeatures>> {
        match self.get(name)? {
            Some(f) => Ok(f),
            None => self.insert(name, make()?),
        }
    }

    /// Drops `name` from memory (its file, if any, stays).
    pub fn forget(&self, name: &str) {
        self.mem().remove(name);
    }

    /// Number of images held in memory.
    pub fn len(&self) -> usize {
        self.mem().len()
    }

    /// Whether memory holds none.
    pub fn is_empty(&self) -> bool {
        self.mem().is_empty()
    }
}

/// The pipeline's settings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PipelineConfig {
    /// Which extractor (DISK by default); the matcher follows it
    /// ([`ExtractorKind::matcher_weights`]).
    pub extractor: ExtractorKind,
    /// How it extracts.
    pub extract: ExtractOptions,
    /// How LightGlue matches.
    pub matcher: MatcherConfig,
    /// How images are read (EXIF orientation).
    pub load: LoadOptions,
}

impl PipelineConfig {
    /// The detection threshold extraction uses: [`ExtractOptions::detection_threshold`], else
    /// the extractor's default.
    pub fn detection_threshold(&self) -> f32 {
        self.extract
            .detection_threshold
            .unwrap_or_else(|| self.extractor.default_threshold())
    }

    /// Refuses, before anything is built or read, what cannot run with the released weights:
    /// an extractor whose descriptors its released matcher does not take (`aliked-t16`: 64-D,
    /// and the released LightGlue takes 128-D ALIKED descriptors), a detection threshold that
    /// is not finite (for ALIKED: not positive).
    pub fn check(&self) -> Result<()> {
        self.check_options()?;
        check_released_matcher(self.extractor)
    }

    fn check_options(&self) -> Result<()> {
        let t = self.detection_threshold();
        match self.extractor {
            _ if !t.is_finite() => Err(Error::InvalidInput(format!(
                "the detection threshold must be finite, is {t}"
            ))),
            ExtractorKind::Aliked(_) if t <= 0.0 => Err(Error::InvalidInput(format!(
                "{}: the detection threshold must be positive (ALIKED's top-k mode is not offered), is {t}",
                self.extractor
            ))),
            _ => Ok(()),
        }
    }

    /// The settings that decide an image's features, as text: `extractor` (its name),
    /// `max_keypoints` (a count, or `none`), `resize` (`Some(1024)` or `None`, as Rust debug
    /// prints them), `detection_threshold` (the one used, default included) and
    /// `exif_orientation`. Feature stores record them in their files, and the `lightglue
    /// pairs` job in its outputs.
    pub fn feature_settings(&self) -> BTreeMap<String, String> {
        let e = &self.extract;
        [
            (EXTRACTOR_KEY, self.extractor.name().to_string()),
            (
                "max_keypoints",
                e.max_keypoints
                    .map_or_else(|| "none".to_string(), |n| n.to_string()),
            ),
            ("resize", format!("{:?}", e.resize)),
            (
                "detection_threshold",
                self.detection_threshold().to_string(),
            ),
            (
                "exif_orientation",
                self.load.apply_exif_orientation.to_string(),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// Refuses an extractor whose descriptors the released LightGlue trained for it
/// ([`ExtractorKind::matcher_weights`]) does not take: `aliked-t16`, whose descriptors are
/// 64-D where the released LightGlue takes 128-D ALIKED descriptors.
pub fn check_released_matcher(kind: ExtractorKind) -> Result<()> {
    let (family, dim) = match kind {
        ExtractorKind::Disk => ("DISK", RELEASED_MATCHER_DIM),
        ExtractorKind::Aliked(_) => ("ALIKED", RELEASED_MATCHER_DIM),
        // The released superpoint_lightglue takes SuperPoint's 256-D descriptors.
        ExtractorKind::SuperPoint => ("SuperPoint", crate::extract::superpoint::DESC_DIM),
    };
    let file = kind.matcher_weights().cache_name();
    let stem = file.strip_suffix(".safetensors").unwrap_or(file);
    check_descriptor_width(
        kind,
        dim,
        &format!("the released LightGlue for {family} ({stem})"),
        &format!("{family} descriptors"),
    )
}

/// Refuses `kind` for a matcher taking `input_dim`-wide descriptors when its own are another
/// width, naming the extractors of the same family that fit.
fn check_descriptor_width(
    kind: ExtractorKind,
    input_dim: usize,
    matcher: &str,
    what: &str,
) -> Result<()> {
    let d = kind.descriptor_dim();
    if d == input_dim {
        return Ok(());
    }
    let fits: Vec<&str> = ExtractorKind::ALL
        .into_iter()
        .filter(|k| {
            k.matcher_weights() == kind.matcher_weights() && k.descriptor_dim() == input_dim
        })
        .map(|k| k.name())
        .collect();
    let hint = match fits.split_last() {
        None => String::new(),
        Some((last, [])) => format!("; use {last}"),
        Some((last, rest)) => format!("; use {} or {last}", rest.join(", ")),
    };
    Err(Error::InvalidInput(format!(
        "{kind} gives {d}-D descriptors, but {matcher} takes {input_dim}-D {what}{hint}"
    )))
}

/// An extractor + LightGlue on one device, built once and shared (`Send + Sync`: extraction
/// calls are serialised by the extractor, matching calls run side by side, each with its own
/// workspace).
pub struct Pipeline {
    gpu: GpuContext,
    extractor: Box<dyn Extractor>,
    matcher: Matcher,
    config: PipelineConfig,
}

impl Pipeline {
    /// A pipeline of an extractor and a matcher built on `gpu`. Refuses an extractor other
    /// than [`PipelineConfig::extractor`], or one whose descriptors the matcher does not take.
    pub fn new(
        gpu: &GpuContext,
        extractor: Box<dyn Extractor>,
        matcher: Matcher,
        config: PipelineConfig,
    ) -> Result<Self> {
        if extractor.kind() != config.extractor {
            return Err(Error::InvalidInput(format!(
                "the extractor is {}, the settings say {}",
                extractor.kind(),
                config.extractor
            )));
        }
        let input_dim = matcher.variant().input_dim;
        check_descriptor_width(config.extractor, input_dim, "the matcher", "descriptors")?;
        Ok(Self {
            gpu: gpu.clone(),
            extractor,
            matcher,
            config,
        })
    }

    /// The extractor [`PipelineConfig::extractor`] and a matcher from weight files (for
    /// DISK `disk_depth.safetensors` and `disk_lightglue.safetensors`; for ALIKED the model's
    /// converted checkpoint and `aliked_lightglue.safetensors`). The matcher's weights are
    /// read first: an extractor whose descriptors they do not take is refused before the GPU
    /// builds anything.
    pub fn from_files(
        gpu: &GpuContext,
        extractor_weights: impl AsRef<Path>,
        matcher_weights: impl AsRef<Path>,
        config: PipelineConfig,
    ) -> Result<Self> {
        config.check_options()?;
        let matcher_weights = matcher_weights.as_ref();
        let weights = Weights::from_file(matcher_weights)?;
        check_descriptor_width(
            config.extractor,
            weights.variant.input_dim,
            &format!("the matcher weights {}", matcher_weights.display()),
            "descriptors",
        )?;
        // One after the other: built side by side on two threads, they took longer on
        // lavapipe (46 s against 34 s for the pair command's first run), whose single queue
        // thread compiles every pipeline at its first dispatch.
        let extractor = extract::from_file(gpu, config.extractor, extractor_weights)?;
        let matcher = Matcher::new(gpu, &weights, config.matcher.clone())?;
        Self::new(gpu, extractor, matcher, config)
    }

    /// The released weights of [`PipelineConfig::extractor`] and of the LightGlue trained on
    /// its descriptors, from the cache (fetched when absent); refused first when they cannot
    /// run together ([`PipelineConfig::check`]).
    pub fn pretrained(gpu: &GpuContext, config: PipelineConfig) -> Result<Self> {
        config.check()?;
        let kind = config.extractor;
        Self::from_files(
            gpu,
            kind.weights().path()?,
            kind.matcher_weights().path()?,
            config,
        )
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// The extractor.
    pub fn extractor(&self) -> &dyn Extractor {
        self.extractor.as_ref()
    }

    /// The matcher.
    pub fn matcher(&self) -> &Matcher {
        &self.matcher
    }

    /// The settings.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// Reads an image as [`PipelineConfig::load`] says.
    pub fn load(&self, path: &Path) -> Result<LoadedImage> {
        image_io::load(path, &self.config.load)
    }

    /// The extractor's features of an RGB image.
    pub fn extract(&self, image: &image::RgbImage) -> Result<ImageFeatures> {
        self.extractor.extract_rgb8(
            image.as_raw(),
            image.width(),
            image.height(),
            &self.config.extract,
        )
    }

    /// Reads and extracts an image; errors name the file.
    pub fn load_and_extract(&self, path: &Path) -> Result<(LoadedImage, ImageFeatures)> {
        let img = self.load(path)?;
        let f = self.extract(&img.rgb).map_err(|e| match e {
            Error::InvalidInput(m) => Error::InvalidInput(format!("{}: {m}", path.display())),
            e => e,
        })?;
        Ok((img, f))
    }

    /// The features of image `name` (read from `path`): from `store` when it has them, else
    /// extracted and kept there. Give a store with a folder this pipeline's
    /// [`PipelineConfig::feature_settings`] ([`FeatureStore::with_settings`]), so that it
    /// refuses files extracted otherwise.
    pub fn features(
        &self,
        store: &FeatureStore,
        name: &str,
        path: &Path,
    ) -> Result<Arc<ImageFeatures>> {
        store.get_or_insert_with(name, || Ok(self.load_and_extract(path)?.1))
    }

    /// Matches two images' features.
    pub fn match_features(&self, a: &ImageFeatures, b: &ImageFeatures) -> Result<Matches> {
        self.matcher.match_features(&a.features(), &b.features())
    }

    /// Matches pairs of images' features as one batch ([`Matcher::match_batch`]): each pair's
    /// result, or its own error.
    pub fn match_batch(&self, pairs: &[(&ImageFeatures, &ImageFeatures)]) -> Vec<Result<Matches>> {
        let views: Vec<_> = pairs
            .iter()
            .map(|(a, b)| (a.features(), b.features()))
            .collect();
        self.matcher.match_batch(&views)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> ImageFeatures {
        ImageFeatures {
            keypoints: (0..n).map(|i| [i as f32 + 0.25, 2.0 * i as f32]).collect(),
            scores: (0..n).map(|i| i as f32 * 0.5).collect(),
            descriptors: (0..n * 4).map(|i| i as f32 / 7.0).collect(),
            descriptor_dim: 4,
            image_size: [640, 480],
            scale_orientation: None,
        }
    }

    #[test]
    fn feature_files_round_trip() {
        let dir = std::env::temp_dir().join(format!("lg-features-{}", std::process::id()));
        for n in [0, 1, 5] {
            let f = sample(n);
            let p = dir.join(format!("sub/f{n}.safetensors"));
            f.write(&p).unwrap();
            assert_eq!(ImageFeatures::read(&p).unwrap(), f);
        }
        let store = FeatureStore::with_dir(&dir);
        let a = store
            .get_or_insert_with("x/a.jpg", || Ok(sample(3)))
            .unwrap();
        assert!(dir.join("x/a.jpg.safetensors").exists());
        let again = FeatureStore::with_dir(&dir);
        let b = again
            .get_or_insert_with("x/a.jpg", || panic!("read from the folder, not extracted"))
            .unwrap();
        assert_eq!(a, b);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_store_with_settings_records_them_and_refuses_other_ones() {
        let dir = std::env::temp_dir().join(format!("lg-store-settings-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let disk = PipelineConfig::default();
        let aliked = PipelineConfig {
            extractor: "aliked-n16".parse().unwrap(),
            ..PipelineConfig::default()
        };
        let store = FeatureStore::with_dir(&dir).with_settings(disk.feature_settings());
        store.insert("a.jpg", sample(3)).unwrap();
        let file = TensorFile::open(dir.join("a.jpg.safetensors")).unwrap();
        assert_eq!(file.metadata("extractor"), Some("disk"));
        assert_eq!(file.metadata("max_keypoints"), Some("2048"));
        assert_eq!(
            file.metadata("format"),
            Some(crate::features::FEATURE_FORMAT)
        );
        assert_eq!(
            crate::extract::recorded_extractor(&file).unwrap(),
            Some(ExtractorKind::Disk)
        );
        // Read back by a store of the same settings, refused by one of another extractor
        // (named first, though the threshold differs too).
        let same = FeatureStore::with_dir(&dir).with_settings(disk.feature_settings());
        assert_eq!(*same.get("a.jpg").unwrap().unwrap(), sample(3));
        let other = FeatureStore::with_dir(&dir).with_settings(aliked.feature_settings());
        let e = other.get("a.jpg").unwrap_err().to_string();
        assert!(
            e.contains("extracted with extractor = disk, this run has extractor = aliked-n16"),
            "{e}"
        );
        // A file without settings (ImageFeatures::write) counts as DISK's.
        sample(2).write(dir.join("b.jpg.safetensors")).unwrap();
        assert!(same.get("b.jpg").unwrap().is_some());
        let e = other.get("b.jpg").unwrap_err().to_string();
        assert!(e.contains("extractor = disk"), "{e}");
        // Other extraction options are refused too.
        let mut fewer = disk.clone();
        fewer.extract.max_keypoints = Some(512);
        let e = FeatureStore::with_dir(&dir)
            .with_settings(fewer.feature_settings())
            .get("a.jpg")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("max_keypoints = 2048, this run has max_keypoints = 512"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn feature_settings_name_the_extractor_and_its_threshold() {
        let s = PipelineConfig::default().feature_settings();
        let want = [
            ("detection_threshold", "0"),
            ("exif_orientation", "true"),
            ("extractor", "disk"),
            ("max_keypoints", "2048"),
            ("resize", "Some(1024)"),
        ];
        let got: Vec<(&str, &str)> = s.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        assert_eq!(got, want);
        let c = PipelineConfig {
            extractor: "aliked-n32".parse().unwrap(),
            extract: ExtractOptions {
                max_keypoints: None,
                resize: None,
                detection_threshold: None,
            },
            ..PipelineConfig::default()
        };
        let s = c.feature_settings();
        assert_eq!(s["extractor"], "aliked-n32");
        assert_eq!(s["detection_threshold"], "0.2");
        assert_eq!(s["max_keypoints"], "none");
        assert_eq!(s["resize"], "None");
    }

    #[test]
    fn extractors_the_released_matchers_cannot_take_are_refused() {
        for kind in ExtractorKind::ALL {
            let c = PipelineConfig {
                extractor: kind,
                ..PipelineConfig::default()
            };
            match kind {
                ExtractorKind::Aliked(crate::AlikedModel::T16) => {
                    let e = c.check().unwrap_err().to_string();
                    assert_eq!(
                        e,
                        "invalid input: aliked-t16 gives 64-D descriptors, but the released LightGlue for ALIKED (aliked_lightglue) takes 128-D ALIKED descriptors; use aliked-n16, aliked-n16rot or aliked-n32"
                    );
                }
                _ => c.check().unwrap(),
            }
        }
        let bad = PipelineConfig {
            extractor: "aliked-n16".parse().unwrap(),
            extract: ExtractOptions {
                detection_threshold: Some(0.0),
                ..ExtractOptions::default()
            },
            ..PipelineConfig::default()
        };
        assert!(bad.check().unwrap_err().to_string().contains("positive"));
        let disk_at_zero = PipelineConfig {
            extract: bad.extract,
            ..PipelineConfig::default()
        };
        disk_at_zero.check().unwrap();
    }
}
