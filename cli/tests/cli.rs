//! The `lightglue` command end to end: `match` on a small real pair and on bad input, every
//! subcommand's `--help`, `pairs --shard auto` outside a job array, `--extractor` (unknown
//! names, aliked-t16 refused, `match-features` choosing its matcher by the files' extractor,
//! SuperPoint with its LightGlue).

#[path = "../../tests/common/mod.rs"]
mod common;
#[path = "../../tests/common/seeded.rs"]
mod seeded;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use common::path;
use lightglue_wgpu::{ExtractorKind, ImageFeatures};

/// The command (built in this profile and target directory).
fn binary() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(common::lightglue)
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
    assert_eq!(doc["config"]["extractor"], "disk");
    assert_eq!(doc["config"]["detection_threshold"], 0.0);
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

/// `lightglue ARGS` in `dir`.
fn lightglue(dir: &Path, args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("running lightglue")
}

/// The files in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// A feature file of `n` points with `dim`-D descriptors, recording `extractor` when given.
fn feature_file(path: &Path, n: usize, dim: usize, extractor: Option<&str>, seed: u64) {
    let r = common::random(n * (dim + 2), seed);
    let f = ImageFeatures {
        keypoints: (0..n)
            .map(|i| [100.0 + 90.0 * r[2 * i], 80.0 + 70.0 * r[2 * i + 1]])
            .collect(),
        scores: vec![1.0; n],
        descriptors: r[2 * n..].to_vec(),
        descriptor_dim: dim,
        image_size: [200, 160],
        scale_orientation: None,
    };
    let meta = extractor
        .map(|e| [("extractor".to_string(), e.to_string())].into())
        .unwrap_or_default();
    f.write_with(path, &meta).unwrap();
}

/// An unknown `--extractor` is a usage error (exit 2) listing every name, in each command
/// that takes one; names are taken in any case.
#[test]
fn unknown_extractors_are_refused_with_the_list_of_names() {
    let dir = scratch("extractor-names");
    let a = path("assets/DSC_0410.JPG");
    let a = a.to_str().unwrap();
    let commands: [&[&str]; 3] = [
        &["match", a, a],
        &[
            "pairs",
            "--images",
            ".",
            "--exhaustive",
            "--database",
            "o.db",
        ],
        &["match-features", "a.safetensors", "b.safetensors"],
    ];
    for cmd in commands {
        let out = lightglue(&dir, &[cmd, &["--extractor", "superglue"]].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd:?}: {stderr}");
        assert!(stderr.contains("superglue"), "{cmd:?}: {stderr}");
        for k in ExtractorKind::ALL {
            assert!(
                stderr.contains(k.name()),
                "{cmd:?}: {} not listed: {stderr}",
                k.name()
            );
        }
    }
    assert!(listing(&dir).is_empty(), "left {:?}", listing(&dir));
    // Any case; the help lists the names.
    let out = lightglue(&dir, &["pairs", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("--extractor") && help.contains("aliked-n16rot"),
        "{help}"
    );
    let out = lightglue(
        &dir,
        &[
            "match",
            "missing.jpg",
            a,
            "--extractor",
            "ALIKED-N16",
            "--no-viz",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "parsed, then the image is missing: {stderr}"
    );
    assert!(stderr.contains("missing.jpg"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// aliked-t16's 64-D descriptors have no released LightGlue: refused (exit 2, one line
/// naming the 128-D ALIKED descriptors it takes) before any output exists, by `match`,
/// `pairs` and `match-features`; so are feature files of two extractors, or of another
/// than `--extractor`.
#[test]
fn aliked_t16_and_mixed_features_are_refused_before_any_output() {
    let dir = scratch("t16");
    let a = path("assets/DSC_0410.JPG");
    let b = path("assets/DSC_0411.JPG");
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    std::fs::write(dir.join("pairs.txt"), "DSC_0410.JPG DSC_0411.JPG\n").unwrap();
    feature_file(&dir.join("t16.safetensors"), 10, 64, Some("aliked-t16"), 1);
    feature_file(&dir.join("n16.safetensors"), 10, 128, Some("aliked-n16"), 2);
    feature_file(&dir.join("disk.safetensors"), 10, 128, Some("disk"), 3);
    feature_file(&dir.join("plain.safetensors"), 10, 128, None, 4);
    let before = listing(&dir);
    let assets = path("assets");
    let mut pairs = vec![
        "pairs",
        "--images",
        assets.to_str().unwrap(),
        "--pairs",
        "pairs.txt",
        "--database",
        "o.db",
        "--json",
        "json",
        "--features",
        "feats",
        "--extractor",
        "aliked-t16",
    ];
    if cfg!(feature = "hdf5") {
        pairs.extend(["--h5", "h5"]);
    }
    let t16 = "aliked-t16 gives 64-D descriptors, but the released LightGlue for ALIKED (aliked_lightglue) takes 128-D ALIKED descriptors";
    let rows: [(&[&str], &str); 6] = [
        (
            &[
                "match",
                a,
                b,
                "--extractor",
                "aliked-t16",
                "--output",
                "m.json",
                "--viz",
                "m.png",
            ],
            t16,
        ),
        (&pairs, t16),
        (
            &["match-features", "t16.safetensors", "t16.safetensors"],
            t16,
        ),
        (
            &[
                "match-features",
                "plain.safetensors",
                "plain.safetensors",
                "--extractor",
                "aliked-t16",
            ],
            t16,
        ),
        (
            &["match-features", "disk.safetensors", "n16.safetensors"],
            "disk.safetensors records extractor disk, n16.safetensors records aliked-n16",
        ),
        (
            &[
                "match-features",
                "plain.safetensors",
                "n16.safetensors",
                "--extractor",
                "aliked-n32",
            ],
            "n16.safetensors records extractor aliked-n16, but --extractor is aliked-n32",
        ),
    ];
    for (args, expect) in rows {
        let out = lightglue(&dir, args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(
            stderr.lines().count(),
            1,
            "{args:?}: not one line: {stderr}"
        );
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
        assert_eq!(listing(&dir), before, "{args:?} left files");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `match-features` matches ALIKED features (a file recording `aliked-n16`) with
/// aliked_lightglue, as the official LightGlue does (tools/reference.py's fixture), and says
/// so in the report.
#[test]
fn match_features_takes_the_matcher_of_the_files_extractor() {
    let dir = scratch("match-features-aliked");
    let f = common::fixture("aliked_sacre_1024");
    let pair = common::Pair::load(&f);
    let meta = [("extractor".to_string(), "aliked-n16".to_string())].into();
    for i in 0..2 {
        let n = pair.kpts[i].len();
        ImageFeatures {
            keypoints: pair.kpts[i].clone(),
            scores: vec![0.0; n],
            descriptors: pair.desc[i].clone(),
            descriptor_dim: 128,
            image_size: pair.size[i].map(|v| v as u32),
            scale_orientation: None,
        }
        .write_with(dir.join(format!("f{i}.safetensors")), &meta)
        .unwrap();
    }
    let out = lightglue(
        &dir,
        &[
            "match-features",
            "f0.safetensors",
            "f1.safetensors",
            "--output",
            "m.json",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("m.json")).unwrap()).unwrap();
    assert_eq!(doc["config"]["extractor"], "aliked-n16");
    // The official adaptive run's matches (tools/reference.py), to a few: another matcher's
    // weights find far fewer.
    let want: Vec<i32> = f.i32("adaptive.matches0").unwrap().1;
    let got: Vec<i32> = serde_json::from_value(doc["matches0"].clone()).unwrap();
    let same = got
        .iter()
        .zip(&want)
        .filter(|(g, w)| g == w && **w >= 0)
        .count();
    let official = want.iter().filter(|&&m| m >= 0).count();
    assert!(
        same as f64 >= 0.95 * official as f64,
        "{same} of the official {official} matches"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--extractor superpoint` runs SuperPoint and the superpoint LightGlue (256-D, no input
/// projection) from `--weights-dir`, and gives what the library's pipeline gives with the
/// same files. The released files are on GitHub, which CI does not reach: seeded weights of
/// their shapes, the recipes of the parity fixtures (tests/superpoint.rs and
/// tests/matchers.rs check those against the official code).
#[test]
fn superpoint_runs_through_the_command() {
    use lightglue_wgpu::pipeline::{Pipeline, PipelineConfig};
    use lightglue_wgpu::ExtractOptions;

    let dir = scratch("superpoint");
    let weights = dir.join("weights");
    std::fs::create_dir_all(&weights).unwrap();
    for (fixture, file) in [
        ("superpoint_extract_small", "superpoint.safetensors"),
        ("superpoint_synth_256", "superpoint_lightglue.safetensors"),
    ] {
        let f = common::fixture(fixture);
        let recipe = f.metadata("seeded_weights").expect("a seeded recipe");
        std::fs::write(weights.join(file), seeded::safetensors(recipe, &[])).unwrap();
    }
    let (a, b) = small_pair(&dir);
    let out = run(
        &dir,
        &[
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--extractor",
            "superpoint",
            "--weights-dir",
            weights.to_str().unwrap(),
            "--resize",
            "320",
            "--max-keypoints",
            "256",
            "--output",
            "m.json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("m.json")).unwrap()).unwrap();
    assert_eq!(doc["config"]["extractor"].as_str(), Some("superpoint"));
    let got: Vec<[u64; 2]> = doc["matches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| [m[0].as_u64().unwrap(), m[1].as_u64().unwrap()])
        .collect();

    let config = PipelineConfig {
        extractor: ExtractorKind::SuperPoint,
        extract: ExtractOptions {
            max_keypoints: Some(256),
            resize: Some(320),
            detection_threshold: None,
        },
        ..PipelineConfig::default()
    };
    let pipeline = Pipeline::from_files(
        &common::gpu(),
        weights.join("superpoint.safetensors"),
        weights.join("superpoint_lightglue.safetensors"),
        config,
    )
    .unwrap();
    let f: Vec<_> = [&a, &b]
        .map(|p| pipeline.load_and_extract(p).unwrap().1)
        .into_iter()
        .collect();
    assert_eq!(
        (f[0].len(), f[1].len()),
        (256, 256),
        "both images keep 256 keypoints"
    );
    assert_eq!(f[0].descriptor_dim, 256);
    let want: Vec<[u64; 2]> = pipeline
        .match_features(&f[0], &f[1])
        .unwrap()
        .matches
        .iter()
        .map(|m| [u64::from(m[0]), u64::from(m[1])])
        .collect();
    assert!(
        !want.is_empty(),
        "seeded SuperPoint + LightGlue match something"
    );
    assert_eq!(got, want);
}
