//! `capi/install.sh PREFIX` puts the library where native builds find it: the examples
//! (examples/c, examples/cpp) build with plain `cc`/`c++` through pkg-config (shared and
//! static) and with CMake's `find_package(lightglue)`, and on the bundled pair they give the
//! `lightglue match` command's matches exactly (the same pairs, the same stop layer): the
//! C example at the command's defaults, the others at 256 keypoints and 320 px.

#[path = "../../tests/common/mod.rs"]
mod common;
mod native;

use std::path::Path;
use std::process::Command;

use lightglue_wgpu::io::image::{self as image_io, LoadOptions};
use lightglue_wgpu::pipeline::{Pipeline, PipelineConfig};
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::ExtractOptions;

const IMAGES: [&str; 2] = ["assets/DSC_0410.JPG", "assets/DSC_0411.JPG"];

/// What `lightglue match IMAGES --max-keypoints K --resize R` computes (cli/src/match_pair.rs:
/// the same pipeline, images read the same way): its pairs and stop layer.
fn command_matches(max_keypoints: usize, resize: u32) -> (Vec<[u32; 2]>, usize) {
    let config = PipelineConfig {
        extract: ExtractOptions {
            max_keypoints: Some(max_keypoints),
            resize: Some(resize),
            detection_threshold: None,
        },
        ..PipelineConfig::default()
    };
    let pipeline = Pipeline::from_files(
        &common::gpu(),
        common::weights_path(Pretrained::DiskDepth),
        common::weights_path(Pretrained::DiskLightGlue),
        config,
    )
    .unwrap();
    let f: Vec<_> = IMAGES
        .iter()
        .map(|p| {
            let img = image_io::load(common::path(p), &LoadOptions::default()).unwrap();
            pipeline.extract(&img.rgb).unwrap()
        })
        .collect();
    let m = pipeline.match_features(&f[0], &f[1]).unwrap();
    (m.matches, m.stop_layer)
}

/// A tool the build needs, or a failure naming its Debian package.
fn tool(name: &str, package: &str) {
    let found = Command::new(name).arg("--version").output().is_ok();
    assert!(found, "`{name}` is needed: apt-get install {package}");
}

/// Runs an example on the bundled pair with `args` (extractor, keypoints, size): its pairs
/// and stop layer.
fn run_example(exe: &Path, args: &[&str]) -> (Vec<[u32; 2]>, usize) {
    let t = std::time::Instant::now();
    let out = native::run(Command::new(exe).args(IMAGES.map(common::path)).args(args));
    let text = native::stdout(&out);
    eprintln!(
        "{} {args:?}: {} ({:.1} s)",
        exe.display(),
        text.lines().next().unwrap_or(""),
        t.elapsed().as_secs_f64()
    );
    native::parse_example(&text)
}

#[test]
fn installed_examples_build_with_pkg_config_and_cmake_and_give_the_commands_matches() {
    tool("pkg-config", "pkg-config");
    tool("cmake", "cmake");
    let dir = native::scratch("install");
    let prefix = dir.join("prefix");
    let lib = native::lib_dir();
    native::run(
        Command::new("bash")
            .arg(native::capi_dir().join("install.sh"))
            .arg(&prefix)
            .arg("--lib-dir")
            .arg(&lib),
    );

    // Plain cc / c++ through pkg-config, as the README says.
    let pkg = |module: &str| -> Vec<String> {
        let out = native::run(
            Command::new("pkg-config")
                .args(["--cflags", "--libs", module])
                .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig")),
        );
        native::stdout(&out)
            .split_whitespace()
            .map(String::from)
            .collect()
    };
    let rpath = format!("-Wl,-rpath,{}", prefix.join("lib").display());
    let examples = native::root().join("examples");
    let build = |compiler: &str, std: &str, src: &str, exe: &Path, module: &str| {
        native::run(
            Command::new(compiler)
                .args([std, "-Wall", "-Wextra", "-Werror", "-O2"])
                .arg(examples.join(src))
                .arg("-o")
                .arg(exe)
                .args(pkg(module))
                .arg(&rpath),
        );
    };
    let c = dir.join("match_pair_c");
    let cpp = dir.join("match_pair_cpp");
    let c_static = dir.join("match_pair_c_static");
    build("cc", "-std=c11", "c/match_pair.c", &c, "lightglue");
    build("c++", "-std=c++17", "cpp/match_pair.cpp", &cpp, "lightglue");
    build(
        "cc",
        "-std=c11",
        "c/match_pair.c",
        &c_static,
        "lightglue-static",
    );
    let ldd = native::run(Command::new("ldd").arg(&c_static));
    assert!(
        !native::stdout(&ldd).contains("liblightglue"),
        "the static build needs no liblightglue.so"
    );

    // CMake: find_package(lightglue) from the prefix.
    for lang in ["c", "cpp"] {
        let b = dir.join(format!("cmake-{lang}"));
        native::run(
            Command::new("cmake")
                .arg("-S")
                .arg(examples.join(lang))
                .arg("-B")
                .arg(&b)
                .arg(format!("-DCMAKE_PREFIX_PATH={}", prefix.display()))
                .arg("-DCMAKE_BUILD_TYPE=Release"),
        );
        native::run(Command::new("cmake").arg("--build").arg(&b));
    }
    let cmake_cpp = dir.join("cmake-cpp/match_pair");
    assert!(
        dir.join("cmake-c/match_pair").is_file() && dir.join("cmake-c/match_pair_static").is_file()
    );

    // The one full-size check: the command's defaults (2048 keypoints, 1024 px).
    let want = command_matches(2048, 1024);
    eprintln!("command: {} matches, stop layer {}", want.0.len(), want.1);
    assert_eq!(
        run_example(&c, &[]),
        want,
        "C example (pkg-config) vs the command"
    );

    let small = command_matches(256, 320);
    eprintln!(
        "command at 256 keypoints, 320 px: {} matches, stop layer {}",
        small.0.len(),
        small.1
    );
    assert!(small.0.len() > 50, "a real pair matches");
    // (The pkg-config C++ build and CMake's C builds run the same code: built is enough.)
    assert!(cpp.is_file());
    for exe in [&cmake_cpp, &c_static] {
        assert_eq!(
            run_example(exe, &["disk", "256", "320"]),
            small,
            "{} vs the command",
            exe.display()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
