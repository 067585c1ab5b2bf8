//! Images in, matches out, for many pairs: one GPU context, one DISK extractor and one
//! matcher reused, and a [`FeatureStore`] so that each image is extracted once.
//!
//! ```no_run
//! use lightglue_wgpu::pipeline::{FeatureStore, Pipeline, PipelineConfig};
//! use lightglue_wgpu::GpuContext;
//!
//! let gpu = GpuContext::new()?;
//! let pipeline = Pipeline::pretrained(&gpu, PipelineConfig::default())?;
//! let store = FeatureStore::in_memory();
//! let a = pipeline.features(&store, "a.jpg", "images/a.jpg".as_ref())?;
//! let b = pipeline.features(&store, "b.jpg", "images/b.jpg".as_ref())?;
//! let m = pipeline.match_features(&a, &b)?;
//! println!("{} matches", m.matches.len());
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```
//!
//! Feature files are safetensors with `keypoints` (f32 `[N, 2]`, pixels x, y), `descriptors`
//! (f32 `[N, D]`), `image_size` (f32 `[2]`, width, height) and `scores` (f32 `[N]`): what
//! [`ImageFeatures`] writes and reads.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::extract::disk::{Disk, DiskConfig};
use crate::features::ImageFeatures;
use crate::gpu::GpuContext;
use crate::io::image::{self as image_io, LoadOptions, LoadedImage};
use crate::matcher::{Matcher, MatcherConfig, Matches};
use crate::weights::pretrained::Pretrained;
use crate::weights::Weights;

/// Features by image name, in memory and optionally in a folder of feature files
/// (`DIR/<name>.safetensors`) that outlives the process: a later job reads them instead of
/// extracting again.
#[derive(Debug, Default)]
pub struct FeatureStore {
    dir: Option<PathBuf>,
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
            mem: Mutex::default(),
        }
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

    /// The features of `name`: from memory, else from the folder's file (then kept in
    /// memory); `None` when neither has them.
    pub fn get(&self, name: &str) -> Result<Option<Arc<ImageFeatures>>> {
        if let Some(f) = self.mem().get(name) {
            return Ok(Some(f.clone()));
        }
        match self.path_for(name) {
            Some(p) if p.exists() => {
                let f = Arc::new(ImageFeatures::read(&p)?);
                self.mem().insert(name.to_string(), f.clone());
                Ok(Some(f))
            }
            _ => Ok(None),
        }
    }

    /// Keeps `features` for `name` (and writes its file when the store has a folder).
    pub fn insert(&self, name: &str, features: ImageFeatures) -> Result<Arc<ImageFeatures>> {
        if let Some(p) = self.path_for(name) {
            features.write(p)?;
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
    /// How DISK extracts.
    pub disk: DiskConfig,
    /// How LightGlue matches.
    pub matcher: MatcherConfig,
    /// How images are read (EXIF orientation).
    pub load: LoadOptions,
}

/// DISK + LightGlue on one device, built once and shared (`Send + Sync`: extraction calls
/// are serialised by the extractor, matching calls run side by side, each with its own
/// workspace).
pub struct Pipeline {
    gpu: GpuContext,
    disk: Disk,
    matcher: Matcher,
    config: PipelineConfig,
}

impl Pipeline {
    /// A pipeline of an extractor and a matcher built on `gpu`.
    pub fn new(gpu: &GpuContext, disk: Disk, matcher: Matcher, config: PipelineConfig) -> Self {
        Self {
            gpu: gpu.clone(),
            disk,
            matcher,
            config,
        }
    }

    /// DISK and DISK LightGlue from weight files (`disk_depth.safetensors`,
    /// `disk_lightglue.safetensors`).
    pub fn from_files(
        gpu: &GpuContext,
        disk_weights: impl AsRef<Path>,
        matcher_weights: impl AsRef<Path>,
        config: PipelineConfig,
    ) -> Result<Self> {
        // One after the other: built side by side on two threads, they took longer on
        // lavapipe (46 s against 34 s for the pair command's first run), whose single queue
        // thread compiles every pipeline at its first dispatch.
        let disk = Disk::from_file(gpu, disk_weights)?;
        let matcher = Matcher::new(
            gpu,
            &Weights::from_file(matcher_weights)?,
            config.matcher.clone(),
        )?;
        Ok(Self::new(gpu, disk, matcher, config))
    }

    /// The released DISK and DISK LightGlue weights, from the cache (fetched when absent).
    pub fn pretrained(gpu: &GpuContext, config: PipelineConfig) -> Result<Self> {
        Self::from_files(
            gpu,
            Pretrained::DiskDepth.path()?,
            Pretrained::DiskLightGlue.path()?,
            config,
        )
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// The extractor.
    pub fn disk(&self) -> &Disk {
        &self.disk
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

    /// DISK features of an RGB image.
    pub fn extract(&self, image: &image::RgbImage) -> Result<ImageFeatures> {
        self.disk.extract_rgb8(
            image.as_raw(),
            image.width(),
            image.height(),
            &self.config.disk,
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
    /// extracted and kept there.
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
}
