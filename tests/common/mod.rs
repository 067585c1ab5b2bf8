//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{GpuContext, TensorFile, Weights};

// Also included by tests/web.rs, benches/fixtures.rs and web/src/lib.rs (`#[path]`).
mod pair;
#[allow(unused_imports)]
pub use pair::Pair;

/// The test GPU. Fails (never skips) when wgpu finds none: the tests are meant to run on
/// lavapipe on machines without a GPU.
pub fn gpu() -> GpuContext {
    static GPU: OnceLock<GpuContext> = OnceLock::new();
    GPU.get_or_init(|| match GpuContext::new() {
        Ok(g) => {
            eprintln!(
                "adapter: {} ({:?}, {:?}), driver: {}",
                g.adapter().name,
                g.adapter().backend,
                g.adapter().device_type,
                g.adapter().driver
            );
            g
        }
        Err(e) => panic!(
            "GPU tests need a wgpu adapter: {e}\n\
             Install Mesa's software Vulkan driver (lavapipe): apt-get install mesa-vulkan-drivers"
        ),
    })
    .clone()
}

/// Path under the repository root, the library's folder: `CARGO_MANIFEST_DIR` as cargo sets
/// it when it runs the tests (or a test binary run elsewhere, as tools/gpu_run.sh does), else
/// where they were built; from a member crate's folder (cli/, capi/), its parent.
pub fn path(rel: &str) -> PathBuf {
    let dir = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    let root = dir
        .ancestors()
        .find(|d| d.join("tests/fixtures").is_dir())
        .unwrap_or(&dir)
        .to_path_buf();
    root.join(rel)
}

/// The cached file of released weights. Fails, never skips, when the cache is empty: the
/// message names `tools/fetch_weights.sh` and the download.
pub fn weights_path(p: Pretrained) -> PathBuf {
    p.path()
        .unwrap_or_else(|e| panic!("the tests need the released weights: {e}"))
}

/// The DISK LightGlue weights.
pub fn disk_lightglue() -> Weights {
    Weights::from_file(weights_path(Pretrained::DiskLightGlue)).unwrap()
}

/// The ALIKED LightGlue weights.
pub fn aliked_lightglue() -> Weights {
    Weights::from_file(weights_path(Pretrained::AlikedLightGlue)).unwrap()
}

/// A committed fixture, `tests/fixtures/<name>.safetensors`.
pub fn fixture(name: &str) -> TensorFile {
    let p = path(&format!("tests/fixtures/{name}.safetensors"));
    TensorFile::open(&p)
        .unwrap_or_else(|e| panic!("fixture {name}: {e} (regenerate with tools/reference.py)"))
}

/// Deterministic pseudo-random values in [-1, 1).
pub fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Largest |a - b| and its index.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> (f32, usize) {
    assert_eq!(a.len(), b.len(), "lengths differ");
    let mut worst = (0f32, 0usize);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let d = (x - y).abs();
        if d > worst.0 || d.is_nan() {
            worst = (d, i);
        }
    }
    worst
}

/// The `lightglue` command that cargo built for this test (the command crate's own
/// integration tests, `cli/tests`).
pub fn lightglue() -> PathBuf {
    option_env!("CARGO_BIN_EXE_lightglue")
        .map(PathBuf::from)
        .expect("only the command crate's tests (cli/tests) run the command")
}

/// A fresh directory for one test, `lightglue-{suite}-{name}-{pid}` under the temp dir.
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lightglue-{suite}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}
