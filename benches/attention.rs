//! Self-attention with one or several queries per invocation, side by side on this adapter:
//! median time of one `[n, 256]` self-attention (4 heads) at 1024, 2048 and 4096 points.
//!
//! ```sh
//! cargo bench --bench attention        # LGW_BENCH_REPS=3 by default
//! ```
//! Several queries per invocation reuse each key and value load (the pattern lavapipe likes),
//! but on drivers with a loop budget they run out of it early (`tests/lavapipe.rs`).

use std::time::{Duration, Instant};

use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::matcher::kernels::per_point::self_attention::SelfAttention;
use lightglue_wgpu::GpuContext;

fn main() {
    let reps: usize = std::env::var("LGW_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let gpu = GpuContext::new().expect("no adapter: apt-get install mesa-vulkan-drivers");
    println!(
        "adapter: {} ({:?}), driver {}; loop budget {:?}",
        gpu.adapter().name,
        gpu.adapter().backend,
        gpu.adapter().driver,
        gpu.loop_budget().unwrap()
    );
    let tiles = [(1u32, 8u32), (4, 8), (8, 8)];
    println!(
        "{:>6} {}",
        "points",
        tiles
            .map(|t| format!("{:>12}", format!("TQ={} ms", t.0)))
            .join("")
    );
    for n in [1024u32, 2048, 4096] {
        let len = n as usize * 256;
        let data: Vec<f32> = (0..len)
            .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
            .collect();
        let q = gpu.upload("q", &data).unwrap();
        let k = gpu.upload("k", &data).unwrap();
        let v = gpu.upload("v", &data).unwrap();
        let out = gpu.storage("out", len as u64 * 4).unwrap();
        let mut row = format!("{n:>6}");
        for (tq, tk) in tiles {
            let sa = SelfAttention::with_tiles(&gpu, tq, tk).unwrap();
            let mut binds = RecorderState::default();
            let mut run = || {
                let t = Instant::now();
                let mut rec = Recorder::new(&gpu, &mut binds, "attention");
                sa.record(&mut rec, &q, &k, &v, &out, n);
                rec.submit().unwrap();
                gpu.read::<f32>(&out, 0, 1).unwrap();
                t.elapsed()
            };
            run(); // compile and warm up
            let mut times: Vec<Duration> = (0..reps).map(|_| run()).collect();
            times.sort();
            row += &format!("{:>12.1}", times[reps / 2].as_secs_f64() * 1e3);
        }
        println!("{row}");
    }
}
