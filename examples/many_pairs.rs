//! Many pairs through one `Pipeline`: each image extracted once, kept in a `FeatureStore`,
//! and matched with the next images of the folder.
//!
//! ```sh
//! cargo run --release --example many_pairs -- assets 2
//! ```
//!
//! `lightglue pairs` is this job at scale: pairs files, COLMAP and hloc outputs, resuming,
//! shards and several pairs in flight.

use std::path::PathBuf;

use lightglue_wgpu::pipeline::{FeatureStore, Pipeline, PipelineConfig};
use lightglue_wgpu::GpuContext;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or("usage: many_pairs DIR [K]")?);
    let k: usize = args.next().map_or(Ok(1), |k| k.parse())?;

    let mut names: Vec<String> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| {
            let n = n.to_ascii_lowercase();
            n.ends_with(".jpg") || n.ends_with(".jpeg") || n.ends_with(".png")
        })
        .collect();
    names.sort();

    let gpu = GpuContext::new()?;
    let pipeline = Pipeline::pretrained(&gpu, PipelineConfig::default())?;
    // In memory here; `FeatureStore::with_dir` keeps them on disk across runs.
    let store = FeatureStore::in_memory();
    let features = |name: &str| {
        store.get_or_insert_with(name, || Ok(pipeline.load_and_extract(&dir.join(name))?.1))
    };
    for (i, a) in names.iter().enumerate() {
        for b in names.iter().skip(i + 1).take(k) {
            let (fa, fb) = (features(a)?, features(b)?);
            let m = pipeline.match_features(&fa, &fb)?;
            println!("{a} {b}: {} matches", m.matches.len());
        }
    }
    Ok(())
}
