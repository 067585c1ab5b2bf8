//! COLMAP databases (cargo feature `colmap`): cameras, images, keypoints and matches in
//! COLMAP 4's schema, as hloc imports LightGlue matches, so that COLMAP's geometric
//! verification (`colmap matches_importer`, `pycolmap.verify_matches`) and mapping follow.
//!
//! - One camera per image (`SIMPLE_RADIAL`, COLMAP's default): focal length from EXIF when
//!   the file has it (`prior_focal_length` = 1), else 1.2 × the longer side, as COLMAP's
//!   feature extractor does; principal point at the centre.
//! - COLMAP 4 registers an image only through a frame: each camera gets a trivial rig whose
//!   reference sensor is the camera, each image a frame in that rig holding it.
//! - Ids: camera, rig and frame ids equal the image id, which the caller chooses (the job
//!   numbers images by their rank in the sorted list of all the job's images, so that shards
//!   agree).
//! - Keypoints: COLMAP's pixel centres are at +0.5 of OpenCV's ([`colmap_keypoints`]).
//! - Matches under COLMAP's pair id, `image_id1 < image_id2`, columns swapped when the pair
//!   is given the other way round ([`Database::write_matches`]).
//!
//! Writes go through explicit transactions ([`Database::begin`], [`Database::commit`]): a
//! process killed between them leaves the database as of the last commit.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use rusqlite::{params, Connection, OptionalExtension};

use crate::io::colmap_features::{DescriptorType, StoredFeatures};

/// The largest image id plus one (COLMAP's `kMaxNumImages`); pair ids are
/// `id1 * MAX_IMAGE_ID + id2`.
pub const MAX_IMAGE_ID: i64 = 2_147_483_647;

/// COLMAP's camera model ids used here.
pub mod model {
    /// `f, cx, cy`.
    pub const SIMPLE_PINHOLE: i32 = 0;
    /// `f, cx, cy, k` (COLMAP's default).
    pub const SIMPLE_RADIAL: i32 = 2;
}

/// COLMAP's `SensorType::CAMERA`.
pub const SENSOR_CAMERA: i32 = 0;

/// COLMAP's default focal length, as a factor of the longer image side, when EXIF has none.
pub const DEFAULT_FOCAL_FACTOR: f64 = 1.2;

/// A failed database operation.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct DbError {
    /// The database file.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// `Result` of database operations.
pub type DbResult<T> = std::result::Result<T, DbError>;

/// A camera row.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Its id.
    pub camera_id: u32,
    /// COLMAP model id ([`model`]).
    pub model: i32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The model's parameters.
    pub params: Vec<f64>,
    /// Whether the focal length is a prior (from EXIF) rather than a guess.
    pub prior_focal_length: bool,
}

impl Camera {
    /// The camera COLMAP's feature extractor would make for an image of `size` with EXIF
    /// block `exif`: `SIMPLE_RADIAL`, `f` from [`exif_focal_length`] or 1.2 × the longer side,
    /// centred principal point, `k` = 0. `camera_id` is 0 until written.
    pub fn for_image(size: [u32; 2], exif: Option<&[u8]>) -> Self {
        let [w, h] = size;
        let max_side = w.max(h) as f64;
        let focal = exif.and_then(|e| exif_focal_length(e, max_side));
        Self {
            camera_id: 0,
            model: model::SIMPLE_RADIAL,
            width: w,
            height: h,
            params: vec![
                focal.unwrap_or(DEFAULT_FOCAL_FACTOR * max_side),
                w as f64 / 2.0,
                h as f64 / 2.0,
                0.0,
            ],
            prior_focal_length: focal.is_some(),
        }
    }
}

/// The focal length in pixels for an image whose longer side is `max_side`, from an EXIF
/// block (TIFF layout) as COLMAP reads it: the 35 mm equivalent focal length
/// (`f35 / 35 × max_side`), else the focal length in millimetres over the sensor width
/// derived from `PixelXDimension` and `FocalPlaneXResolution`. (COLMAP's table of sensor
/// widths by camera model is not consulted.)
pub fn exif_focal_length(exif: &[u8], max_side: f64) -> Option<f64> {
    use exif::{In, Tag, Value};
    let data = exif.strip_prefix(b"Exif\0\0").unwrap_or(exif).to_vec();
    let e = exif::Reader::new().read_raw(data).ok()?;
    let uint = |t: Tag| {
        e.get_field(t, In::PRIMARY)
            .and_then(|f| f.value.get_uint(0))
    };
    let rational = |t: Tag| match e.get_field(t, In::PRIMARY).map(|f| &f.value) {
        Some(Value::Rational(v)) if !v.is_empty() && v[0].denom != 0 => Some(v[0].to_f64()),
        _ => None,
    };
    if let Some(f35) = uint(Tag::FocalLengthIn35mmFilm).filter(|&f| f > 0) {
        return Some(f35 as f64 / 35.0 * max_side);
    }
    let f_mm = rational(Tag::FocalLength).filter(|&f| f > 0.0)?;
    let px = uint(Tag::PixelXDimension)? as f64;
    let res = rational(Tag::FocalPlaneXResolution).filter(|&r| r > 0.0)?;
    let per_mm = match uint(Tag::FocalPlaneResolutionUnit)? {
        2 => res / 25.4,
        3 => res / 10.0,
        4 => res,
        5 => res * 1000.0,
        _ => return None,
    };
    let sensor_mm = px / per_mm;
    (sensor_mm > 0.0).then(|| f_mm / sensor_mm * max_side)
}

/// Keypoints in COLMAP's convention: OpenCV/LightGlue pixel coordinates + 0.5.
pub fn colmap_keypoints(k: &[[f32; 2]]) -> Vec<[f32; 2]> {
    k.iter().map(|p| [p[0] + 0.5, p[1] + 0.5]).collect()
}

/// COLMAP's pair id of two image ids (in either order).
pub fn pair_id(a: u32, b: u32) -> i64 {
    let (a, b) = if a < b { (a, b) } else { (b, a) };
    a as i64 * MAX_IMAGE_ID + b as i64
}

/// The image ids `(id1, id2)`, `id1 < id2`, of a pair id.
pub fn pair_images(pair_id: i64) -> (u32, u32) {
    (
        (pair_id / MAX_IMAGE_ID) as u32,
        (pair_id % MAX_IMAGE_ID) as u32,
    )
}

/// COLMAP 4's tables (as pycolmap 4.2 creates them), and this crate's job table.
const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, ref_sensor_id INTEGER NOT NULL, ref_sensor_type INTEGER NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
CREATE TABLE IF NOT EXISTS rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, sensor_from_rig BLOB, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX IF NOT EXISTS rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
CREATE TABLE IF NOT EXISTS cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, rig_id INTEGER NOT NULL, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX IF NOT EXISTS frame_sensor_assignment ON frame_data(data_id, sensor_type);
CREATE TABLE IF NOT EXISTS images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX IF NOT EXISTS index_name ON images(name);
CREATE TABLE IF NOT EXISTS pose_priors (pose_prior_id INTEGER PRIMARY KEY NOT NULL, corr_data_id INTEGER NOT NULL, corr_sensor_id INTEGER NOT NULL, corr_sensor_type INTEGER NOT NULL, position BLOB, position_covariance BLOB, gravity BLOB, coordinate_system INTEGER NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS pose_prior_data_assignment ON pose_priors(corr_data_id, corr_sensor_id, corr_sensor_type);
CREATE TABLE IF NOT EXISTS keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS descriptors (image_id INTEGER PRIMARY KEY NOT NULL, type INTEGER NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE IF NOT EXISTS two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB, camera1 BLOB, camera2 BLOB);
CREATE TABLE IF NOT EXISTS lightglue_wgpu_job (key TEXT PRIMARY KEY NOT NULL, value TEXT NOT NULL);
";

fn f32_blob(v: &[[f32; 2]]) -> Vec<u8> {
    v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect()
}

fn u32_blob(v: &[[u32; 2]]) -> Vec<u8> {
    v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect()
}

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn words(b: &[u8]) -> impl Iterator<Item = [u8; 4]> + '_ {
    b.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]])
}

fn swap_columns(blob: &[u8]) -> Vec<u8> {
    blob.chunks_exact(8)
        .flat_map(|c| [&c[4..8], &c[0..4]].concat())
        .collect()
}

/// An image row with its camera.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRow {
    /// Its id.
    pub image_id: u32,
    /// Its name (relative path under the image folder).
    pub name: String,
    /// Its camera.
    pub camera_id: u32,
}

/// A COLMAP database opened for writing (created with COLMAP 4's schema when new).
pub struct Database {
    conn: Connection,
    path: String,
    in_transaction: bool,
}

impl Database {
    /// Opens or creates `path`.
    pub fn open(path: impl AsRef<Path>) -> DbResult<Self> {
        let shown = path.as_ref().display().to_string();
        let conn = Connection::open(path.as_ref()).map_err(|e| DbError {
            path: shown.clone(),
            message: format!("cannot open: {e}"),
        })?;
        let db = Self {
            conn,
            path: shown,
            in_transaction: false,
        };
        db.conn
            .execute_batch("PRAGMA foreign_keys = ON;")
            .map_err(|e| db.err(e))?;
        db.conn.execute_batch(SCHEMA).map_err(|e| db.err(e))?;
        Ok(db)
    }

    /// The file.
    pub fn path(&self) -> &str {
        &self.path
    }

    fn err(&self, e: impl std::fmt::Display) -> DbError {
        DbError {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// Starts a transaction (the writes that follow land together at [`Self::commit`]).
    pub fn begin(&mut self) -> DbResult<()> {
        if !self.in_transaction {
            self.conn
                .execute_batch("BEGIN IMMEDIATE")
                .map_err(|e| self.err(e))?;
            self.in_transaction = true;
        }
        Ok(())
    }

    /// Commits the open transaction, if any.
    pub fn commit(&mut self) -> DbResult<()> {
        if self.in_transaction {
            self.conn.execute_batch("COMMIT").map_err(|e| self.err(e))?;
            self.in_transaction = false;
        }
        Ok(())
    }

    /// Whether a transaction is open.
    pub fn in_transaction(&self) -> bool {
        self.in_transaction
    }

    /// The id of the image named `name`.
    pub fn image_id(&self, name: &str) -> DbResult<Option<u32>> {
        self.conn
            .query_row("SELECT image_id FROM images WHERE name = ?1", [name], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.err(e))
    }

    /// All images, by id.
    pub fn images(&self) -> DbResult<Vec<ImageRow>> {
        let mut st = self
            .conn
            .prepare("SELECT image_id, name, camera_id FROM images ORDER BY image_id")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| {
                Ok(ImageRow {
                    image_id: r.get(0)?,
                    name: r.get(1)?,
                    camera_id: r.get(2)?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The camera `id`.
    pub fn camera(&self, id: u32) -> DbResult<Option<Camera>> {
        self.conn
            .query_row(
                "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras WHERE camera_id = ?1",
                [id],
                |r| {
                    let blob: Vec<u8> = r.get(4)?;
                    Ok(Camera {
                        camera_id: r.get(0)?,
                        model: r.get(1)?,
                        width: r.get(2)?,
                        height: r.get(3)?,
                        params: blob
                            .chunks_exact(8)
                            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                            .collect(),
                        prior_focal_length: r.get::<_, i64>(5)? != 0,
                    })
                },
            )
            .optional()
            .map_err(|e| self.err(e))
    }

    fn id_taken(&self, table: &str, column: &str, id: u32) -> DbResult<bool> {
        let sql = format!("SELECT 1 FROM {table} WHERE {column} = ?1");
        self.conn
            .query_row(&sql, [id], |_| Ok(()))
            .optional()
            .map(|r| r.is_some())
            .map_err(|e| self.err(e))
    }

    fn next_id(&self, table: &str, column: &str) -> DbResult<u32> {
        let sql = format!("SELECT COALESCE(MAX({column}), 0) + 1 FROM {table}");
        self.conn
            .query_row(&sql, [], |r| r.get(0))
            .map_err(|e| self.err(e))
    }

    /// Writes image `image_id` named `name` with its own camera (`camera`'s id is replaced
    /// by `image_id`), a trivial rig for the camera and a frame holding the image.
    pub fn add_image(&self, image_id: u32, name: &str, camera: &Camera) -> DbResult<()> {
        if image_id as i64 >= MAX_IMAGE_ID {
            return Err(self.err(format!("image id {image_id} is too large for COLMAP")));
        }
        let c = &self.conn;
        let run = || -> rusqlite::Result<()> {
            c.execute(
                "INSERT INTO cameras (camera_id, model, width, height, params, prior_focal_length) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![image_id, camera.model, camera.width, camera.height, f64_blob(&camera.params), camera.prior_focal_length as i64],
            )?;
            c.execute(
                "INSERT INTO rigs (rig_id, ref_sensor_id, ref_sensor_type) VALUES (?1, ?1, ?2)",
                params![image_id, SENSOR_CAMERA],
            )?;
            c.execute(
                "INSERT INTO images (image_id, name, camera_id) VALUES (?1, ?2, ?1)",
                params![image_id, name],
            )?;
            c.execute(
                "INSERT INTO frames (frame_id, rig_id) VALUES (?1, ?1)",
                params![image_id],
            )?;
            c.execute(
                "INSERT INTO frame_data (frame_id, data_id, sensor_id, sensor_type) VALUES (?1, ?1, ?1, ?2)",
                params![image_id, SENSOR_CAMERA],
            )?;
            Ok(())
        };
        run().map_err(|e| self.err(format!("adding image {name} (id {image_id}): {e}")))
    }

    /// Writes the keypoints of an image, already in COLMAP's convention
    /// ([`colmap_keypoints`]).
    pub fn write_keypoints(&self, image_id: u32, keypoints: &[[f32; 2]]) -> DbResult<()> {
        self.conn
            .execute(
                "INSERT INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                params![image_id, keypoints.len() as i64, f32_blob(keypoints)],
            )
            .map(|_| ())
            .map_err(|e| self.err(format!("keypoints of image {image_id}: {e}")))
    }

    /// The keypoints row of an image: its columns and data.
    fn keypoint_blob(&self, image_id: u32) -> DbResult<Option<(i64, Vec<u8>)>> {
        self.conn
            .query_row(
                "SELECT cols, data FROM keypoints WHERE image_id = ?1",
                [image_id],
                |r| {
                    Ok((
                        r.get(0)?,
                        r.get::<_, Option<Vec<u8>>>(1)?.unwrap_or_default(),
                    ))
                },
            )
            .optional()
            .map_err(|e| self.err(e))
    }

    /// The keypoints of an image (COLMAP's convention), if written.
    pub fn keypoints(&self, image_id: u32) -> DbResult<Option<Vec<[f32; 2]>>> {
        let blob = self.keypoint_blob(image_id)?;
        Ok(blob.map(|(cols, b)| {
            let v: Vec<f32> = words(&b).map(f32::from_le_bytes).collect();
            v.chunks_exact(cols.max(1) as usize)
                .map(|c| [c[0], c[1]])
                .collect()
        }))
    }

    /// The features COLMAP's extractor stored for an image (keypoints, descriptors and its
    /// camera's size), as stored; `None` when it has no keypoints or no descriptors
    /// ([`crate::io::colmap_features`] converts them for LightGlue).
    pub fn stored_features(&self, image_id: u32) -> DbResult<Option<StoredFeatures>> {
        let keypoints = self.keypoint_blob(image_id)?;
        let descriptors: Option<(i64, i64, i64, Vec<u8>)> = self
            .conn
            .query_row(
                "SELECT type, rows, cols, data FROM descriptors WHERE image_id = ?1",
                [image_id],
                |r| {
                    Ok((
                        r.get(0)?,
                        r.get(1)?,
                        r.get(2)?,
                        r.get::<_, Option<Vec<u8>>>(3)?.unwrap_or_default(),
                    ))
                },
            )
            .optional()
            .map_err(|e| self.err(e))?;
        let (Some((kcols, kdata)), Some((dtype, drows, dcols, ddata))) = (keypoints, descriptors)
        else {
            return Ok(None);
        };
        let size: (i64, i64) = self
            .conn
            .query_row(
                "SELECT c.width, c.height FROM images i JOIN cameras c ON c.camera_id = i.camera_id WHERE i.image_id = ?1",
                [image_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(|e| self.err(format!("the camera of image {image_id}: {e}")))?;
        let dim = |v: i64, what: &str| {
            usize::try_from(v).map_err(|_| self.err(format!("image {image_id}: {what} {v}")))
        };
        let px = |v: i64| {
            u32::try_from(v)
                .ok()
                .filter(|&p| p > 0)
                .ok_or_else(|| self.err(format!("image {image_id}: camera size {size:?}")))
        };
        Ok(Some(StoredFeatures {
            keypoint_cols: dim(kcols, "keypoint cols")?,
            keypoints: words(&kdata).map(f32::from_le_bytes).collect(),
            descriptor_type: DescriptorType::from_column(dtype),
            descriptor_rows: dim(drows, "descriptor rows")?,
            descriptor_cols: dim(dcols, "descriptor cols")?,
            descriptors: ddata,
            image_size: [px(size.0)?, px(size.1)?],
        }))
    }

    /// Writes the matches of images `(id0, id1)`, `matches[k] = [index in id0, index in
    /// id1]`, under COLMAP's pair id; the columns are swapped when `id0 > id1`.
    pub fn write_matches(&self, id0: u32, id1: u32, matches: &[[u32; 2]]) -> DbResult<()> {
        if id0 == id1 {
            return Err(self.err(format!("matches of image {id0} with itself")));
        }
        let mut blob = u32_blob(matches);
        if id0 > id1 {
            blob = swap_columns(&blob);
        }
        self.conn
            .execute(
                "INSERT INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                params![pair_id(id0, id1), matches.len() as i64, blob],
            )
            .map(|_| ())
            .map_err(|e| self.err(format!("matches of images {id0} and {id1}: {e}")))
    }

    /// The matches of `(id0, id1)` as [`Self::write_matches`] took them, if written.
    pub fn matches(&self, id0: u32, id1: u32) -> DbResult<Option<Vec<[u32; 2]>>> {
        let blob: Option<Vec<u8>> = self
            .conn
            .query_row(
                "SELECT data FROM matches WHERE pair_id = ?1",
                [pair_id(id0, id1)],
                |r| Ok(r.get::<_, Option<Vec<u8>>>(0)?.unwrap_or_default()),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        Ok(blob.map(|b| {
            let b = if id0 > id1 { swap_columns(&b) } else { b };
            let v: Vec<u32> = words(&b).map(u32::from_le_bytes).collect();
            v.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
        }))
    }

    /// The pair ids that have matches.
    pub fn matched_pairs(&self) -> DbResult<HashSet<i64>> {
        let mut st = self
            .conn
            .prepare("SELECT pair_id FROM matches")
            .map_err(|e| self.err(e))?;
        let rows = st.query_map([], |r| r.get(0)).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The ids of the images that have keypoints.
    pub fn images_with_keypoints(&self) -> DbResult<HashSet<u32>> {
        let mut st = self
            .conn
            .prepare("SELECT image_id FROM keypoints")
            .map_err(|e| self.err(e))?;
        let rows = st.query_map([], |r| r.get(0)).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The job settings recorded in the database (this crate's own table).
    pub fn job_settings(&self) -> DbResult<BTreeMap<String, String>> {
        let mut st = self
            .conn
            .prepare("SELECT key, value FROM lightglue_wgpu_job")
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Records the job's settings, or checks them against those already recorded: a rerun or
    /// a merge with other settings is refused, naming the first difference (the `extractor`
    /// before the others, whose differences it explains).
    pub fn check_job_settings(&self, settings: &BTreeMap<String, String>) -> DbResult<()> {
        let old = self.job_settings()?;
        if old.is_empty() {
            for (k, v) in settings {
                self.conn
                    .execute(
                        "INSERT INTO lightglue_wgpu_job (key, value) VALUES (?1, ?2)",
                        params![k, v],
                    )
                    .map_err(|e| self.err(e))?;
            }
            return Ok(());
        }
        for (k, v) in extractor_first(settings) {
            let was = old.get(k).map(String::as_str).unwrap_or("(unset)");
            if was != v {
                return Err(self.err(format!(
                    "written with {k} = {was}, this run has {k} = {v}; use another database or the same settings"
                )));
            }
        }
        Ok(())
    }

    /// Joins the database `other` into this one, in one transaction: images matched by name
    /// (a new image keeps its id when it is free here, else takes the next one), each with
    /// its camera, a trivial rig and a frame; keypoints and descriptors; matches under the
    /// new pair ids (columns swapped where the order of the ids flips); two-view geometries
    /// where the order is kept (elsewhere dropped: verification is to be run again). An
    /// image or pair present on both sides must hold the same data.
    pub fn merge_from(&mut self, other: impl AsRef<Path>) -> DbResult<MergeStats> {
        let other_path = other.as_ref();
        let shown = other_path.display().to_string();
        let oerr = |e: rusqlite::Error| DbError {
            path: shown.clone(),
            message: e.to_string(),
        };
        if !other_path.exists() {
            return Err(DbError {
                path: shown.clone(),
                message: "no such database".into(),
            });
        }
        let src =
            Connection::open_with_flags(other_path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .map_err(oerr)?;
        let src_db = Database {
            conn: src,
            path: shown.clone(),
            in_transaction: false,
        };
        let settings = src_db.job_settings()?;
        self.begin()?;
        let result = self.merge_inner(&src_db, &settings);
        match result {
            Ok(stats) => {
                self.commit()?;
                Ok(stats)
            }
            Err(e) => {
                let _ = self.conn.execute_batch("ROLLBACK");
                self.in_transaction = false;
                Err(e)
            }
        }
    }

    fn merge_inner(
        &self,
        src: &Database,
        settings: &BTreeMap<String, String>,
    ) -> DbResult<MergeStats> {
        let mut stats = MergeStats::default();
        if !settings.is_empty() {
            self.check_job_settings(settings).map_err(|e| DbError {
                path: src.path.clone(),
                message: format!("cannot merge into {}: {}", self.path, e.message),
            })?;
        }
        let mut map: HashMap<u32, u32> = HashMap::new();
        for img in src.images()? {
            let new_id = match self.image_id(&img.name)? {
                Some(id) => id,
                None => {
                    let camera = src.camera(img.camera_id)?.ok_or_else(|| {
                        src.err(format!(
                            "image {} has no camera {}",
                            img.name, img.camera_id
                        ))
                    })?;
                    let free = !self.id_taken("images", "image_id", img.image_id)?
                        && !self.id_taken("cameras", "camera_id", img.image_id)?
                        && !self.id_taken("rigs", "rig_id", img.image_id)?
                        && !self.id_taken("frames", "frame_id", img.image_id)?;
                    let id = if free {
                        img.image_id
                    } else {
                        [
                            self.next_id("images", "image_id")?,
                            self.next_id("cameras", "camera_id")?,
                            self.next_id("rigs", "rig_id")?,
                            self.next_id("frames", "frame_id")?,
                        ]
                        .into_iter()
                        .max()
                        .unwrap_or(1)
                    };
                    self.add_image(id, &img.name, &camera)?;
                    stats.images += 1;
                    id
                }
            };
            map.insert(img.image_id, new_id);
            if let Some(k) = src.keypoints(img.image_id)? {
                match self.keypoints(new_id)? {
                    None => {
                        self.write_keypoints(new_id, &k)?;
                        stats.keypoints += 1;
                    }
                    Some(here) if here == k => {}
                    Some(_) => {
                        return Err(src.err(format!(
                            "the keypoints of {} differ from those in {}",
                            img.name, self.path
                        )))
                    }
                }
            }
            let desc: Option<(i64, i64, i64, Vec<u8>)> = src
                .conn
                .query_row(
                    "SELECT type, rows, cols, data FROM descriptors WHERE image_id = ?1",
                    [img.image_id],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .optional()
                .map_err(|e| src.err(e))?;
            if let Some((t, rows, cols, data)) = desc {
                if !self.id_taken("descriptors", "image_id", new_id)? {
                    self.conn
                        .execute(
                            "INSERT INTO descriptors (image_id, type, rows, cols, data) VALUES (?1, ?2, ?3, ?4, ?5)",
                            params![new_id, t, rows, cols, data],
                        )
                        .map_err(|e| self.err(e))?;
                }
            }
        }
        let mapped = |old: u32| {
            map.get(&old)
                .copied()
                .ok_or_else(|| src.err(format!("a pair names image id {old}, which has no row")))
        };
        // Matches.
        let mut st = src
            .conn
            .prepare("SELECT pair_id, rows, cols, data FROM matches ORDER BY pair_id")
            .map_err(|e| src.err(e))?;
        let rows: Vec<(i64, i64, i64, Vec<u8>)> = st
            .query_map([], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get::<_, Option<Vec<u8>>>(3)?.unwrap_or_default(),
                ))
            })
            .map_err(|e| src.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| src.err(e))?;
        for (pid, n, cols, data) in rows {
            let (a, b) = pair_images(pid);
            let (na, nb) = (mapped(a)?, mapped(b)?);
            let data = if na > nb && cols == 2 {
                swap_columns(&data)
            } else {
                data
            };
            let new_pid = pair_id(na, nb);
            let here: Option<Vec<u8>> = self
                .conn
                .query_row(
                    "SELECT data FROM matches WHERE pair_id = ?1",
                    [new_pid],
                    |r| Ok(r.get::<_, Option<Vec<u8>>>(0)?.unwrap_or_default()),
                )
                .optional()
                .map_err(|e| self.err(e))?;
            match here {
                None => {
                    self.conn
                        .execute(
                            "INSERT INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, ?3, ?4)",
                            params![new_pid, n, cols, data],
                        )
                        .map_err(|e| self.err(e))?;
                    stats.pairs += 1;
                }
                Some(h) if h == data => stats.duplicate_pairs += 1,
                Some(_) => {
                    return Err(src.err(format!(
                        "the matches of image ids {a} and {b} differ from those in {}",
                        self.path
                    )))
                }
            }
        }
        // Two-view geometries, where the order of the ids is kept.
        let mut st = src
            .conn
            .prepare("SELECT pair_id, rows, cols, data, config, F, E, H, qvec, tvec, camera1, camera2 FROM two_view_geometries")
            .map_err(|e| src.err(e))?;
        type Geo = (i64, [rusqlite::types::Value; 11]);
        let geos: Vec<Geo> = st
            .query_map([], |r| {
                Ok((
                    r.get(0)?,
                    [
                        r.get(1)?,
                        r.get(2)?,
                        r.get(3)?,
                        r.get(4)?,
                        r.get(5)?,
                        r.get(6)?,
                        r.get(7)?,
                        r.get(8)?,
                        r.get(9)?,
                        r.get(10)?,
                        r.get(11)?,
                    ],
                ))
            })
            .map_err(|e| src.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| src.err(e))?;
        for (pid, v) in geos {
            let (a, b) = pair_images(pid);
            let (na, nb) = (mapped(a)?, mapped(b)?);
            if na > nb {
                stats.dropped_geometries += 1;
                continue;
            }
            let new_pid = pair_id(na, nb);
            if self.id_taken_i64("two_view_geometries", "pair_id", new_pid)? {
                continue;
            }
            self.conn
                .execute(
                    "INSERT INTO two_view_geometries (pair_id, rows, cols, data, config, F, E, H, qvec, tvec, camera1, camera2) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                    rusqlite::params_from_iter(std::iter::once(rusqlite::types::Value::Integer(new_pid)).chain(v)),
                )
                .map_err(|e| self.err(e))?;
        }
        Ok(stats)
    }

    fn id_taken_i64(&self, table: &str, column: &str, id: i64) -> DbResult<bool> {
        let sql = format!("SELECT 1 FROM {table} WHERE {column} = ?1");
        self.conn
            .query_row(&sql, [id], |_| Ok(()))
            .optional()
            .map(|r| r.is_some())
            .map_err(|e| self.err(e))
    }
}

/// What [`Database::merge_from`] added.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MergeStats {
    /// Images new to the output.
    pub images: usize,
    /// Keypoint rows copied.
    pub keypoints: usize,
    /// Pairs new to the output.
    pub pairs: usize,
    /// Pairs already there with the same matches.
    pub duplicate_pairs: usize,
    /// Two-view geometries not copied because the order of their images flipped.
    pub dropped_geometries: usize,
}

/// One image's rows.
pub type ImageContents = (u32, Camera, Option<Vec<[f32; 2]>>);

/// A database's content by image name, for comparisons: cameras and keypoints per image,
/// matches per pair of names (in the order of their ids).
#[derive(Clone, Debug, PartialEq)]
pub struct Contents {
    /// Name → (image id, camera, keypoints).
    pub images: BTreeMap<String, ImageContents>,
    /// (name of id1, name of id2) → matches.
    pub matches: BTreeMap<(String, String), Vec<[u32; 2]>>,
}

impl Database {
    /// Everything the job writes, by name.
    pub fn contents(&self) -> DbResult<Contents> {
        let mut images = BTreeMap::new();
        let mut names = HashMap::new();
        for img in self.images()? {
            let cam = self
                .camera(img.camera_id)?
                .ok_or_else(|| self.err(format!("image {} has no camera", img.name)))?;
            names.insert(img.image_id, img.name.clone());
            images.insert(
                img.name.clone(),
                (img.image_id, cam, self.keypoints(img.image_id)?),
            );
        }
        let mut matches = BTreeMap::new();
        let mut pids: Vec<i64> = self.matched_pairs()?.into_iter().collect();
        pids.sort_unstable();
        for pid in pids {
            let (a, b) = pair_images(pid);
            let name = |id| {
                names.get(&id).cloned().ok_or_else(|| {
                    self.err(format!("pair {pid} names image {id}, which has no row"))
                })
            };
            let m = self.matches(a, b)?.unwrap_or_default();
            matches.insert((name(a)?, name(b)?), m);
        }
        Ok(Contents { images, matches })
    }
}

/// Job settings in the order they are checked: `extractor` first (another extractor
/// explains every other difference), then by key.
fn extractor_first(
    settings: &BTreeMap<String, String>,
) -> impl Iterator<Item = (&String, &String)> {
    let first = settings.get_key_value("extractor");
    first
        .into_iter()
        .chain(settings.iter().filter(|(k, _)| k.as_str() != "extractor"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_ids_are_colmaps() {
        assert_eq!(pair_id(1, 2), MAX_IMAGE_ID + 2);
        assert_eq!(pair_id(2, 1), pair_id(1, 2));
        assert_eq!(pair_images(pair_id(7, 3)), (3, 7));
    }

    /// A TIFF-layout EXIF block whose Exif IFD holds one SHORT tag.
    fn exif_with(tag: u16, value: u16) -> Vec<u8> {
        let mut t = b"II*\0\x08\0\0\0".to_vec();
        let entry = |t: &mut Vec<u8>, tag: u16, ty: u16, v: u32| {
            t.extend_from_slice(&tag.to_le_bytes());
            t.extend_from_slice(&ty.to_le_bytes());
            t.extend_from_slice(&1u32.to_le_bytes());
            t.extend_from_slice(&v.to_le_bytes());
        };
        t.extend_from_slice(&1u16.to_le_bytes());
        entry(&mut t, 0x8769, 4, 26); // ExifIFDPointer
        t.extend_from_slice(&0u32.to_le_bytes());
        t.extend_from_slice(&1u16.to_le_bytes());
        entry(&mut t, tag, 3, value as u32);
        t.extend_from_slice(&0u32.to_le_bytes());
        t
    }

    #[test]
    fn focal_length_from_exif() {
        let e = exif_with(0xa405, 28); // FocalLengthIn35mmFilm
        assert_eq!(exif_focal_length(&e, 1000.0), Some(800.0));
        let cam = Camera::for_image([1000, 750], Some(&e));
        assert_eq!((cam.params[0], cam.prior_focal_length), (800.0, true));
        let cam = Camera::for_image([1000, 750], Some(b"garbage"));
        assert_eq!((cam.params[0], cam.prior_focal_length), (1200.0, false));
    }

    #[test]
    fn write_and_read_back() {
        let dir = std::env::temp_dir().join(format!("lg-colmap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.db");
        let _ = std::fs::remove_file(&p);
        let mut db = Database::open(&p).unwrap();
        db.begin().unwrap();
        let cam = Camera::for_image([640, 480], None);
        assert_eq!(cam.params, vec![768.0, 320.0, 240.0, 0.0]);
        db.add_image(2, "b.jpg", &cam).unwrap();
        db.add_image(1, "a.jpg", &Camera::for_image([100, 200], None))
            .unwrap();
        db.write_keypoints(2, &[[1.5, 2.5], [3.5, 4.5]]).unwrap();
        db.write_matches(2, 1, &[[0, 5], [1, 7]]).unwrap();
        db.commit().unwrap();
        assert_eq!(db.matches(2, 1).unwrap().unwrap(), vec![[0, 5], [1, 7]]);
        assert_eq!(db.matches(1, 2).unwrap().unwrap(), vec![[5, 0], [7, 1]]);
        assert!(
            db.write_matches(1, 2, &[]).is_err(),
            "a pair is written once"
        );
        assert_eq!(
            db.keypoints(2).unwrap().unwrap(),
            vec![[1.5, 2.5], [3.5, 4.5]]
        );
        assert_eq!(db.camera(2).unwrap().unwrap().camera_id, 2);
        let c = db.contents().unwrap();
        assert_eq!(
            c.matches[&("a.jpg".into(), "b.jpg".into())],
            vec![[5, 0], [7, 1]]
        );
        // Merge into a database where id 1 is taken by another image.
        let q = dir.join("b.db");
        let _ = std::fs::remove_file(&q);
        let mut out = Database::open(&q).unwrap();
        out.begin().unwrap();
        out.add_image(1, "z.jpg", &Camera::for_image([64, 64], None))
            .unwrap();
        out.commit().unwrap();
        let stats = out.merge_from(&p).unwrap();
        assert_eq!((stats.images, stats.pairs), (2, 1));
        let m = out.contents().unwrap();
        let a = m.images["a.jpg"].0;
        assert_ne!(a, 1);
        let b = m.images["b.jpg"].0;
        assert_eq!(out.matches(b, a).unwrap().unwrap(), vec![[0, 5], [1, 7]]);
        // Merging again adds nothing.
        let again = out.merge_from(&p).unwrap();
        assert_eq!(
            (again.images, again.pairs, again.duplicate_pairs),
            (0, 0, 1)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
