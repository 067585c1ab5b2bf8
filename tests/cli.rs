//! The `lightglue` command end to end: `match` on a small real pair and on bad input, every
//! subcommand's `--help`, `pairs --shard auto` outside a job array.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use common::path;

/// The command (built in this profile and target directory).
fn binary() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| common::lightglue(&[]))
}

/// A fresh directory for one test.
fn scratch(name: &str) -> PathBuf {
    common::scratch("cli", name)
}

/// `lightglue match ARGS` in `dir`.
fn run(dir: &Path, args: &[&str]) -> Output {
    Command::new(binary())
        .arg("match")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("running lightglue match")
}

/// Two small views of the DSC pair: a 320-wide PNG and a 300-wide JPEG crop.
fn small_pair(dir: &Path) -> (PathBuf, PathBuf) {
    let a = image::open(path("assets/DSC_0410.JPG")).unwrap();
    let b = image::open(path("assets/DSC_0411.JPG")).unwrap();
    let a = a.resize_exact(320, 213, image::imageops::FilterType::Triangle);
    let b =
        b.crop_imm(40, 30, 940, 620)
            .resize_exact(300, 198, image::imageops::FilterType::Triangle);
    let (pa, pb) = (dir.join("a.png"), dir.join("b.jpg"));
    a.save(&pa).unwrap();
    b.to_rgb8().save(&pb).unwrap();
    (pa, pb)
}

#[test]
fn matches_a_small_pair() {
    let dir = scratch("pair");
    let (a, b) = small_pair(&dir);
    let out = run(
        &dir,
        &[
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--resize",
            "320",
            "--max-keypoints",
            "512",
            "--output",
            "m.json",
            "--viz",
            "m.png",
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "stdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("m.json") && stdout.contains("m.png"),
        "outputs not named on stdout: {stdout}"
    );
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("m.json")).unwrap()).unwrap();
    assert_eq!(
        (
            doc["image0"]["width"].as_u64(),
            doc["image0"]["height"].as_u64()
        ),
        (Some(320), Some(213))
    );
    assert_eq!(
        (
            doc["image1"]["width"].as_u64(),
            doc["image1"]["height"].as_u64()
        ),
        (Some(300), Some(198))
    );
    let n = doc["num_matches"].as_u64().unwrap() as usize;
    assert!(n > 20, "{n} matches");
    let k0 = doc["keypoints0"].as_array().unwrap();
    let k1 = doc["keypoints1"].as_array().unwrap();
    assert!(k0.len() > 100 && k0.len() <= 512 && k1.len() > 100 && k1.len() <= 512);
    assert_eq!(doc["image0"]["keypoints"].as_u64(), Some(k0.len() as u64));
    for k in k0 {
        let (x, y) = (k[0].as_f64().unwrap(), k[1].as_f64().unwrap());
        assert!(
            (0.0..320.0).contains(&x) && (0.0..213.0).contains(&y),
            "keypoint {k}"
        );
    }
    let matches = doc["matches"].as_array().unwrap();
    let scores = doc["scores"].as_array().unwrap();
    assert_eq!((matches.len(), scores.len()), (n, n));
    for (m, s) in matches.iter().zip(scores) {
        assert!(
            (m[0].as_u64().unwrap() as usize) < k0.len()
                && (m[1].as_u64().unwrap() as usize) < k1.len()
        );
        let s = s.as_f64().unwrap();
        assert!(s > 0.1 && s <= 1.0, "score {s}");
    }
    let stop = doc["stop_layer"].as_u64().unwrap();
    assert!((1..=9).contains(&stop));
    assert_eq!(doc["pruning"]["prune0"].as_array().unwrap().len(), k0.len());
    assert!(doc["pruning"]["pruned1"].as_u64().is_some());
    for key in ["load", "setup", "extract", "match", "total"] {
        assert!(
            doc["timings_ms"][key].as_f64().unwrap() >= 0.0,
            "timing {key}"
        );
    }
    assert!(!doc["device"]["adapter"].as_str().unwrap().is_empty());
    assert!(doc["device"]["backend"].is_string());
    let png = image::open(dir.join("m.png")).unwrap();
    assert_eq!(png.height(), 198 + 60, "common height plus the caption bar");
    assert!(png.width() >= 300 * 2);
    // Nothing else left behind (no temporary files).
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["a.png", "b.jpg", "m.json", "m.png"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Each bad input fails with a one-line message, a non-zero exit and no output files.
#[test]
fn bad_input_fails_cleanly() {
    let dir = scratch("bad");
    let good = path("assets/DSC_0410.JPG");
    let good = good.to_str().unwrap();
    std::fs::write(dir.join("text.jpg"), "not an image\n").unwrap();
    image::RgbImage::new(12, 40)
        .save(dir.join("tiny.png"))
        .unwrap();
    let jpeg = std::fs::read(good).unwrap();
    std::fs::write(dir.join("truncated.jpg"), &jpeg[..jpeg.len() / 2]).unwrap();
    // Garbage in the middle of the scan (as from a bad download): bytes of all values, so
    // markers that cannot be there. (Damage that keeps the marker structure decodes as
    // noise, as with libjpeg / OpenCV.)
    let mut corrupt = jpeg.clone();
    let mut s = 12345u32;
    for b in corrupt[jpeg.len() / 3..jpeg.len() / 3 + 4000].iter_mut() {
        s = s.wrapping_mul(1103515245).wrapping_add(12345);
        *b = (s >> 16) as u8;
    }
    std::fs::write(dir.join("corrupt.jpg"), &corrupt).unwrap();
    let rows: [(&[&str], &str); 7] = [
        (&["missing.jpg", good], "missing.jpg"),
        (&["text.jpg", good], "not a JPEG or PNG"),
        (&[good, "tiny.png"], "16×16"),
        (&["truncated.jpg", good], "truncated"),
        (&["corrupt.jpg", good], "corrupt"),
        (
            &[good, good, "--output", "no/such/dir/m.json"],
            "cannot write",
        ),
        (&[good, good, "--viz", "no/such/dir/m.png"], "cannot write"),
    ];
    for (args, expect) in rows {
        let out = run(&dir, args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(
            stderr.lines().count(),
            1,
            "{args:?}: not one line: {stderr}"
        );
        assert!(
            stderr.contains(expect) && !stderr.contains("panicked"),
            "{args:?}: {stderr}"
        );
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("json") || n.contains(".png.") || n == "matches.png")
            .collect();
        assert!(left.is_empty(), "{args:?} left {left:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--help` of the command and of each subcommand: exit 0, the usage on stdout.
#[test]
fn every_command_has_help() {
    let subcommands: [&[&str]; 11] = [
        &[],
        &["match"],
        &["match-features"],
        &["pairs"],
        &["merge"],
        &["weights"],
        &["weights", "path"],
        &["weights", "fetch"],
        &["weights", "verify"],
        &["weights", "import"],
        &["weights", "convert"],
    ];
    for sub in subcommands {
        let out = Command::new(binary())
            .args(sub)
            .arg("--help")
            .output()
            .expect("running lightglue");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(0), "{sub:?}: {stdout}");
        assert!(stdout.contains("Usage: lightglue"), "{sub:?}: {stdout}");
    }
}

/// `pairs --shard auto` outside a job array: exit 2 and one line naming the variables it
/// looked for, before any GPU work.
#[test]
fn shard_auto_outside_a_job_array_fails_clearly() {
    let dir = scratch("shard-auto");
    let pairs = dir.join("pairs.txt");
    std::fs::write(&pairs, "DSC_0410.JPG DSC_0411.JPG\n").unwrap();
    let mut cmd = Command::new(binary());
    cmd.args(["pairs", "--images"])
        .arg(path("assets"))
        .arg("--pairs")
        .arg(&pairs)
        .arg("--database")
        .arg(dir.join("out.db"))
        .args(["--shard", "auto"]);
    for var in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_STEP",
        "JOB_COMPLETION_INDEX",
    ] {
        cmd.env_remove(var);
    }
    let out = cmd.output().expect("running lightglue pairs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "not one line: {stderr}");
    for var in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        assert!(stderr.contains(var), "{var} not named: {stderr}");
    }
    assert!(!dir.join("out.db").exists(), "a database was created");
    let _ = std::fs::remove_dir_all(&dir);
}
