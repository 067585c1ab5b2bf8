//! Building and running C and C++ programs against the library cargo built for these tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The folder of the library's own files: capi/.
pub fn capi_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The repository's root.
pub fn root() -> PathBuf {
    capi_dir().parent().unwrap().to_path_buf()
}

/// The folder holding the liblightglue.so and liblightglue.a cargo built with this test:
/// target/release/deps, beside the test. `cargo test` leaves them there; only a build of
/// lightglue-c itself copies them up to target/release, where an older build's copies may
/// lie, so deps comes first.
pub fn lib_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let deps = exe.parent().unwrap();
    let found = [deps, deps.parent().unwrap()]
        .into_iter()
        .find(|d| d.join("liblightglue.so").is_file())
        .unwrap_or_else(|| panic!("no liblightglue.so beside {}", deps.display()))
        .to_path_buf();
    found
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lightglue-capi-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd`, panicking with its output unless it succeeds.
pub fn run(cmd: &mut Command) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Compiles `sources` into `exe` with `compiler` (`cc` or `c++`, warnings as errors)
/// against include/ and the shared library of [`lib_dir`] (found at run time through an
/// rpath), with `extra` flags.
pub fn compile(compiler: &str, sources: &[&Path], exe: &Path, extra: &[&str]) {
    let lib = lib_dir();
    let mut cmd = Command::new(compiler);
    let std = if compiler == "c++" {
        "-std=c++17"
    } else {
        "-std=c11"
    };
    cmd.args([std, "-Wall", "-Wextra", "-Werror", "-O1", "-g"])
        .arg("-I")
        .arg(capi_dir().join("include"))
        .args(sources)
        .args(extra)
        .arg("-o")
        .arg(exe)
        .arg(format!("-L{}", lib.display()))
        .arg("-llightglue")
        .arg(format!("-Wl,-rpath,{}", lib.display()));
    run(&mut cmd);
}

/// A finished program's standard output.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The example's output, `N matches ..., stop layer S/9 ...` then `i0 i1 score` per match:
/// (pairs, stop layer).
pub fn parse_example(text: &str) -> (Vec<[u32; 2]>, usize) {
    let mut lines = text.lines();
    let head = lines.next().expect("a summary line");
    let stop = head
        .split("stop layer ")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no stop layer in {head:?}"));
    let pairs: Vec<[u32; 2]> = lines
        .map(|l| {
            let v: Vec<u32> = l
                .split_whitespace()
                .take(2)
                .map(|s| s.parse().unwrap())
                .collect();
            [v[0], v[1]]
        })
        .collect();
    let n: usize = head.split_whitespace().next().unwrap().parse().unwrap();
    assert_eq!(n, pairs.len(), "{head}");
    (pairs, stop)
}
