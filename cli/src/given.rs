//! `lightglue pairs --input-features FILE`: pairs matched from features another tool
//! extracted, with the released LightGlue for them (`--matcher`), nothing extracted here.
//!
//! - A COLMAP database from `colmap feature_extractor` (SIFT, or ALIKED in COLMAP 4): its
//!   keypoints and descriptors converted as COLMAP 4's own SIFT_LIGHTGLUE and
//!   ALIKED_LIGHTGLUE do ([`lightglue_wgpu::io::colmap_features`]), the matches written into
//!   the same database under its own image ids, its keypoints untouched; then `colmap
//!   matches_importer` (or `pycolmap.verify_matches`) and `colmap mapper` as usual. The
//!   matcher follows the descriptors' type: `sift` for SIFT's, `aliked` for ALIKED's.
//! - hloc's `features.h5` (feature `hdf5`; any features whose matcher exists, `scales` and
//!   `oris` for sift and doghardnet): the matches go to `--matches`, hloc's `matches.h5`.
//!   `--matcher` is required: the file does not say which extractor wrote it.
//!
//! Every image of the job is checked against the matcher (descriptor width; scale and
//! orientation where its positional encoding takes them) before any pair is matched, and a
//! misfit is refused naming the image, the file and the matcher. A rerun skips the pairs the
//! output already has; the database is committed after each batch.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
#[cfg(feature = "hdf5")]
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use lightglue_wgpu::io::colmap::{pair_id, Database};
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::{FeatureFile, MatchFile, PairData};
use lightglue_wgpu::matcher::released::{self, RELEASED};
use lightglue_wgpu::weights::Variant;
use lightglue_wgpu::{GpuContext, ImageFeatures, KernelChoice, Matcher, Matches, Weights};

use crate::job::PREFIX;
use crate::pair_list::{self, Catalog, PairSource};
use crate::progress::{self, Progress};
use crate::{BadInput, Outcome};

/// `--matcher NAME`: one of the released LightGlue models' names.
pub fn matcher_parser() -> impl clap::builder::TypedValueParser<Value = String> {
    clap::builder::PossibleValuesParser::new(RELEASED.map(|(n, _)| n))
}

/// What the job reads its features from.
enum Input {
    Colmap {
        db: Database,
        ids: HashMap<String, u32>,
    },
    #[cfg(feature = "hdf5")]
    H5(FeatureFile),
}

impl Input {
    /// Opens `path`: a COLMAP database unless it ends in `.h5`/`.hdf5`.
    fn open(path: &Path) -> anyhow::Result<Self> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if !path.is_file() {
            bail!("{}: no such file", path.display());
        }
        if ext == "h5" || ext == "hdf5" {
            #[cfg(feature = "hdf5")]
            return Ok(Self::H5(FeatureFile::open(path)?));
            #[cfg(not(feature = "hdf5"))]
            bail!(
                "{}: hloc's h5 files need the command built with feature hdf5 \
                 (cargo install lightglue-cli --features hdf5)",
                path.display()
            );
        }
        let db = Database::open(path)?;
        let ids = db
            .images()?
            .into_iter()
            .map(|r| (r.name, r.image_id))
            .collect();
        Ok(Self::Colmap { db, ids })
    }

    /// The images it has features of, sorted.
    fn names(&self) -> anyhow::Result<Vec<String>> {
        let mut names: Vec<String> = match self {
            Self::Colmap { ids, .. } => ids.keys().cloned().collect(),
            #[cfg(feature = "hdf5")]
            Self::H5(f) => f.names()?,
        };
        names.sort();
        Ok(names)
    }

    /// The matcher the features' own type asks for, where the file says (a database's
    /// descriptor type).
    fn own_matcher(&self, names: &[String]) -> anyhow::Result<Option<&'static str>> {
        // Irrefutable without feature hdf5, which alone adds the h5 input.
        #[allow(irrefutable_let_patterns)]
        let Self::Colmap { db, ids } = self
        else {
            return Ok(None);
        };
        for n in names {
            if let Some(f) = db.stored_features(ids[n])? {
                return Ok(Some(if f.descriptor_type.is_sift() {
                    "sift"
                } else {
                    "aliked"
                }));
            }
        }
        Ok(None)
    }

    /// Image `name`'s features as LightGlue takes them, and whether its descriptors are
    /// SIFT's (a database's type), or an error naming it.
    fn read(&self, name: &str) -> anyhow::Result<(ImageFeatures, Option<bool>)> {
        match self {
            Self::Colmap { db, ids } => {
                let stored = db
                    .stored_features(ids[name])?
                    .ok_or_else(|| anyhow!("image {name} has no keypoints or descriptors"))?;
                let is_sift = stored.descriptor_type.is_sift();
                Ok((stored.to_lightglue(name)?, Some(is_sift)))
            }
            #[cfg(feature = "hdf5")]
            Self::H5(f) => {
                let (features, _, _) = f
                    .read(name)?
                    .ok_or_else(|| anyhow!("no features of {name}"))?;
                Ok((features, None))
            }
        }
    }
}

/// Refuses a database's descriptors of a type the matcher was not trained on (SIFT's for
/// any but sift, ALIKED's for any but aliked), as COLMAP's own LightGlue matchers do.
fn fit_type(is_sift: Option<bool>, at: &str, matcher: &str) -> Result<(), BadInput> {
    let Some(sift) = is_sift else {
        return Ok(());
    };
    let (kind, right) = if sift {
        ("SIFT", "sift")
    } else {
        ("ALIKED", "aliked")
    };
    if matcher == right {
        return Ok(());
    }
    Err(BadInput(format!(
        "{at} has {kind} descriptors, which the {matcher} matcher was not trained on: use --matcher {right}"
    )))
}

/// What [`fit`] looks at of an image's features.
struct Shape {
    len: usize,
    descriptor_dim: usize,
    scale_orientation: bool,
}

impl Shape {
    fn of(f: &ImageFeatures) -> Self {
        Self {
            len: f.len(),
            descriptor_dim: f.descriptor_dim,
            scale_orientation: f.scale_orientation.is_some(),
        }
    }
}

/// Refuses features whose descriptor width or positional input does not fit the matcher
/// (its `Variant`); `at` names the image and the file. An image without keypoints fits.
fn fit(f: &Shape, at: &str, matcher: &str, v: Variant) -> Result<(), BadInput> {
    if f.len == 0 {
        return Ok(());
    }
    if f.descriptor_dim != v.input_dim {
        return Err(BadInput(format!(
            "{at} has {}-D descriptors, but the {matcher} matcher takes {}-D ones",
            f.descriptor_dim, v.input_dim
        )));
    }
    if v.pos_dims == 4 && !f.scale_orientation {
        return Err(BadInput(format!(
            "{at} has no scale and orientation per keypoint, which the {matcher} matcher takes \
             (COLMAP: keypoints with 4 or 6 columns; h5: datasets scales and oris)"
        )));
    }
    Ok(())
}

/// Where the matches go.
enum Out {
    /// The input database itself.
    Colmap,
    /// hloc's matches.h5.
    #[cfg(feature = "hdf5")]
    H5(PathBuf),
}

/// The settings recorded in a database the job writes into: a rerun with others is refused.
fn settings(matcher: &str, config: &lightglue_wgpu::MatcherConfig) -> BTreeMap<String, String> {
    [
        ("input", "colmap features".to_string()),
        ("matcher", matcher.to_string()),
        ("depth_confidence", config.depth_confidence.to_string()),
        ("width_confidence", config.width_confidence.to_string()),
        ("filter_threshold", config.filter_threshold.to_string()),
        ("n_layers", config.n_layers.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// What `pairs` passes on.
pub struct Request<'a> {
    /// The feature file.
    pub input: &'a Path,
    /// Where the pairs come from.
    pub source: PairSource<'a>,
    /// `--matcher`.
    pub matcher: Option<&'a str>,
    /// `--database`, which must be the input when given.
    pub database: Option<&'a Path>,
    /// `--matches` (hloc's matches.h5).
    pub matches: Option<&'a Path>,
    /// `--batch`.
    pub batch: Option<usize>,
    /// The matcher's settings and weights.
    pub model: &'a crate::model_args::ModelArgs,
}

/// Runs the job.
pub fn run(r: &Request, quiet: bool) -> anyhow::Result<Outcome> {
    let mut input = Input::open(r.input)?;
    let out = match &input {
        Input::Colmap { .. } => {
            if r.matches.is_some() {
                bail!("--matches is hloc's matches.h5, for features from an h5 file; a database's matches go into it");
            }
            if let Some(d) = r.database {
                let same = std::fs::canonicalize(d).ok() == std::fs::canonicalize(r.input).ok();
                if !same {
                    bail!(
                        "--database {} is not --input-features {}: the matches of a database's features go into that database",
                        d.display(),
                        r.input.display()
                    );
                }
            }
            Out::Colmap
        }
        #[cfg(feature = "hdf5")]
        Input::H5(_) => match r.matches {
            Some(m) => Out::H5(m.to_path_buf()),
            None => bail!(
                "--matches OUT.h5 (hloc's matches.h5) is required with features from an h5 file"
            ),
        },
    };
    let names = input.names()?;
    let catalog = Catalog::Names {
        names: &names,
        file: r.input,
    };
    let (pairs, rejected) = pair_list::build_pairs(r.source, catalog)?;
    let matcher = match (r.matcher, input.own_matcher(&names)?) {
        (Some(m), _) => m.to_string(),
        (None, Some(m)) => m.to_string(),
        (None, None) => {
            return Err(BadInput(format!(
                "{}: say which LightGlue matches these features: --matcher {}",
                r.input.display(),
                RELEASED.map(|(n, _)| n).join("|")
            ))
            .into())
        }
    };
    let pretrained = released::for_features(&matcher).map_err(crate::model_args::bad_input)?;
    let at = |name: &str| format!("{}: image {name}", r.input.display());

    // Every image of the job checked before any pair is matched: the descriptors' type
    // first, then (with the matcher's weights) their width and positional input.
    let mut used: Vec<&str> = pairs
        .iter()
        .flat_map(|(a, b)| [a.as_str(), b.as_str()])
        .collect();
    used.sort_unstable();
    used.dedup();
    let mut shapes = Vec::with_capacity(used.len());
    for n in &used {
        let (f, sift) = input
            .read(n)
            .with_context(|| format!("{}", r.input.display()))?;
        fit_type(sift, &at(n), &matcher)?;
        shapes.push((n, Shape::of(&f)));
    }
    let weights = Weights::from_file(r.model.weights_file(pretrained)?)?;
    let config = r.model.matcher.config();
    for (n, shape) in &shapes {
        fit(shape, &at(n), &matcher, weights.variant)?;
    }

    // What the output already has.
    let already: Vec<bool> = match (&input, &out) {
        (Input::Colmap { db, ids }, Out::Colmap) => {
            let matched = db.matched_pairs()?;
            pairs
                .iter()
                .map(|(a, b)| matched.contains(&pair_id(ids[a], ids[b])))
                .collect()
        }
        #[cfg(feature = "hdf5")]
        (_, Out::H5(path)) => match path.is_file() {
            true => {
                let m = MatchFile::open(path)?;
                pairs
                    .iter()
                    .map(|(a, b)| m.find_pair(a, b).is_some())
                    .collect()
            }
            false => vec![false; pairs.len()],
        },
        #[cfg(feature = "hdf5")]
        (Input::H5(_), Out::Colmap) => unreachable!("h5 features' matches go to --matches"),
    };
    let remaining: Vec<&(String, String)> = pairs
        .iter()
        .zip(&already)
        .filter(|(_, d)| !**d)
        .map(|(p, _)| p)
        .collect();
    let skipped = pairs.len() - remaining.len();
    if !quiet {
        eprintln!(
            "{PREFIX}: {} pairs of {} images in {}, {} to match with the {matcher} LightGlue{}",
            pairs.len(),
            used.len(),
            r.input.display(),
            remaining.len(),
            if skipped > 0 {
                format!(" ({skipped} already matched)")
            } else {
                String::new()
            }
        );
    }
    #[allow(irrefutable_let_patterns)]
    if let Input::Colmap { db, .. } = &mut input {
        db.begin()?;
        db.check_job_settings(&settings(&matcher, &config))?;
        db.commit()?;
    }
    let outcome = if rejected == 0 {
        Outcome::Done
    } else {
        Outcome::Partial
    };
    if remaining.is_empty() {
        println!(
            "0 pairs matched, 0 failed, {rejected} input lines rejected, {skipped} already there"
        );
        return Ok(outcome);
    }

    let gpu = GpuContext::new()?;
    progress::show_compilation(&gpu, quiet);
    let matcher_gpu = Matcher::new(&gpu, &weights, config)?;
    let batch = r.batch.unwrap_or(match matcher_gpu.kernels() {
        KernelChoice::Tiled => 16,
        _ => 1,
    });
    let t = Instant::now();
    let mut progress = Progress::new(remaining.len(), quiet, PREFIX);
    let (mut matched, mut failed) = (0, 0);
    for chunk in remaining.chunks(batch) {
        // The batch's images, read once each.
        let mut cache: HashMap<&str, ImageFeatures> = HashMap::new();
        for (a, b) in chunk.iter().copied() {
            for n in [a, b] {
                if !cache.contains_key(n.as_str()) {
                    let (mut f, _) = input.read(n)?;
                    fit(&Shape::of(&f), &at(n), &matcher, weights.variant)?;
                    if weights.variant.pos_dims == 2 {
                        // A matcher of (x, y) only: h5 files may carry scales and oris.
                        f.scale_orientation = None;
                    }
                    cache.insert(n, f);
                }
            }
        }
        let views: Vec<_> = chunk
            .iter()
            .map(|(a, b)| (cache[a.as_str()].features(), cache[b.as_str()].features()))
            .collect();
        let results: Vec<lightglue_wgpu::Result<Matches>> = matcher_gpu.match_batch(&views);
        let mut good: Vec<(&str, &str, Matches)> = Vec::new();
        for ((a, b), m) in chunk.iter().copied().zip(results) {
            match m {
                Ok(m) => good.push((a, b, m)),
                Err(e) => {
                    progress.say(&format!("{PREFIX}: pair {a} {b} failed: {e}"));
                    failed += 1;
                }
            }
        }
        match (&mut input, &out) {
            (Input::Colmap { db, ids }, Out::Colmap) => {
                db.begin()?;
                for (a, b, m) in &good {
                    db.write_matches(ids[*a], ids[*b], &m.matches)?;
                }
                db.commit()?;
            }
            #[cfg(feature = "hdf5")]
            (_, Out::H5(path)) => {
                // Opened for the batch and closed after it: HDF5 has no journal, so a job
                // killed between batches leaves the file whole.
                let file = MatchFile::open(path)?;
                for (a, b, m) in &good {
                    file.write(a, b, &PairData::of(&m.matches0, &m.scores0))?;
                }
            }
            #[cfg(feature = "hdf5")]
            (Input::H5(_), Out::Colmap) => unreachable!("h5 features' matches go to --matches"),
        }
        matched += good.len();
        progress.set(matched + failed);
    }
    progress.finish();
    let secs = t.elapsed().as_secs_f64();
    println!(
        "{matched} pairs matched, {failed} failed, {rejected} input lines rejected, {skipped} already there; {secs:.1} s, {:.3} pairs/s, batches of {batch}",
        matched as f64 / secs.max(1e-9)
    );
    println!(
        "wrote {}",
        match &out {
            Out::Colmap => r.input.display().to_string(),
            #[cfg(feature = "hdf5")]
            Out::H5(p) => p.display().to_string(),
        }
    );
    Ok(if failed == 0 {
        outcome
    } else {
        Outcome::Partial
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn variant(input_dim: usize, pos_dims: usize) -> Variant {
        Variant {
            input_dim,
            has_input_proj: input_dim != 256,
            pos_dims,
            n_layers: 9,
        }
    }

    fn shape(len: usize, descriptor_dim: usize, scale_orientation: bool) -> Shape {
        Shape {
            len,
            descriptor_dim,
            scale_orientation,
        }
    }

    #[test]
    fn features_that_do_not_fit_the_matcher_are_refused_naming_both() {
        let sift = variant(128, 4);
        assert!(fit(&shape(10, 128, true), "f: image a", "sift", sift).is_ok());
        let e = fit(&shape(10, 256, true), "f: image a", "sift", sift)
            .unwrap_err()
            .0;
        assert!(
            e.contains("f: image a has 256-D") && e.contains("sift matcher takes 128-D"),
            "{e}"
        );
        let e = fit(&shape(10, 128, false), "f: image a", "sift", sift)
            .unwrap_err()
            .0;
        assert!(
            e.contains("no scale and orientation") && e.contains("sift"),
            "{e}"
        );
        // A 2-D matcher takes features with scales (they are dropped), and empty images fit.
        assert!(fit(&shape(10, 256, true), "x", "superpoint", variant(256, 2)).is_ok());
        assert!(fit(&shape(0, 64, false), "x", "sift", sift).is_ok());
    }

    #[test]
    fn a_databases_descriptor_type_picks_its_matcher() {
        assert!(fit_type(Some(true), "db: image a", "sift").is_ok());
        assert!(fit_type(Some(false), "db: image a", "aliked").is_ok());
        assert!(fit_type(None, "h5: image a", "doghardnet").is_ok());
        let e = fit_type(Some(true), "db: image a", "doghardnet")
            .unwrap_err()
            .0;
        assert!(
            e.contains("SIFT descriptors") && e.contains("--matcher sift"),
            "{e}"
        );
        let e = fit_type(Some(false), "db: image a", "sift").unwrap_err().0;
        assert!(
            e.contains("ALIKED descriptors") && e.contains("--matcher aliked"),
            "{e}"
        );
    }
}
