//! The C ABI from C (tests/c/api_test.c, built with AddressSanitizer): the committed
//! fixtures' features give the official matches, stop layer and pruning; bad inputs get
//! their statuses; 4 threads matching on one matcher get what each gets alone; and ASan
//! reports no leak and no invalid access.

#[path = "../../tests/common/mod.rs"]
mod common;
mod native;

use std::collections::HashMap;
use std::process::Command;

/// Small fixtures: one without pruning (stop layer 2), one with (stop layer 7, 27 points
/// pruned).
const FIXTURES: [&str; 2] = ["disk_synth_tiny_32", "disk_synth_hard_256"];

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// What api_test wrote for one pair.
struct Result {
    stop: i32,
    rows: HashMap<String, Vec<i64>>,
    pairs: Vec<(u32, u32, f32)>,
}

fn parse(text: &str) -> Result {
    let mut r = Result {
        stop: -1,
        rows: HashMap::new(),
        pairs: Vec::new(),
    };
    for line in text.lines() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("stop") => r.stop = w.next().unwrap().parse().unwrap(),
            Some("pair") => {
                let v: Vec<&str> = w.collect();
                r.pairs.push((
                    v[0].parse().unwrap(),
                    v[1].parse().unwrap(),
                    v[2].parse().unwrap(),
                ));
            }
            Some(key) => {
                r.rows
                    .insert(key.to_string(), w.map(|s| s.parse().unwrap()).collect());
            }
            None => {}
        }
    }
    r
}

#[test]
fn c_program_matches_fixtures_refuses_bad_input_and_runs_clean_under_asan() {
    let dir = native::scratch("api");
    for name in FIXTURES {
        let f = common::fixture(name);
        for key in ["kpts0", "desc0", "kpts1", "desc1"] {
            std::fs::write(
                dir.join(format!("{name}.{key}")),
                f32_bytes(&f.f32(key).unwrap().data),
            )
            .unwrap();
        }
        let size = [f.f32("size0").unwrap().data, f.f32("size1").unwrap().data].concat();
        std::fs::write(dir.join(format!("{name}.size")), f32_bytes(&size)).unwrap();
    }
    let exe = dir.join("api_test");
    let src = native::capi_dir().join("tests/c/api_test.c");
    native::compile(
        "cc",
        &[&src],
        &exe,
        &[
            "-fsanitize=address",
            "-fno-omit-frame-pointer",
            "-pthread",
            "-lm",
        ],
    );
    let t = std::time::Instant::now();
    let out = Command::new(&exe)
        .arg(&dir)
        .args(FIXTURES)
        // Any report fails the run: leaks at exit (LeakSanitizer), invalid accesses.
        .env("ASAN_OPTIONS", "detect_leaks=1:halt_on_error=1:exitcode=23")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!(
        "{stdout}\n{stderr}\napi_test: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    assert!(
        !stderr.contains("Sanitizer"),
        "AddressSanitizer reported:\n{stderr}"
    );
    assert!(
        out.status.success(),
        "api_test failed ({}):\n{stderr}",
        out.status
    );
    assert!(stdout.contains("ok: 4 threads"), "{stdout}");

    for name in FIXTURES {
        let f = common::fixture(name);
        let r = parse(&std::fs::read_to_string(dir.join(format!("{name}.out"))).unwrap());
        let ints =
            |k: &str| -> Vec<i64> { f.i32(k).unwrap().1.iter().map(|&v| v as i64).collect() };
        assert_eq!(
            r.stop,
            ints("adaptive.stop")[0] as i32,
            "{name}: stop layer"
        );
        assert_eq!(r.rows["p0"], ints("adaptive.prune0"), "{name}: prune0");
        assert_eq!(r.rows["p1"], ints("adaptive.prune1"), "{name}: prune1");
        // As tests/matcher.rs: a point may differ only at a score within 1e-4 of the
        // threshold (a tie), and scores agree to 1e-3.
        for (side, key) in [("0", "m0"), ("1", "m1")] {
            let want = ints(&format!("adaptive.matches{side}"));
            let s = f.f32(&format!("adaptive.mscores{side}")).unwrap().data;
            let got = &r.rows[key];
            assert_eq!(got.len(), want.len(), "{name}: matches{side}");
            for k in 0..want.len() {
                assert!(
                    got[k] == want[k] || (s[k] - 0.1).abs() < 1e-4,
                    "{name}: image {side} point {k}: ours {}, official {} (score {})",
                    got[k],
                    want[k],
                    s[k]
                );
            }
        }
        let s0 = f.f32("adaptive.mscores0").unwrap().data;
        for &(i, j, score) in &r.pairs {
            assert_eq!(r.rows["m0"][i as usize], j as i64, "{name}: pair {i} {j}");
            assert!(
                (score - s0[i as usize]).abs() < 1e-3,
                "{name}: pair {i} {j}: score {score}, official {}",
                s0[i as usize]
            );
        }
        eprintln!(
            "{name}: {} matches, stop layer {}: official",
            r.pairs.len(),
            r.stop
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
