//! Matching on a `wgpu::Device` the application already has (its renderer's, say): the
//! library records its work on that device and queue and creates no other.
//!
//! ```sh
//! cargo run --release --example own_device -- assets/DSC_0410.JPG assets/DSC_0411.JPG
//! ```

use lightglue_wgpu::io::image::{self as image_io, LoadOptions};
use lightglue_wgpu::pipeline::{Pipeline, PipelineConfig};
use lightglue_wgpu::GpuContext;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    let [a, b] = paths.as_slice() else {
        return Err("usage: own_device IMAGE0 IMAGE1".into());
    };

    // The application's own set-up.
    let instance = wgpu::Instance::default();
    let adapter = pollster::block_on(instance.request_adapter(&Default::default()))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("the application's device"),
        // The matcher sizes its work to the limits it finds; the adapter's own are the most.
        required_limits: adapter.limits(),
        ..Default::default()
    }))?;

    // The adapter's description lets the library choose kernels suited to it.
    let gpu = GpuContext::from_device(device, queue, Some(&adapter.get_info()));
    let pipeline = Pipeline::pretrained(&gpu, PipelineConfig::default())?;
    let load = LoadOptions::default();
    let fa = pipeline.extract(&image_io::load(a, &load)?.rgb)?;
    let fb = pipeline.extract(&image_io::load(b, &load)?.rgb)?;
    let m = pipeline.match_features(&fa, &fb)?;
    println!(
        "{} matches ({} / {} keypoints) on {}",
        m.matches.len(),
        fa.len(),
        fb.len(),
        adapter.get_info().name
    );
    Ok(())
}
