//! Pipelines are compiled when a matcher or extractor is built, each one timed, with
//! progress told to a hook; wgpu's pipeline cache file is written and read back.

mod common;

use std::sync::{Arc, Mutex};

use lightglue_wgpu::gpu::{ContextOptions, PrepareProgress};
use lightglue_wgpu::{GpuContext, Matcher, MatcherConfig};

fn context(pipeline_cache_dir: std::path::PathBuf) -> GpuContext {
    let _ = common::gpu(); // panics, naming lavapipe, when wgpu finds none
    pollster::block_on(GpuContext::new_async(ContextOptions {
        pipeline_cache_dir: Some(pipeline_cache_dir),
        ..Default::default()
    }))
    .expect("a second device on the test adapter")
}

#[test]
fn a_built_matcher_has_compiled_every_pipeline_and_said_so() {
    let gpu = context(common::scratch("prepare", "none"));
    // (done, total, next) as the hook heard them.
    type Heard = Vec<(usize, usize, Option<String>)>;
    let told: Arc<Mutex<Heard>> = Default::default();
    let sink = told.clone();
    gpu.set_prepare_hook(Some(Arc::new(move |p: &PrepareProgress| {
        sink.lock()
            .unwrap()
            .push((p.done, p.total, p.next.map(str::to_string)));
    })));
    let weights = common::disk_lightglue();
    let _matcher = Matcher::new(&gpu, &weights, MatcherConfig::default()).unwrap();

    let timings = gpu.pipelines().timings();
    assert_eq!(timings.len(), gpu.pipelines().len());
    assert!(
        timings.iter().all(|t| t.first_dispatch.is_some()),
        "not dispatched while building: {:?}",
        timings
            .iter()
            .filter(|t| t.first_dispatch.is_none())
            .collect::<Vec<_>>()
    );
    let told = told.lock().unwrap().clone();
    let n = timings.len();
    assert_eq!(told.len(), n + 1, "once per pipeline and once at the end");
    for (i, (done, total, next)) in told.iter().enumerate() {
        assert_eq!((*done, *total), (i, n));
        assert_eq!(next.as_deref(), timings.get(i).map(|t| t.name.as_str()));
    }

    // A second matcher on the same device compiles nothing and tells nothing.
    let before = told.len();
    let _again = Matcher::new(&gpu, &weights, MatcherConfig::default()).unwrap();
    assert_eq!(gpu.pipelines().timings().len(), n);
    assert_eq!(before, n + 1);
}

#[test]
fn the_pipeline_cache_file_is_written_and_read_back() {
    let dir = common::scratch("prepare", "pipelines");
    let _ = std::fs::remove_dir_all(&dir);
    let gpu = context(dir.clone());
    let Some(file) = gpu.pipelines().file() else {
        assert!(
            !gpu.features().contains(wgpu::Features::PIPELINE_CACHE),
            "the device has PIPELINE_CACHE but no cache file is used"
        );
        return;
    };
    assert!(file.starts_with(&dir), "{file:?} is not in {dir:?}");
    let weights = common::disk_lightglue();
    let _matcher = Matcher::new(&gpu, &weights, MatcherConfig::default()).unwrap();
    let written = std::fs::read(&file).expect("the cache file after the first build");
    assert!(!written.is_empty());

    // A second process (here: device) starts from the file; a damaged file is replaced.
    let again = context(dir.clone());
    assert_eq!(again.pipelines().file(), Some(file.clone()));
    let _m = Matcher::new(&again, &weights, MatcherConfig::default()).unwrap();
    std::fs::write(&file, b"not a pipeline cache").unwrap();
    let damaged = context(dir);
    let _m = Matcher::new(&damaged, &weights, MatcherConfig::default()).unwrap();
    assert_ne!(std::fs::read(&file).unwrap(), b"not a pipeline cache");
}
