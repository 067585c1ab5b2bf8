//! `lightglue pairs` and `merge` end to end (cargo feature `cli`): the COLMAP database read back,
//! resume after an abort, shards merged, bad input. With feature `hdf5` the same runs also
//! write hloc's h5 files, which are read back, resumed and merged alongside the database.
//! GPU tests: they fail, never skip, without an adapter (the job exits 1 naming
//! mesa-vulkan-drivers).

#[path = "../../tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, OnceLock};

use common::path;
use lightglue_wgpu::io::colmap::{Contents, Database, MAX_IMAGE_ID};
use lightglue_wgpu::{ImageFeatures, TensorFile};

/// The command, as cargo built it for this test (with this test's features).
fn binary() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(common::lightglue)
}

/// What an `--h5` folder holds (nothing to compare without the feature).
#[cfg(feature = "hdf5")]
type H5 = lightglue_wgpu::io::hloc::H5Contents;
#[cfg(not(feature = "hdf5"))]
#[derive(Debug, PartialEq)]
struct H5;

/// `--h5 DIR` with the feature, nothing without.
fn h5_args(dir: &Path) -> Vec<String> {
    if cfg!(feature = "hdf5") {
        vec!["--h5".into(), s(dir).into()]
    } else {
        Vec::new()
    }
}

#[cfg(feature = "hdf5")]
fn h5_contents(dir: &Path) -> H5 {
    let (files, _) = lightglue_wgpu::io::hloc::HlocFiles::existing(dir).unwrap();
    files.contents().unwrap()
}
#[cfg(not(feature = "hdf5"))]
fn h5_contents(_: &Path) -> H5 {
    H5
}

/// A fresh directory for one test.
fn scratch(name: &str) -> PathBuf {
    common::scratch("pairs", name)
}

/// `lightglue pairs ARGS`, or `lightglue merge ...` when ARGS start with `merge`.
fn run(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(binary());
    if args.first() != Some(&"merge") {
        c.arg("pairs");
    }
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("running lightglue")
}

fn ok(out: &Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "status {:?}\nstdout: {}\nstderr: {stderr}",
        out.status,
        String::from_utf8_lossy(&out.stdout)
    );
    stderr
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Small settings for the tests.
const SMALL: [&str; 4] = ["--max-keypoints", "256", "--resize", "0"];

/// Four overlapping 224×160 views cut from the sacre_coeur pair (tiny, so fast on lavapipe).
fn synthetic_images(dir: &Path) -> PathBuf {
    let d = dir.join("images");
    std::fs::create_dir_all(d.join("sub")).unwrap();
    let a = image::open(path("assets/sacre_coeur1.jpg")).unwrap();
    let b = image::open(path("assets/sacre_coeur2.jpg")).unwrap();
    let views = [
        (&a, 100, 60, 640, 457, "a.jpg"),
        (&a, 220, 120, 600, 428, "b.png"),
        (&b, 0, 200, 768, 548, "c.jpg"),
        (&b, 60, 260, 640, 457, "sub/d.jpg"),
    ];
    for (img, x, y, w, h, name) in views {
        let v = img
            .crop_imm(x, y, w, h)
            .resize_exact(224, 160, image::imageops::FilterType::Triangle)
            .to_rgb8();
        v.save(d.join(name)).unwrap();
    }
    d
}

/// Everything a database holds, by name.
fn contents(db: &Path) -> Contents {
    Database::open(db).unwrap().contents().unwrap()
}

/// The uninterrupted sequential run over the synthetic images (shared by three tests).
fn baseline() -> &'static (PathBuf, Contents, H5) {
    static BASE: OnceLock<(PathBuf, Contents, H5)> = OnceLock::new();
    static LOCK: Mutex<()> = Mutex::new(());
    let _g = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    BASE.get_or_init(|| {
        let dir = scratch("baseline");
        let images = synthetic_images(&dir);
        let db = dir.join("full.db");
        let t = std::time::Instant::now();
        let h5 = h5_args(&dir.join("h5"));
        let mut args = vec![
            "--images",
            s(&images),
            "--sequential",
            "2",
            "--database",
            s(&db),
        ];
        args.extend(SMALL);
        args.extend(h5.iter().map(String::as_str));
        ok(&run(&args, &[]));
        eprintln!("baseline: {:.1} s", t.elapsed().as_secs_f64());
        let c = contents(&db);
        // 4 images, each with the next 2: 3 + 2 + 1 pairs... (a,b) (a,c) (b,c) (b,d) (c,d).
        assert_eq!(c.images.len(), 4);
        assert_eq!(c.matches.len(), 5);
        (images, c, h5_contents(&dir.join("h5")))
    })
}

/// The job's database read back with plain SQL equals what the job reports (JSON) and
/// keeps (feature files): cameras, rigs, frames, keypoints + 0.5, matches under COLMAP's
/// pair id with the columns swapped for a pair given in the other order.
#[test]
fn database_reads_back_what_was_written() {
    let dir = scratch("readback");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for n in ["sacre_coeur1.jpg", "sacre_coeur2.jpg"] {
        std::fs::copy(path(&format!("assets/{n}")), images.join(n)).unwrap();
    }
    // Given as (2, 1): image ids 2 and 1, so the stored columns are swapped.
    let pairs = dir.join("pairs.txt");
    std::fs::write(&pairs, "# a comment\nsacre_coeur2.jpg sacre_coeur1.jpg\n\n").unwrap();
    let (db, json, feats) = (dir.join("o.db"), dir.join("json"), dir.join("features"));
    let h5 = h5_args(&dir.join("h5"));
    let t = std::time::Instant::now();
    let mut args = vec![
        "--images",
        s(&images),
        "--pairs",
        s(&pairs),
        "--database",
        s(&db),
        "--json",
        s(&json),
        "--features",
        s(&feats),
        "--max-keypoints",
        "512",
    ];
    args.extend(h5.iter().map(String::as_str));
    ok(&run(&args, &[]));
    eprintln!(
        "sacre_coeur at 512 keypoints: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(json.join("sacre_coeur2.jpg_sacre_coeur1.jpg.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(report["schema"], "lightglue-wgpu/pair");
    assert_eq!(report["version"], 1);
    let conn = rusqlite::Connection::open(&db).unwrap();
    let q = |sql: &str| -> Vec<Vec<rusqlite::types::Value>> {
        let mut st = conn.prepare(sql).unwrap();
        let n = st.column_count();
        st.query_map([], |r| (0..n).map(|i| r.get(i)).collect())
            .unwrap()
            .map(|r| r.unwrap())
            .collect()
    };
    use rusqlite::types::Value::{Blob, Integer, Text};
    assert_eq!(
        q("SELECT image_id, name, camera_id FROM images ORDER BY image_id"),
        vec![
            vec![Integer(1), Text("sacre_coeur1.jpg".into()), Integer(1)],
            vec![Integer(2), Text("sacre_coeur2.jpg".into()), Integer(2)],
        ]
    );
    let cams = q("SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras ORDER BY camera_id");
    for (row, (w, h)) in cams.iter().zip([(1024i64, 731i64), (768, 1024)]) {
        assert_eq!(
            row[1..4],
            [Integer(2), Integer(w), Integer(h)],
            "SIMPLE_RADIAL, image size"
        );
        let Blob(p) = &row[4] else { panic!("params") };
        let p: Vec<f64> = p
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let f = 1.2 * w.max(h) as f64;
        assert_eq!(p, vec![f, w as f64 / 2.0, h as f64 / 2.0, 0.0]);
        assert_eq!(row[5], Integer(0), "no EXIF: no focal prior");
    }
    assert_eq!(
        q("SELECT rig_id, ref_sensor_id, ref_sensor_type FROM rigs ORDER BY rig_id"),
        vec![
            vec![Integer(1), Integer(1), Integer(0)],
            vec![Integer(2), Integer(2), Integer(0)]
        ]
    );
    assert_eq!(
        q("SELECT frame_id, data_id, sensor_id, sensor_type FROM frame_data ORDER BY frame_id"),
        vec![
            vec![Integer(1), Integer(1), Integer(1), Integer(0)],
            vec![Integer(2), Integer(2), Integer(2), Integer(0)],
        ]
    );
    for (id, name, key) in [
        (1, "sacre_coeur1.jpg", "image1"),
        (2, "sacre_coeur2.jpg", "image0"),
    ] {
        let f = ImageFeatures::read(feats.join(format!("{name}.safetensors"))).unwrap();
        assert_eq!(report[key]["keypoints"].as_u64(), Some(f.len() as u64));
        assert!(f.len() > 100 && f.len() <= 512);
        let rows = q(&format!(
            "SELECT rows, cols, data FROM keypoints WHERE image_id = {id}"
        ));
        assert_eq!(rows[0][..2], [Integer(f.len() as i64), Integer(2)]);
        let Blob(b) = &rows[0][2] else {
            panic!("keypoints blob")
        };
        let got: Vec<f32> = b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let want: Vec<f32> = f
            .keypoints
            .iter()
            .flat_map(|k| [k[0] + 0.5, k[1] + 0.5])
            .collect();
        assert_eq!(got, want, "keypoints of {name}: +0.5, bit for bit");
    }
    let matches: Vec<[u32; 2]> = serde_json::from_value(report["matches"].clone()).unwrap();
    assert!(matches.len() > 50, "{} matches", matches.len());
    let rows = q("SELECT pair_id, rows, cols, data FROM matches");
    assert_eq!(rows.len(), 1);
    assert_eq!(
        rows[0][..3],
        [
            Integer(MAX_IMAGE_ID + 2),
            Integer(matches.len() as i64),
            Integer(2)
        ]
    );
    let Blob(b) = &rows[0][3] else {
        panic!("matches blob")
    };
    let got: Vec<u32> = b
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let want: Vec<u32> = matches.iter().flat_map(|m| [m[1], m[0]]).collect();
    assert_eq!(got, want, "columns swapped: image 1's index first");
    #[cfg(feature = "hdf5")]
    {
        use lightglue_wgpu::io::hloc::{keypoint_uncertainty, Precision};
        let c = h5_contents(&dir.join("h5"));
        for name in ["sacre_coeur1.jpg", "sacre_coeur2.jpg"] {
            let f = ImageFeatures::read(feats.join(format!("{name}.safetensors"))).unwrap();
            let (got, p, u) = &c.features[name];
            assert_eq!(
                got, &f,
                "{name}: features.h5 holds the feature file's values"
            );
            assert_eq!(*p, Precision::Float32);
            assert_eq!(*u, keypoint_uncertainty(f.image_size, Some(1024)));
        }
        let pair = &c.matches["sacre_coeur2.jpg/sacre_coeur1.jpg"];
        assert_eq!(pair.matches(), matches, "matches.h5: the pair as given");
        assert_eq!(c.matches.len(), 1);
    }
    // A rerun finds everything done and changes nothing.
    let before = (contents(&db), h5_contents(&dir.join("h5")));
    let err = ok(&run(&args, &[]));
    assert!(err.contains("1 already in"), "{err}");
    assert!((contents(&db), h5_contents(&dir.join("h5"))) == before);
    // Other settings are refused.
    let out = run(
        &[
            "--images",
            s(&images),
            "--pairs",
            s(&pairs),
            "--database",
            s(&db),
        ],
        &[],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("max_keypoints"));
    // The extractor and its options are recorded: in the settings, the reports, the feature
    // files.
    let settings = Database::open(&db).unwrap().job_settings().unwrap();
    assert_eq!(settings["extractor"], "disk");
    assert_eq!(settings["detection_threshold"], "0");
    assert_eq!(report["config"]["extractor"], "disk");
    assert_eq!(report["config"]["detection_threshold"], 0.0);
    let file = TensorFile::open(feats.join("sacre_coeur1.jpg.safetensors")).unwrap();
    assert_eq!(file.metadata("extractor"), Some("disk"));
    assert_eq!(file.metadata("max_keypoints"), Some("512"));
    // Another extractor (or another threshold) is refused by each output before any
    // extraction (so this holds while ALIKED is unbuilt), naming both; nothing is created.
    let other_db = dir.join("other.db");
    let mut rows: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--extractor", "aliked-n16", "--database", s(&db)],
            "written with extractor = disk, this run has extractor = aliked-n16; use another database",
        ),
        (
            vec!["--detection-threshold", "1", "--database", s(&db)],
            "written with detection_threshold = 0, this run has detection_threshold = 1",
        ),
        (
            vec!["--extractor", "aliked-n16", "--database", s(&other_db), "--features", s(&feats)],
            "sacre_coeur1.jpg.safetensors: extracted with extractor = disk, this run has extractor = aliked-n16",
        ),
    ];
    let h5_dir = dir.join("h5");
    if cfg!(feature = "hdf5") {
        rows.push((
            vec!["--extractor", "aliked-n32", "--h5", s(&h5_dir)],
            "written with extractor = disk, this run has extractor = aliked-n32; use another --h5 folder",
        ));
    }
    for (extra, expect) in rows {
        let mut args = vec![
            "--images",
            s(&images),
            "--pairs",
            s(&pairs),
            "--max-keypoints",
            "512",
        ];
        args.extend(extra);
        let out = run(&args, &[]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    assert!(!other_db.exists(), "a database was created");
    assert!((contents(&db), h5_contents(&h5_dir)) == before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Killed after two pairs (in an open transaction), rerun: the same database as an
/// uninterrupted run, ids and all.
#[test]
fn resume_after_an_abort_equals_an_uninterrupted_run() {
    let (images, full, full_h5) = baseline();
    let dir = scratch("resume");
    let db = dir.join("resumed.db");
    let h5 = h5_args(&dir.join("h5"));
    let mut args = vec![
        "--images",
        s(images),
        "--sequential",
        "2",
        "--database",
        s(&db),
    ];
    args.extend(SMALL);
    args.extend(h5.iter().map(String::as_str));
    let out = run(&args, &[("LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS", "2")]);
    assert!(!out.status.success(), "the hook aborts");
    let partial = contents(&db);
    assert!(
        partial.matches.len() < 5,
        "{} pairs before the abort",
        partial.matches.len()
    );
    let err = ok(&run(&args, &[]));
    assert!(
        err.contains(&format!("{} already in", partial.matches.len()))
            || partial.matches.is_empty(),
        "{err}"
    );
    assert_eq!(&contents(&db), full);
    assert!(
        h5_contents(&dir.join("h5")) == *full_h5,
        "h5 files as uninterrupted"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// On the tiled kernels, pairs matched in batches (`--batch 4`) are those matched one at a
/// time, and a kill in the middle of a batch loses nothing: the rerun completes it.
#[test]
fn batches_equal_one_pair_at_a_time_and_survive_a_kill() {
    let (images, _, _) = baseline();
    let dir = scratch("batch");
    let features = dir.join("features");
    let tiled = [("LIGHTGLUE_KERNELS", "tiled")];
    let job = |db: &Path, batch: &'static str| -> Vec<String> {
        let mut args: Vec<String> = [
            "--images",
            s(images),
            "--sequential",
            "2",
            "--database",
            s(db),
            "--features",
            s(&features),
            "--batch",
            batch,
        ]
        .map(String::from)
        .to_vec();
        args.extend(SMALL.map(String::from));
        args
    };
    let run_job = |db: &Path, batch: &'static str, env: &[(&str, &str)]| {
        let a = job(db, batch);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        run(&a, env)
    };
    let one = dir.join("one.db");
    let out = ok(&run_job(&one, "1", &tiled));
    assert!(out.is_empty() || !out.contains("failed"), "{out}");
    let batched = dir.join("batched.db");
    let text = String::from_utf8_lossy(&run_job(&batched, "4", &tiled).stdout).into_owned();
    assert!(text.contains("batches of 4"), "{text}");
    assert_eq!(
        contents(&batched),
        contents(&one),
        "batched as one at a time"
    );
    // Killed after the 2nd pair of the first batch of 4 was written, uncommitted.
    let killed = dir.join("killed.db");
    let abort = [tiled[0], ("LIGHTGLUE_WGPU_ABORT_AFTER_PAIRS", "2")];
    assert!(
        !run_job(&killed, "4", &abort).status.success(),
        "the hook aborts"
    );
    assert!(contents(&killed).matches.len() < 5);
    ok(&run_job(&killed, "4", &tiled));
    assert_eq!(
        contents(&killed),
        contents(&one),
        "the rerun completes the batch"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Shards 0/2 and 1/2, merged, equal the unsharded run; merging again adds nothing.
#[test]
fn shards_merged_equal_the_unsharded_run() {
    let (images, full, full_h5) = baseline();
    let dir = scratch("shards");
    let mut dbs = Vec::new();
    for i in 0..2 {
        let db = dir.join(format!("s{i}.db"));
        let shard = format!("{i}/2");
        let h5 = h5_args(&dir.join(format!("h5-{i}")));
        let mut args = vec![
            "--images",
            s(images),
            "--sequential",
            "2",
            "--database",
            s(&db),
            "--shard",
            &shard,
            "--workers",
            "1",
        ];
        args.extend(SMALL);
        args.extend(h5.iter().map(String::as_str));
        ok(&run(&args, &[]));
        dbs.push(db);
    }
    let (n0, n1) = (
        contents(&dbs[0]).matches.len(),
        contents(&dbs[1]).matches.len(),
    );
    assert_eq!((n0, n1), (2, 3), "contiguous blocks of the 5 pairs");
    let merged = dir.join("merged.db");
    ok(&run(
        &["merge", "--database", s(&merged), s(&dbs[1]), s(&dbs[0])],
        &[],
    ));
    assert_eq!(&contents(&merged), full);
    ok(&run(&["merge", "--database", s(&merged), s(&dbs[0])], &[]));
    assert_eq!(&contents(&merged), full);
    if cfg!(feature = "hdf5") {
        let (h0, h1, hm) = (dir.join("h5-0"), dir.join("h5-1"), dir.join("h5-merged"));
        for _ in 0..2 {
            ok(&run(&["merge", "--h5", s(&hm), s(&h1), s(&h0)], &[]));
            assert!(h5_contents(&hm) == *full_h5, "merged h5 files as unsharded");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Each bad line or image gets its own message, the good pairs are matched, exit status 2.
#[test]
fn bad_input_is_reported_and_the_rest_completes() {
    let dir = scratch("bad");
    let images = synthetic_images(&dir);
    std::fs::write(images.join("text.jpg"), "not an image\n").unwrap();
    let jpeg = std::fs::read(images.join("a.jpg")).unwrap();
    std::fs::write(images.join("truncated.jpg"), &jpeg[..jpeg.len() / 2]).unwrap();
    let pairs = dir.join("pairs.txt");
    std::fs::write(
        &pairs,
        "a.jpg b.png\n\
         a.jpg missing.jpg\n\
         a.jpg a.jpg\n\
         b.png a.jpg\n\
         a.jpg text.jpg\n\
         lonely.jpg\n\
         b.png truncated.jpg\n\
         b.png c.jpg\n",
    )
    .unwrap();
    let db = dir.join("bad.db");
    let mut args = vec![
        "--images",
        s(&images),
        "--pairs",
        s(&pairs),
        "--database",
        s(&db),
    ];
    args.extend(SMALL);
    let out = run(&args, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for expect in [
        "pairs.txt:2: no image missing.jpg",
        "pairs.txt:3: a.jpg is paired with itself",
        "pairs.txt:4: b.png a.jpg duplicates line 1",
        "pairs.txt:6: expected two image names",
        "pair a.jpg text.jpg failed",
        "not a JPEG or PNG",
        "pair b.png truncated.jpg failed",
        "truncated JPEG",
    ] {
        assert!(err.contains(expect), "no `{expect}` in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("2 pairs matched, 2 failed, 4 input lines rejected"),
        "{stdout}"
    );
    let c = contents(&db);
    let names: Vec<_> = c.matches.keys().cloned().collect();
    assert_eq!(
        names,
        [
            ("a.jpg".to_string(), "b.png".to_string()),
            ("b.png".to_string(), "c.jpg".to_string())
        ]
    );
    assert!(!c.images.contains_key("text.jpg") && !c.images.contains_key("truncated.jpg"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// hloc's files alone (no database): the same features and pairs as the baseline's, and a
/// pair given the other way round is found there and not matched again.
#[cfg(feature = "hdf5")]
#[test]
fn h5_alone_holds_what_the_full_run_holds() {
    let (images, _, full_h5) = baseline();
    let dir = scratch("h5only");
    let (pairs, h5) = (dir.join("pairs.txt"), dir.join("h5"));
    std::fs::write(&pairs, "a.jpg b.png\nc.jpg sub/d.jpg\n").unwrap();
    let mut args = vec!["--images", s(images), "--pairs", s(&pairs), "--h5", s(&h5)];
    args.extend(SMALL);
    ok(&run(&args, &[]));
    let c = h5_contents(&h5);
    assert_eq!(c.features, full_h5.features, "every image of the two pairs");
    let keys = ["a.jpg/b.png", "c.jpg/sub-d.jpg"];
    let want: std::collections::BTreeMap<_, _> = keys
        .iter()
        .map(|k| (k.to_string(), full_h5.matches[*k].clone()))
        .collect();
    assert_eq!(c.matches, want);
    std::fs::write(&pairs, "b.png a.jpg\n").unwrap();
    let err = ok(&run(&args, &[]));
    assert!(err.contains("1 already in"), "{err}");
    assert!(h5_contents(&h5) == c);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The job with ALIKED: its feature files record the extractor and hold what the library's
/// `Aliked` extracts from the same image; the database holds those keypoints (+ 0.5, COLMAP's
/// pixel convention) and the matches of the ALIKED LightGlue.
#[test]
fn aliked_features_reach_the_database() {
    use lightglue_wgpu::extract::ExtractOptions;
    let (images, _, _) = baseline();
    let dir = scratch("aliked");
    let (pairs, db, feats) = (
        dir.join("pairs.txt"),
        dir.join("out.db"),
        dir.join("features"),
    );
    std::fs::write(&pairs, "a.jpg b.png\n").unwrap();
    let mut args = vec![
        "--images",
        s(images),
        "--pairs",
        s(&pairs),
        "--database",
        s(&db),
        "--features",
        s(&feats),
        "--extractor",
        "aliked-n16",
    ];
    args.extend(SMALL);
    ok(&run(&args, &[]));
    let c = contents(&db);
    assert_eq!(c.images.len(), 2);
    let m = &c.matches[&("a.jpg".to_string(), "b.png".to_string())];
    assert!(m.len() > 10, "{} matches", m.len());
    let aliked =
        lightglue_wgpu::extract::pretrained(&common::gpu(), "aliked-n16".parse().unwrap()).unwrap();
    let options = ExtractOptions {
        max_keypoints: Some(256),
        resize: None,
        detection_threshold: None,
    };
    let f = TensorFile::open(feats.join("a.jpg.safetensors")).unwrap();
    let recorded = lightglue_wgpu::extract::recorded_extractor(&f).unwrap();
    assert_eq!(recorded.map(|k| k.name()), Some("aliked-n16"));
    let job = ImageFeatures::from_tensors(&f).unwrap();
    let lib = aliked
        .extract(&image::open(images.join("a.jpg")).unwrap(), &options)
        .unwrap();
    assert_eq!(job.keypoints, lib.keypoints);
    assert_eq!(job.descriptors, lib.descriptors);
    let kp = c.images["a.jpg"]
        .2
        .as_ref()
        .expect("keypoints in the database");
    assert_eq!(kp.len(), lib.len());
    for (a, b) in kp.iter().zip(&lib.keypoints) {
        assert!((a[0] - (b[0] + 0.5)).abs() < 1e-4 && (a[1] - (b[1] + 0.5)).abs() < 1e-4);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
