//! `examples/track`: headless, its PNGs show the tracks where the read-back API's matches
//! are (DISK and ALIKED); in a window under Xvfb it opens, presents frames and exits 0.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The example's binary: built beside the tests by `cargo test`, else built now.
fn example() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let bin = dir.join("examples").join("track");
    if !bin.exists() {
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--example", "track"])
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        if !cfg!(debug_assertions) {
            cmd.arg("--release");
        }
        assert!(cmd.status().unwrap().success(), "building examples/track");
    }
    bin
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{cmd:?}: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

const HEAD: [u8; 3] = [255, 0, 255];
const NEW: [u8; 3] = [0, 255, 0];

/// Frame t's picture against the read-back matches from frame t − 1: a square on every
/// match's newer keypoint, the newest track's colour along its segment, and every square
/// pixel near some match.
fn check_frame(dir: &Path, t: usize) -> usize {
    let png = image::open(dir.join(format!("frame_{t:04}.png")))
        .unwrap()
        .to_rgb8();
    let json = std::fs::read_to_string(dir.join(format!("matches_{t:04}.json"))).unwrap();
    let matches: Vec<[f32; 4]> = serde_json::from_str(&json).unwrap();
    assert!(matches.len() >= 20, "frame {t}: {} matches", matches.len());
    let at = |x: f32, y: f32| {
        let (x, y) = (x.round() as u32, y.round() as u32);
        png.get_pixel(x.min(png.width() - 1), y.min(png.height() - 1))
            .0
    };
    let mut segments = 0;
    for m in &matches {
        assert_eq!(
            at(m[2], m[3]),
            HEAD,
            "frame {t}: no square on the match {m:?}"
        );
        let mid = at((m[0] + m[2]) / 2.0, (m[1] + m[3]) / 2.0);
        segments += (mid == NEW || mid == HEAD) as usize;
    }
    assert!(
        segments * 10 >= matches.len() * 9,
        "frame {t}: {segments} of {} segments drawn at their midpoint",
        matches.len()
    );
    for (x, y, p) in png.enumerate_pixels() {
        if p.0 == HEAD {
            let near = matches
                .iter()
                .any(|m| (m[2] - x as f32).abs() <= 3.0 && (m[3] - y as f32).abs() <= 3.0);
            assert!(
                near,
                "frame {t}: a square at ({x}, {y}) with no match there"
            );
        }
    }
    matches.len()
}

fn headless(extractor: &str, frames: usize) {
    let dir = std::env::temp_dir().join(format!(
        "lightglue-track-{extractor}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let out = run(Command::new(example()).args([
        "--headless",
        &frames.to_string(),
        "--extractor",
        extractor,
        "--size",
        "320x240",
        "--max-keypoints",
        "128",
        "--keyframe",
        "2",
        "--dump-matches",
        "--out",
        dir.to_str().unwrap(),
    ]));
    assert!(out.contains(&format!("wrote {frames} frames")), "{out}");
    for t in 1..frames {
        let n = check_frame(&dir, t);
        eprintln!("{extractor} frame {t}: {n} matches drawn where they are");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn headless_disk_frames_show_the_matches() {
    headless("disk", 4);
}

#[test]
fn headless_aliked_frames_show_the_matches() {
    headless("aliked-n16", 3);
}

/// A window with a surface on the matcher's device, under a virtual X server.
#[test]
fn a_window_under_xvfb_presents_frames() {
    let found = Command::new("sh")
        .args(["-c", "command -v xvfb-run"])
        .output()
        .unwrap();
    assert!(
        found.status.success(),
        "this test needs a virtual X server: apt-get install xvfb xauth"
    );
    let out = run(Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 640x480x24"])
        .arg(example())
        .args([
            "--size",
            "320x240",
            "--max-keypoints",
            "128",
            "--exit-after",
            "3",
        ]));
    assert!(out.contains("presented 3 frames"), "{out}");
    assert_eq!(out.matches("stop layer").count(), 3, "{out}");
}
