//! Where a `pairs` job writes (a COLMAP database, hloc's h5 files, or both), what each
//! already holds, and their batched commits.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::bail;
use lightglue_wgpu::io::colmap::{colmap_keypoints, pair_id, Camera, Database};
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::{self, HlocFiles, ImageEntry, PairData, PairEntry};
use lightglue_wgpu::ImageFeatures;
use lightglue_wgpu::Matches;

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
    /// Opens (or resumes) the database, refusing one written with other `settings`, and
    /// gives each of the job's images its id: the database's when it has the name, else its
    /// `canonical` one (its rank in the whole job's names, so that shards agree) when free.
    fn open(
        path: &Path,
        settings: &BTreeMap<String, String>,
        canonical: &BTreeMap<String, u32>,
    ) -> anyhow::Result<Self> {
        let mut db = Database::open(path)?;
        db.begin()?;
        db.check_job_settings(settings)?;
        db.commit()?;
        let done = db.matched_pairs()?;
        let mut ids: HashMap<String, u32> = HashMap::new();
        let mut taken: HashSet<u32> = HashSet::new();
        for r in db.images()? {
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
        let with_keypoints = db.images_with_keypoints()?;
        Ok(Self {
            db,
            path: path.to_path_buf(),
            ids,
            with_keypoints,
            done,
        })
    }

    /// Whether the pair's matches are there.
    fn has(&self, a: &str, b: &str) -> bool {
        self.done.contains(&pair_id(self.ids[a], self.ids[b]))
    }

    /// Adds the image and its keypoints, or checks that the keypoints there are these.
    fn image(&mut self, name: &str, f: &ImageFeatures, cam: &Camera) -> anyhow::Result<()> {
        let id = self.ids[name];
        let kp = colmap_keypoints(&f.keypoints);
        if self.with_keypoints.contains(&id) {
            if self.db.keypoints(id)?.as_ref() != Some(&kp) {
                bail!(
                    "{}: the keypoints of {name} there differ from this run's extraction (other settings or another device); use a new database",
                    self.path.display()
                );
            }
            return Ok(());
        }
        if self.db.image_id(name)?.is_none() {
            self.db.add_image(id, name, cam)?;
        }
        Ok(self.db.write_keypoints(id, &kp)?)
    }

    /// Adds the pair's matches unless they are there.
    fn pair(&mut self, a: &str, b: &str, m: &Matches) -> anyhow::Result<()> {
        if !self.has(a, b) {
            self.db
                .write_matches(self.ids[a], self.ids[b], &m.matches)?;
        }
        Ok(())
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
    /// Writes the batch held since the last commit.
    fn flush(&mut self) -> anyhow::Result<()> {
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
        self.files.write_batch(&images, &pairs)?;
        self.images.clear();
        self.pairs.clear();
        Ok(())
    }
}

/// Where the job writes: a COLMAP database, hloc's h5 files, or both. A pair is done when
/// every output has it, and each output is written only what it lacks.
pub struct Outputs {
    db: Option<DbOut>,
    #[cfg(feature = "hdf5")]
    h5: Option<H5Out>,
}

impl Outputs {
    /// The database at `path`, when given (see [`DbOut::open`]).
    pub fn open(
        database: Option<&Path>,
        settings: &BTreeMap<String, String>,
        canonical: &BTreeMap<String, u32>,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            db: database
                .map(|p| DbOut::open(p, settings, canonical))
                .transpose()?,
            #[cfg(feature = "hdf5")]
            h5: None,
        })
    }

    /// Adds hloc's files in `dir` (created, or resumed; refused if written with other
    /// `settings`), noting which of `pairs` they hold. `resize` is the extractor's, for hloc's
    /// keypoint uncertainty.
    #[cfg(feature = "hdf5")]
    pub fn open_h5(
        &mut self,
        dir: &Path,
        precision: hloc::Precision,
        settings: &BTreeMap<String, String>,
        pairs: &[(String, String)],
        resize: Option<u32>,
    ) -> anyhow::Result<()> {
        let files = HlocFiles::open(dir, precision, settings)?;
        let done = files.present(pairs)?;
        self.h5 = Some(H5Out {
            files,
            done,
            resize,
            images: Vec::new(),
            pairs: Vec::new(),
        });
        Ok(())
    }

    /// Whether every output has the pair.
    pub fn has(&self, a: &str, b: &str) -> bool {
        #[cfg(feature = "hdf5")]
        if let Some(h) = &self.h5 {
            if !h.done.contains(&(a.to_string(), b.to_string())) {
                return false;
            }
        }
        self.db.as_ref().is_none_or(|d| d.has(a, b))
    }

    /// The outputs' paths, for messages.
    pub fn names(&self) -> String {
        let names = self.db.iter().map(|d| d.path.display().to_string());
        #[cfg(feature = "hdf5")]
        let names = names.chain(self.h5.iter().flat_map(|h| {
            [hloc::FEATURES_FILE, hloc::MATCHES_FILE]
                .map(|f| h.files.dir().join(f).display().to_string())
        }));
        names.collect::<Vec<_>>().join(", ")
    }

    /// Opens the database's transaction for the next batch.
    pub fn begin(&mut self) -> anyhow::Result<()> {
        if let Some(d) = &mut self.db {
            d.db.begin()?;
        }
        Ok(())
    }

    /// Commits the database's transaction, then writes the h5 files' batch.
    pub fn commit(&mut self) -> anyhow::Result<()> {
        if let Some(d) = &mut self.db {
            d.db.commit()?;
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = &mut self.h5 {
            h.flush()?;
        }
        Ok(())
    }

    /// After a fatal error: what the database was written is kept (each row is whole).
    pub fn abandon(&mut self) {
        if let Some(d) = &mut self.db {
            drop(d.db.commit());
        }
    }

    /// An image extracted: its keypoints go where they are not yet.
    pub fn image(
        &mut self,
        name: &str,
        f: &Arc<ImageFeatures>,
        cam: &Camera,
    ) -> anyhow::Result<()> {
        if let Some(d) = &mut self.db {
            d.image(name, f, cam)?;
        }
        #[cfg(feature = "hdf5")]
        if let Some(h) = &mut self.h5 {
            h.images.push((name.to_string(), f.clone()));
        }
        Ok(())
    }

    /// A pair matched: its matches go where they are not yet.
    pub fn pair(&mut self, a: &str, b: &str, m: &Matches) -> anyhow::Result<()> {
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
