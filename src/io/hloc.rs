//! hloc's feature and match files (cargo feature `hdf5`, on the system's HDF5 library):
//! `features.h5` and `matches.h5` in the layout of [hloc](https://github.com/cvg/Hierarchical-Localization),
//! so that hloc's readers (`hloc.utils.io.get_keypoints`, `get_matches`), its matcher
//! (`match_features.FeaturePairsDataset`) and its COLMAP import (`triangulation`,
//! `reconstruction`) take them as they take hloc's own.
//!
//! The layout follows hloc at commit c13273b (2025-12-10):
//! - `hloc/extract_features.py` (`main`): one group per image name, created with h5py's
//!   `create_group(name)`, which nests a group per `/` of the name (`sub/a.jpg` is group
//!   `sub`, then `a.jpg`). Datasets: `keypoints` `[N, 2]` (x, y in pixels of the original
//!   image, pixel centres at integers: hloc adds 0.5 only when importing into COLMAP),
//!   `descriptors` `[D, N]` (transposed: `hloc/extractors/disk.py` returns
//!   `descriptors.t()`), `keypoint_scores` `[N]` (the name DISK's wrapper gives its
//!   detection scores) and `image_size` int64 `[2]` (width, height). Floats are float32, or
//!   float16 when extracted with `as_half` ([`Precision`]). The `keypoints` dataset has an
//!   attribute `uncertainty`, float32: the extractor's detection noise (1 for DISK) times the
//!   mean of original size / resized size ([`keypoint_uncertainty`]).
//! - `hloc/match_features.py` (`writer_fn`): one group per pair, key
//!   [`names_to_pair`]`(name0, name1)`, with `matches0` int16 `[N0]` (index into image 1's
//!   keypoints, −1 for none) and `matching_scores0` float16 `[N0]`.
//! - `hloc/utils/io.py` (`find_pair`): a pair is looked up under `names_to_pair(name0,
//!   name1)`, then the reversed key (then its matches are flipped), then the older keys of
//!   [`names_to_pair_old`]. [`MatchFile::find_pair`] does the same, so a pair written either
//!   way round is found and never written twice.
//!
//! Both files carry the job's settings as a root attribute ([`SETTINGS_ATTR`]; hloc reads
//! only groups, so it does not see it): a rerun with other settings is refused, as for the
//! COLMAP database. HDF5 has no journal, so [`HlocFiles::write_batch`] keeps the files
//! closed between batches: a job killed between two batches leaves both files readable
//! and consistent (never a pair without its images' features).

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use half::f16;
use hdf5::types::VarLenUnicode;
use hdf5_metno as hdf5;

use crate::features::ImageFeatures;

/// The feature file's name in an `--h5` folder.
pub const FEATURES_FILE: &str = "features.h5";
/// The match file's name in an `--h5` folder.
pub const MATCHES_FILE: &str = "matches.h5";
/// Root attribute of both files: the job's settings, `key=value` lines sorted by key.
pub const SETTINGS_ATTR: &str = "lightglue_wgpu_job";
/// hloc's `matches0` is int16: image 1 may have at most this many keypoints.
pub const MAX_MATCH_INDEX: usize = i16::MAX as usize + 1;

/// A failed operation on an h5 file.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct H5Error {
    /// The file (or folder).
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// `Result` of h5 operations.
pub type H5Result<T> = std::result::Result<T, H5Error>;

/// hloc's `names_to_pair` (`hloc/utils/parsers.py`): `/` in the names becomes `-`, and the
/// two are joined by `/`, so the pair is a group in a group.
pub fn names_to_pair(name0: &str, name1: &str) -> String {
    format!("{}/{}", name0.replace('/', "-"), name1.replace('/', "-"))
}

/// hloc's `names_to_pair_old`: the same joined by `_` (older files; read, never written).
pub fn names_to_pair_old(name0: &str, name1: &str) -> String {
    format!("{}_{}", name0.replace('/', "-"), name1.replace('/', "-"))
}

/// The pairs whose key (or reversed key) an earlier pair of `pairs` already has, as
/// (index, key, index of the earlier pair): names that differ only by `/` against `-`
/// share one key under [`names_to_pair`], so such a pair cannot be stored beside the other.
pub fn key_collisions(pairs: &[(String, String)]) -> Vec<(usize, String, usize)> {
    let mut keys: std::collections::HashMap<String, usize> = Default::default();
    let mut out = Vec::new();
    for (i, (a, b)) in pairs.iter().enumerate() {
        let key = names_to_pair(a, b);
        match [key.clone(), names_to_pair(b, a)]
            .into_iter()
            .find_map(|k| keys.get(&k).map(|&j| (k, j)))
        {
            Some((k, j)) => out.push((i, k, j)),
            None => {
                keys.insert(key, i);
            }
        }
    }
    out
}

/// The float type of the feature datasets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// float32, as hloc's command line writes (`--as_half` unset): lossless.
    #[default]
    Float32,
    /// float16, as hloc's Python `extract_features.main` writes by default (`as_half=True`).
    Float16,
}

impl Precision {
    /// The name recorded in the settings.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Float32 => "float32",
            Precision::Float16 => "float16",
        }
    }

    /// `v` as stored and read back.
    pub fn round(self, v: f32) -> f32 {
        match self {
            Precision::Float32 => v,
            Precision::Float16 => f16::from_f32(v).to_f32(),
        }
    }
}

/// hloc's `uncertainty` of an image of `image_size` extracted at long side `resize`
/// (`None`: not resized): detection noise 1 × the mean of the two axes' original / resized
/// ratios.
pub fn keypoint_uncertainty(image_size: [u32; 2], resize: Option<u32>) -> f32 {
    let [w, h] = image_size;
    let (rw, rh) = match resize {
        Some(side) => crate::extract::disk::preprocess::resized_size(w, h, side),
        None => (w, h),
    };
    // numpy: (original_size / size).astype(np.float32).mean(), in float32.
    let sx = (w as f64 / rw.max(1) as f64) as f32;
    let sy = (h as f64 / rh.max(1) as f64) as f32;
    (sx + sy) / 2.0
}

/// One pair's datasets, as stored (`matches0` widened to i32, scores to f32).
#[derive(Clone, Debug, PartialEq)]
pub struct PairData {
    /// For each keypoint of image 0, its match in image 1 or −1.
    pub matches0: Vec<i32>,
    /// For each keypoint of image 0, its matching score (0 when unmatched), as float16.
    pub matching_scores0: Vec<f32>,
}

impl PairData {
    /// The datasets of a matcher's result (scores rounded to float16, as hloc's `.half()`).
    pub fn of(matches0: &[i32], scores0: &[f32]) -> Self {
        Self {
            matches0: matches0.to_vec(),
            matching_scores0: scores0.iter().map(|&s| f16::from_f32(s).to_f32()).collect(),
        }
    }

    /// The pairs (i, j) of matched keypoints, as hloc's `get_matches` returns them.
    pub fn matches(&self) -> Vec<[u32; 2]> {
        self.matches0
            .iter()
            .enumerate()
            .filter(|(_, &j)| j >= 0)
            .map(|(i, &j)| [i as u32, j as u32])
            .collect()
    }
}

/// An open h5 file (read-write; created when absent).
struct H5 {
    file: hdf5::File,
    path: String,
}

impl H5 {
    fn open(path: &Path) -> H5Result<Self> {
        let shown = path.display().to_string();
        let file = if path.exists() {
            hdf5::File::open_rw(path)
        } else {
            hdf5::File::create_excl(path)
        }
        .map_err(|e| H5Error {
            path: shown.clone(),
            message: format!(
                "cannot open as HDF5 ({e}); HDF5 files have no journal, so a job killed while writing one can leave it unreadable: remove it and run again"
            ),
        })?;
        Ok(Self { file, path: shown })
    }

    fn err(&self, e: impl std::fmt::Display) -> H5Error {
        H5Error {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// The group at `path` (`a/b/c`), when every part of it is a group.
    fn group(&self, path: &str) -> Option<hdf5::Group> {
        let mut g: hdf5::Group = (*self.file).clone();
        for part in path.split('/').filter(|p| !p.is_empty()) {
            if !g.link_exists(part) {
                return None;
            }
            g = g.group(part).ok()?;
        }
        Some(g)
    }

    /// A new group at `path`, replacing what was there (as hloc's `del fd[name]`).
    fn create_group(&self, path: &str) -> H5Result<hdf5::Group> {
        if self.group(path).is_some() {
            self.file.unlink(path).map_err(|e| self.err(e))?;
        }
        self.file
            .create_group_builder()
            .create_intermediate_group(true)
            .create(path)
            .map_err(|e| self.err(format!("group {path}: {e}")))
    }

    fn settings(&self) -> H5Result<Option<BTreeMap<String, String>>> {
        let names = self.file.attr_names().map_err(|e| self.err(e))?;
        if !names.iter().any(|n| n == SETTINGS_ATTR) {
            return Ok(None);
        }
        let text = self
            .file
            .attr(SETTINGS_ATTR)
            .and_then(|a| a.read_scalar::<VarLenUnicode>())
            .map_err(|e| self.err(e))?;
        Ok(Some(
            text.as_str()
                .lines()
                .filter_map(|l| l.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        ))
    }

    /// Records `settings` in a file that has none; else requires the same.
    fn check_settings(&self, settings: &BTreeMap<String, String>) -> H5Result<()> {
        match self.settings()? {
            None => {
                if !self.file.is_empty() {
                    return Err(self.err(
                        "not written by lightglue-wgpu (no job settings); use another --h5 folder",
                    ));
                }
                let text: String = settings.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
                let v: VarLenUnicode = text
                    .parse()
                    .map_err(|e| self.err(format!("settings: {e}")))?;
                self.file
                    .new_attr::<VarLenUnicode>()
                    .create(SETTINGS_ATTR)
                    .and_then(|a| a.write_scalar(&v))
                    .map_err(|e| self.err(e))
            }
            Some(old) => {
                // The extractor first: another one explains every other difference.
                let first = settings.get_key_value("extractor");
                let rest = settings.iter().filter(|(k, _)| k.as_str() != "extractor");
                for (k, v) in first.into_iter().chain(rest) {
                    let was = old.get(k).map(String::as_str).unwrap_or("(unset)");
                    if was != v {
                        return Err(self.err(format!(
                            "written with {k} = {was}, this run has {k} = {v}; use another --h5 folder or the same settings"
                        )));
                    }
                }
                Ok(())
            }
        }
    }

    /// Paths of the groups under the root that hold a dataset `leaf`.
    fn groups_with(&self, leaf: &str) -> H5Result<Vec<String>> {
        fn walk(g: &hdf5::Group, leaf: &str, out: &mut Vec<String>) -> hdf5::Result<()> {
            if g.link_exists(leaf) && g.dataset(leaf).is_ok() {
                out.push(g.name().trim_start_matches('/').to_string());
            }
            for sub in g.groups()? {
                walk(&sub, leaf, out)?;
            }
            Ok(())
        }
        let mut out = Vec::new();
        walk(&self.file, leaf, &mut out).map_err(|e| self.err(e))?;
        out.sort();
        Ok(out)
    }
}

fn write_f32s(
    g: &hdf5::Group,
    name: &str,
    shape: &[usize],
    v: &[f32],
    p: Precision,
) -> hdf5::Result<hdf5::Dataset> {
    match p {
        Precision::Float32 => {
            let ds = g.new_dataset::<f32>().shape(shape).create(name)?;
            ds.write_raw(v)?;
            Ok(ds)
        }
        Precision::Float16 => {
            let ds = g.new_dataset::<f16>().shape(shape).create(name)?;
            let h: Vec<f16> = v.iter().map(|&x| f16::from_f32(x)).collect();
            ds.write_raw(&h)?;
            Ok(ds)
        }
    }
}

/// A dataset's values as f32 (float16 widened) and its shape.
fn read_f32s(g: &hdf5::Group, name: &str) -> hdf5::Result<(Vec<f32>, Vec<usize>)> {
    let ds = g.dataset(name)?;
    Ok((ds.read_raw::<f32>()?, ds.shape()))
}

/// `features.h5`: an image's features by name.
pub struct FeatureFile(H5);

impl FeatureFile {
    /// Opens the file read-write (created when absent).
    pub fn open(path: impl AsRef<Path>) -> H5Result<Self> {
        H5::open(path.as_ref()).map(Self)
    }

    /// Whether image `name` has its features here.
    pub fn contains(&self, name: &str) -> bool {
        self.0
            .group(name)
            .is_some_and(|g| g.link_exists("keypoints"))
    }

    /// The image names (hloc's `list_h5_names`: the groups holding datasets), sorted.
    pub fn names(&self) -> H5Result<Vec<String>> {
        self.0.groups_with("keypoints")
    }

    /// Writes image `name`'s features (replacing any), floats as `precision` says,
    /// `uncertainty` as the keypoints' attribute ([`keypoint_uncertainty`]).
    pub fn write(
        &self,
        name: &str,
        f: &ImageFeatures,
        precision: Precision,
        uncertainty: f32,
    ) -> H5Result<()> {
        let (n, d) = (f.len(), f.descriptor_dim);
        if f.descriptors.len() != n * d || f.scores.len() != n {
            return Err(self.0.err(format!(
                "{name}: {n} keypoints, {} descriptor values of dimension {d}, {} scores",
                f.descriptors.len(),
                f.scores.len()
            )));
        }
        let g = self.0.create_group(name)?;
        let kp: Vec<f32> = f.keypoints.iter().flatten().copied().collect();
        let mut desc_t = vec![0f32; n * d];
        for (i, row) in f.descriptors.chunks_exact(d.max(1)).enumerate() {
            for (c, &v) in row.iter().enumerate() {
                desc_t[c * n + i] = v;
            }
        }
        let size = [f.image_size[0] as i64, f.image_size[1] as i64];
        (|| -> hdf5::Result<()> {
            let k = write_f32s(&g, "keypoints", &[n, 2], &kp, precision)?;
            k.new_attr::<f32>()
                .create("uncertainty")?
                .write_scalar(&uncertainty)?;
            write_f32s(&g, "descriptors", &[d, n], &desc_t, precision)?;
            write_f32s(&g, "keypoint_scores", &[n], &f.scores, precision)?;
            g.new_dataset::<i64>()
                .shape([2])
                .create("image_size")?
                .write_raw(&size)?;
            Ok(())
        })()
        .map_err(|e| self.0.err(format!("{name}: {e}")))
    }

    /// The keypoints of `name` as stored, or `None` when the file lacks the image.
    pub fn keypoints(&self, name: &str) -> H5Result<Option<Vec<[f32; 2]>>> {
        let Some(g) = self.0.group(name).filter(|g| g.link_exists("keypoints")) else {
            return Ok(None);
        };
        let (k, shape) = read_f32s(&g, "keypoints").map_err(|e| self.0.err(e))?;
        if shape.len() != 2 || shape[1] != 2 {
            return Err(self
                .0
                .err(format!("{name}: keypoints are {shape:?}, not [N, 2]")));
        }
        Ok(Some(k.chunks_exact(2).map(|c| [c[0], c[1]]).collect()))
    }

    /// Image `name`'s features as stored (descriptors back to `[N, D]`), their precision
    /// and the keypoints' uncertainty; `None` when the file lacks the image.
    pub fn read(&self, name: &str) -> H5Result<Option<(ImageFeatures, Precision, f32)>> {
        let Some(keypoints) = self.keypoints(name)? else {
            return Ok(None);
        };
        let g = self.0.group(name).expect("has keypoints");
        let bad = |e: hdf5::Error| self.0.err(format!("{name}: {e}"));
        let kds = g.dataset("keypoints").map_err(bad)?;
        let precision = if kds.dtype().map_err(bad)?.size() == 2 {
            Precision::Float16
        } else {
            Precision::Float32
        };
        // hloc writes the uncertainty and the scores; features.h5 files of other writers
        // may lack them.
        let uncertainty = kds
            .attr("uncertainty")
            .and_then(|a| a.read_scalar::<f32>())
            .unwrap_or(0.0);
        let n = keypoints.len();
        let (dt, dshape) = read_f32s(&g, "descriptors").map_err(bad)?;
        let scores = match ["keypoint_scores", "scores"]
            .into_iter()
            .find(|k| g.link_exists(k))
        {
            Some(k) => read_f32s(&g, k).map_err(bad)?.0,
            None => vec![0.0; n],
        };
        let size = g
            .dataset("image_size")
            .and_then(|d| d.read_raw::<i64>())
            .map_err(bad)?;
        if dshape.len() != 2 || dshape[1] != n || scores.len() != n || size.len() != 2 {
            return Err(self.0.err(format!(
                "{name}: descriptors {dshape:?}, {} scores, image_size of {} for {n} keypoints",
                scores.len(),
                size.len()
            )));
        }
        // SIFT and DoG-HardNet features carry LightGlue's `scales` and `oris` (radians),
        // which hloc's LightGlue wrapper passes through to the matcher by those names.
        let scale_orientation = match (g.link_exists("scales"), g.link_exists("oris")) {
            (true, true) => {
                let (scales, _) = read_f32s(&g, "scales").map_err(bad)?;
                let (oris, _) = read_f32s(&g, "oris").map_err(bad)?;
                if scales.len() != n || oris.len() != n {
                    return Err(self.0.err(format!(
                        "{name}: {} scales and {} oris for {n} keypoints",
                        scales.len(),
                        oris.len()
                    )));
                }
                Some(scales.into_iter().zip(oris).map(|(s, o)| [s, o]).collect())
            }
            (false, false) => None,
            _ => {
                return Err(self.0.err(format!(
                    "{name}: has one of scales and oris but not the other"
                )))
            }
        };
        let d = dshape[0];
        let mut descriptors = vec![0f32; n * d];
        for c in 0..d {
            for i in 0..n {
                descriptors[i * d + c] = dt[c * n + i];
            }
        }
        let px = |v: i64| {
            u32::try_from(v).map_err(|_| self.0.err(format!("{name}: image_size {size:?}")))
        };
        let image_size = [px(size[0])?, px(size[1])?];
        Ok(Some((
            ImageFeatures {
                keypoints,
                scores,
                descriptors,
                descriptor_dim: d,
                image_size,
                scale_orientation,
            },
            precision,
            uncertainty,
        )))
    }
}

/// `matches.h5`: matches by pair of image names.
pub struct MatchFile(H5);

impl MatchFile {
    /// Opens the file read-write (created when absent).
    pub fn open(path: impl AsRef<Path>) -> H5Result<Self> {
        H5::open(path.as_ref()).map(Self)
    }

    fn has(&self, key: &str) -> bool {
        self.0.group(key).is_some_and(|g| g.link_exists("matches0"))
    }

    /// hloc's `find_pair`: the key under which the pair is stored and whether it is stored
    /// the other way round (image 1's keypoints indexed by `matches0`); `None` when absent.
    pub fn find_pair(&self, name0: &str, name1: &str) -> Option<(String, bool)> {
        [
            (names_to_pair(name0, name1), false),
            (names_to_pair(name1, name0), true),
            (names_to_pair_old(name0, name1), false),
            (names_to_pair_old(name1, name0), true),
        ]
        .into_iter()
        .find(|(k, _)| self.has(k))
    }

    /// The pair keys present, sorted.
    pub fn keys(&self) -> H5Result<Vec<String>> {
        self.0.groups_with("matches0")
    }

    /// Writes a pair under [`names_to_pair`]`(name0, name1)` (replacing any): `matches0`
    /// as int16 (every index must be below [`MAX_MATCH_INDEX`]), `matching_scores0` as
    /// float16.
    pub fn write(&self, name0: &str, name1: &str, data: &PairData) -> H5Result<()> {
        self.write_key(&names_to_pair(name0, name1), data)
    }

    /// Writes a pair under `key`.
    pub fn write_key(&self, key: &str, data: &PairData) -> H5Result<()> {
        if data.matches0.len() != data.matching_scores0.len() {
            return Err(self.0.err(format!(
                "{key}: {} matches0 but {} matching_scores0",
                data.matches0.len(),
                data.matching_scores0.len()
            )));
        }
        let m: Vec<i16> = data
            .matches0
            .iter()
            .map(|&j| i16::try_from(j))
            .collect::<Result<_, _>>()
            .map_err(|_| {
                self.0.err(format!(
                    "{key}: a match index is beyond int16, hloc's dtype of matches0 (image 1 may have at most {MAX_MATCH_INDEX} keypoints)"
                ))
            })?;
        let s: Vec<f16> = data
            .matching_scores0
            .iter()
            .map(|&x| f16::from_f32(x))
            .collect();
        let g = self.0.create_group(key)?;
        (|| -> hdf5::Result<()> {
            g.new_dataset::<i16>()
                .shape([m.len()])
                .create("matches0")?
                .write_raw(&m)?;
            g.new_dataset::<f16>()
                .shape([s.len()])
                .create("matching_scores0")?
                .write_raw(&s)?;
            Ok(())
        })()
        .map_err(|e| self.0.err(format!("{key}: {e}")))
    }

    /// The pair stored under `key`, or `None`.
    pub fn read_key(&self, key: &str) -> H5Result<Option<PairData>> {
        let Some(g) = self.0.group(key).filter(|g| g.link_exists("matches0")) else {
            return Ok(None);
        };
        let bad = |e: hdf5::Error| self.0.err(format!("{key}: {e}"));
        let matches0: Vec<i32> = g
            .dataset("matches0")
            .and_then(|d| d.read_raw::<i16>())
            .map_err(bad)?
            .into_iter()
            .map(i32::from)
            .collect();
        let (matching_scores0, _) = read_f32s(&g, "matching_scores0").map_err(bad)?;
        Ok(Some(PairData {
            matches0,
            matching_scores0,
        }))
    }
}

/// One image for [`HlocFiles::write_batch`]: name, features, keypoint uncertainty.
pub type ImageEntry<'a> = (&'a str, &'a ImageFeatures, f32);
/// One pair for [`HlocFiles::write_batch`]: the two names (in the pair file's order) and
/// the datasets.
pub type PairEntry<'a> = (&'a str, &'a str, &'a PairData);

/// What [`HlocFiles::write_batch`] or [`HlocFiles::merge_from`] added.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct H5Stats {
    /// Images written.
    pub images: usize,
    /// Images already there (with the same keypoints).
    pub images_present: usize,
    /// Pairs written.
    pub pairs: usize,
    /// Pairs already there (either way round).
    pub pairs_present: usize,
}

/// Everything the two files hold: features by image name, pairs by key.
#[derive(Clone, Debug, PartialEq)]
pub struct H5Contents {
    /// Name → (features, precision, uncertainty).
    pub features: BTreeMap<String, (ImageFeatures, Precision, f32)>,
    /// Pair key → datasets.
    pub matches: BTreeMap<String, PairData>,
}

/// A folder holding `features.h5` and `matches.h5`, written by one job's settings.
#[derive(Clone, Debug)]
pub struct HlocFiles {
    dir: PathBuf,
    precision: Precision,
}

impl HlocFiles {
    /// Opens (creating when absent) the folder's two files and records `settings` in both,
    /// or checks them against those recorded. The precision is recorded as `h5_floats`.
    pub fn open(
        dir: impl Into<PathBuf>,
        precision: Precision,
        settings: &BTreeMap<String, String>,
    ) -> H5Result<Self> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|e| H5Error {
            path: dir.display().to_string(),
            message: format!("cannot create the folder: {e}"),
        })?;
        let mut settings = settings.clone();
        settings.insert("h5_floats".into(), precision.name().into());
        let files = Self { dir, precision };
        files.features()?.0.check_settings(&settings)?;
        files.matches()?.0.check_settings(&settings)?;
        Ok(files)
    }

    /// An existing folder as written (its settings and precision as recorded).
    pub fn existing(dir: impl Into<PathBuf>) -> H5Result<(Self, BTreeMap<String, String>)> {
        let dir = dir.into();
        let mut found = Vec::new();
        for name in [FEATURES_FILE, MATCHES_FILE] {
            let p = dir.join(name);
            if !p.is_file() {
                return Err(H5Error {
                    path: p.display().to_string(),
                    message: "no such file".into(),
                });
            }
            let h = H5::open(&p)?;
            found.push(
                h.settings()?
                    .ok_or_else(|| h.err("not written by lightglue-wgpu (no job settings)"))?,
            );
        }
        if found[0] != found[1] {
            return Err(H5Error {
                path: dir.display().to_string(),
                message: format!(
                    "{FEATURES_FILE} and {MATCHES_FILE} were written with other settings"
                ),
            });
        }
        let mut settings = found.swap_remove(0);
        let precision = match settings.remove("h5_floats").as_deref() {
            Some("float16") => Precision::Float16,
            _ => Precision::Float32,
        };
        Ok((Self { dir, precision }, settings))
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The feature datasets' float type.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Opens `features.h5`.
    pub fn features(&self) -> H5Result<FeatureFile> {
        FeatureFile::open(self.dir.join(FEATURES_FILE))
    }

    /// Opens `matches.h5`.
    pub fn matches(&self) -> H5Result<MatchFile> {
        MatchFile::open(self.dir.join(MATCHES_FILE))
    }

    /// Which of `pairs` are stored (either way round, as [`MatchFile::find_pair`] looks).
    pub fn present(&self, pairs: &[(String, String)]) -> H5Result<HashSet<(String, String)>> {
        let m = self.matches()?;
        Ok(pairs
            .iter()
            .filter(|(a, b)| m.find_pair(a, b).is_some())
            .cloned()
            .collect())
    }

    /// Writes one batch: the images' features first (an image already there must have the
    /// same keypoints as stored, or the batch fails), then the pairs not yet there (either
    /// way round); each file is closed when its part is written.
    pub fn write_batch(&self, images: &[ImageEntry], pairs: &[PairEntry]) -> H5Result<H5Stats> {
        let mut stats = H5Stats::default();
        {
            let f = self.features()?;
            for &(name, feats, uncertainty) in images {
                match f.keypoints(name)? {
                    Some(old) => {
                        let p = self.precision;
                        let same = old.len() == feats.len()
                            && old.iter().zip(&feats.keypoints).all(|(o, k)| {
                                o[0].to_bits() == p.round(k[0]).to_bits()
                                    && o[1].to_bits() == p.round(k[1]).to_bits()
                            });
                        if !same {
                            return Err(f.0.err(format!(
                                "the keypoints of {name} there differ from this run's extraction (other settings or another device); use another --h5 folder"
                            )));
                        }
                        stats.images_present += 1;
                    }
                    None => {
                        f.write(name, feats, self.precision, uncertainty)?;
                        stats.images += 1;
                    }
                }
            }
        }
        let m = self.matches()?;
        for &(a, b, data) in pairs {
            if m.find_pair(a, b).is_some() {
                stats.pairs_present += 1;
            } else {
                m.write(a, b, data)?;
                stats.pairs += 1;
            }
        }
        Ok(stats)
    }

    /// Everything stored.
    pub fn contents(&self) -> H5Result<H5Contents> {
        let f = self.features()?;
        let mut features = BTreeMap::new();
        for n in f.names()? {
            if let Some(v) = f.read(&n)? {
                features.insert(n, v);
            }
        }
        let m = self.matches()?;
        let mut matches = BTreeMap::new();
        for k in m.keys()? {
            if let Some(v) = m.read_key(&k)? {
                matches.insert(k, v);
            }
        }
        Ok(H5Contents { features, matches })
    }

    /// Joins the folder `other` (a shard's `--h5` output, same settings) into this one:
    /// images absent here are copied (one present on both sides must have the same
    /// keypoints), pairs absent here under either key order are copied (one under the same
    /// key must hold the same data).
    pub fn merge_from(&self, other: &Path) -> H5Result<H5Stats> {
        let (src, theirs) = Self::existing(other)?;
        let mine = self.features()?.0.settings()?.map(|mut s| {
            s.remove("h5_floats");
            s
        });
        if mine.is_some_and(|m| m != theirs) || src.precision != self.precision {
            return Err(H5Error {
                path: other.display().to_string(),
                message: format!(
                    "written with other settings than {}; merge only shards of one job",
                    self.dir.display()
                ),
            });
        }
        let c = src.contents()?;
        let mut stats = H5Stats::default();
        let f = self.features()?;
        for (name, (feats, _, u)) in &c.features {
            match f.keypoints(name)? {
                Some(old) if old == feats.keypoints => stats.images_present += 1,
                Some(_) => {
                    return Err(f.0.err(format!(
                        "the keypoints of {name} differ from those in {}",
                        other.display()
                    )))
                }
                None => {
                    f.write(name, feats, self.precision, *u)?;
                    stats.images += 1;
                }
            }
        }
        drop(f);
        let m = self.matches()?;
        for (key, data) in &c.matches {
            let reversed = key
                .split_once('/')
                .map(|(a, b)| format!("{b}/{a}"))
                .filter(|r| m.has(r));
            match m.read_key(key)? {
                Some(old) if &old == data => stats.pairs_present += 1,
                Some(_) => {
                    return Err(m.0.err(format!(
                        "pair {key} holds other matches than in {}",
                        other.display()
                    )))
                }
                None if reversed.is_some() => stats.pairs_present += 1,
                None => {
                    m.write_key(key, data)?;
                    stats.pairs += 1;
                }
            }
        }
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize, w: u32) -> ImageFeatures {
        ImageFeatures {
            keypoints: (0..n).map(|i| [i as f32 + 0.25, 2.0 * i as f32]).collect(),
            scores: (0..n).map(|i| i as f32 * 0.5).collect(),
            descriptors: (0..n * 3).map(|i| i as f32 / 7.0).collect(),
            descriptor_dim: 3,
            image_size: [w, 480],
            scale_orientation: None,
        }
    }

    fn settings() -> BTreeMap<String, String> {
        BTreeMap::from([("max_keypoints".to_string(), "4".to_string())])
    }

    #[test]
    fn pair_keys_are_hlocs() {
        assert_eq!(names_to_pair("a/b.jpg", "c.jpg"), "a-b.jpg/c.jpg");
        assert_eq!(names_to_pair_old("a/b.jpg", "c.jpg"), "a-b.jpg_c.jpg");
        // 1024 × 731 at 1024: no scaling; 2048 × 1462 at 1024: 2048/1024 and 1462/731.
        assert_eq!(keypoint_uncertainty([1024, 731], Some(1024)), 1.0);
        assert_eq!(keypoint_uncertainty([2048, 1462], Some(1024)), 2.0);
        assert_eq!(keypoint_uncertainty([300, 200], None), 1.0);
        let p = |a: &str, b: &str| (a.to_string(), b.to_string());
        let pairs = [p("a/b", "c"), p("a-b", "c"), p("c", "a/b"), p("a", "c")];
        assert_eq!(
            key_collisions(&pairs),
            [(1, "a-b/c".to_string(), 0), (2, "a-b/c".to_string(), 0)]
        );
    }

    #[test]
    fn files_round_trip_resume_and_merge() {
        let root = std::env::temp_dir().join(format!("lg-hloc-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for precision in [Precision::Float32, Precision::Float16] {
            let dir = root.join(precision.name());
            let files = HlocFiles::open(&dir, precision, &settings()).unwrap();
            let (a, b, e) = (sample(5, 640), sample(3, 320), sample(0, 100));
            let ab = PairData::of(&[2, -1, 0, -1, 1], &[0.5, 0.0, 0.25, 0.0, 0.125]);
            let s = files
                .write_batch(
                    &[
                        ("sub/a.jpg", &a, 1.0),
                        ("b.jpg", &b, 1.5),
                        ("e.jpg", &e, 1.0),
                    ],
                    &[("sub/a.jpg", "b.jpg", &ab)],
                )
                .unwrap();
            assert_eq!((s.images, s.pairs), (3, 1));
            // The same pair either way round and the same images are not written again.
            let s = files
                .write_batch(&[("b.jpg", &b, 1.5)], &[("b.jpg", "sub/a.jpg", &ab)])
                .unwrap();
            assert_eq!((s.images_present, s.pairs_present, s.pairs), (1, 1, 0));
            let c = files.contents().unwrap();
            assert_eq!(
                c.features.keys().collect::<Vec<_>>(),
                ["b.jpg", "e.jpg", "sub/a.jpg"]
            );
            let (got, p, u) = &c.features["sub/a.jpg"];
            assert_eq!((*p, *u), (precision, 1.0));
            let q = |v: &[f32]| v.iter().map(|&x| precision.round(x)).collect::<Vec<_>>();
            assert_eq!(got.descriptors, q(&a.descriptors));
            assert_eq!(got.scores, q(&a.scores));
            assert_eq!(got.image_size, a.image_size);
            assert_eq!(c.matches.keys().collect::<Vec<_>>(), ["sub-a.jpg/b.jpg"]);
            assert_eq!(
                c.matches["sub-a.jpg/b.jpg"].matches(),
                [[0, 2], [2, 0], [4, 1]]
            );
            let m = files.matches().unwrap();
            assert_eq!(
                m.find_pair("b.jpg", "sub/a.jpg"),
                Some(("sub-a.jpg/b.jpg".into(), true))
            );
            drop(m);
            // Other keypoints for a stored image are refused.
            let err = files
                .write_batch(&[("b.jpg", &sample(2, 320), 1.0)], &[])
                .unwrap_err();
            assert!(err.message.contains("differ"), "{err}");
            // Other settings are refused.
            let mut other = settings();
            other.insert("max_keypoints".into(), "8".into());
            let err = HlocFiles::open(&dir, precision, &other).unwrap_err();
            assert!(err.message.contains("max_keypoints = 4"), "{err}");
            // Merged into an empty folder: the same contents; merged again: nothing new.
            let merged = HlocFiles::open(
                root.join(format!("m-{}", precision.name())),
                precision,
                &settings(),
            )
            .unwrap();
            let s = merged.merge_from(&dir).unwrap();
            assert_eq!((s.images, s.pairs), (3, 1));
            assert_eq!(merged.contents().unwrap(), c);
            let s = merged.merge_from(&dir).unwrap();
            assert_eq!((s.images_present, s.pairs_present), (3, 1));
            // int16 indices only.
            let big = PairData::of(&[40000], &[1.0]);
            let err = files.matches().unwrap().write("x", "y", &big).unwrap_err();
            assert!(err.message.contains("int16"), "{err}");
        }
        std::fs::write(root.join("junk.h5"), "not hdf5").unwrap();
        let err = FeatureFile::open(root.join("junk.h5")).err().unwrap();
        assert!(err.message.contains("remove it"), "{err}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
