//! DISK on the GPU: kernels against their CPU references, the extractor against kornia.

mod common;

use std::time::Instant;

use common::{gpu, max_abs_diff, random};
use lightglue_wgpu::cpu;
use lightglue_wgpu::disk::act::{Act, Geometry};
use lightglue_wgpu::disk::conv::{Conv, ConvWeights, Tile};
use lightglue_wgpu::gpu::{BindCache, Recorder};
use lightglue_wgpu::Tensor;

fn conv_case(tile: Tile, cin: usize, cout: usize, w: u32, h: u32, split: usize) {
    let g = gpu();
    let (wu, hu) = (w as usize, h as usize);
    let x = random(cin * hu * wu, 11);
    let wt = random(cout * cin * 25, 12);
    let b = random(cout, 13);
    let weights = ConvWeights::new(&g, "t", &Tensor::new(vec![cout, cin, 5, 5], wt.clone()), &Tensor::new(vec![cout], b.clone())).unwrap();
    let geom = Geometry::new(w, h);
    // Inputs as a concatenation of two activations when split > 0.
    let parts: Vec<(usize, usize)> = if split > 0 { vec![(0, split), (split, cin)] } else { vec![(0, cin)] };
    let acts: Vec<Act> = parts
        .iter()
        .map(|&(a, e)| {
            let act = Act::new(&g, "x", geom, (e - a) as u32).unwrap();
            act.upload(&g, &x[a * hu * wu..e * hu * wu]);
            act
        })
        .collect();
    let out = Act::new(&g, "y", geom, cout as u32).unwrap();
    let conv = Conv::new(&g, tile).unwrap();
    let mut cache = BindCache::default();
    let mut rec = Recorder::new(&g, &mut cache, "conv test");
    let inputs: Vec<&Act> = acts.iter().collect();
    conv.record(&mut rec, &weights, &inputs, &out, 0, cout as u32);
    rec.submit();
    let got = out.download(&g).unwrap();
    let want = cpu::disk::conv2d_same(&x, cin, hu, wu, &wt, &b, 5);
    let (e, at) = max_abs_diff(&got, &want);
    assert!(e < 1e-4 * (cin as f32).sqrt() * 5.0, "{tile:?} {cin}->{cout} {w}x{h}: {e} at {at}");
    // The border must stay zero.
    let padded = out.download_padded(&g).unwrap();
    let interior: f32 = got.iter().map(|v| v.abs()).sum();
    let total: f32 = padded.iter().map(|v| v.abs()).sum();
    assert!((total - interior).abs() <= 1e-3 * interior, "border written");
}

#[test]
fn conv_matches_reference() {
    let t = Tile { channels: 8, rows: 4, cols: 8 };
    conv_case(t, 3, 16, 13, 9, 0);
    conv_case(t, 20, 12, 21, 11, 16);
    conv_case(t, 5, 129, 16, 16, 0);
}

/// Timing of convolution tiles on a 96→64 layer at 512×352 (up-path level 1/2 of a 1024
/// image): `cargo test --release --test disk conv_tiles -- --ignored --nocapture`.
#[test]
#[ignore]
fn conv_tiles() {
    let g = gpu();
    let (cin, cout, w, h) = (96usize, 64usize, 512u32, 352u32);
    let geom = Geometry::new(w, h);
    let weights = ConvWeights::new(&g, "t", &Tensor::new(vec![cout, cin, 5, 5], random(cout * cin * 25, 1)), &Tensor::new(vec![cout], random(cout, 2))).unwrap();
    let x = Act::new(&g, "x", geom, cin as u32).unwrap();
    x.upload(&g, &random(cin * (w * h) as usize, 3));
    let y = Act::new(&g, "y", geom, cout as u32).unwrap();
    let flops = 2.0 * 25.0 * (cin * cout) as f64 * (w * h) as f64;
    let tiles: Vec<Tile> = std::env::var("DISK_TILES")
        .unwrap_or_else(|_| "8x4x8,4x4x16,8x2x8,16x2x8,4x8x8,8x8x8".into())
        .split(',')
        .map(|s| {
            let v: Vec<u32> = s.split('x').map(|n| n.parse().unwrap()).collect();
            Tile { channels: v[0], rows: v[1], cols: v[2] }
        })
        .collect();
    for tile in tiles {
        let conv = Conv::new(&g, tile).unwrap();
        let mut cache = BindCache::default();
        let mut times = Vec::new();
        for _ in 0..3 {
            let t0 = Instant::now();
            let mut rec = Recorder::new(&g, &mut cache, "bench");
            conv.record(&mut rec, &weights, &[&x], &y, 0, cout as u32);
            rec.submit();
            let _ = g.read::<f32>(&y.chunks[0].buffer, 0, 1).unwrap();
            times.push(t0.elapsed().as_secs_f64());
        }
        let best = times[1..].iter().cloned().fold(f64::MAX, f64::min);
        eprintln!("{tile:?}: first {:.2} s, best {:.3} s, {:.2} GFLOP/s", times[0], best, flops / best / 1e9);
    }
}
