//! The linear kernel against its CPU reference and against the official `input_proj`.

mod common;

use common::{fixture, gpu, max_abs_diff, random};
use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::matcher::kernels::linear::{Linear, LinearKernel};
use lightglue_wgpu::matcher::kernels::MatView;
use lightglue_wgpu::{cpu, Tensor};

fn run_linear(rows: usize, inp: usize, out: usize, accumulate: bool, window: bool) {
    let g = gpu();
    let x = random(rows * inp, 1);
    let w = random(out * inp, 2);
    let b = random(out, 3);
    let lin = Linear::new(
        &g,
        "t",
        &Tensor::new(vec![out, inp], w.clone()),
        Some(&Tensor::new(vec![out], b.clone())),
        1.0,
    )
    .unwrap();
    let kernel = LinearKernel::new(&g).unwrap();
    // Optionally read from / write to a column window of wider buffers.
    let (xs, xo) = if window { (inp + 8, 4) } else { (inp, 0) };
    let (ys, yo) = if window { (out + 3, 3) } else { (out, 0) };
    let mut xbuf = vec![9.0f32; rows * xs];
    for r in 0..rows {
        xbuf[r * xs + xo..r * xs + xo + inp].copy_from_slice(&x[r * inp..(r + 1) * inp]);
    }
    let y0 = random(rows * ys, 4);
    let xg = g.upload("x", &xbuf).unwrap();
    let yg = g.upload("y", &y0).unwrap();
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(&g, &mut cache, "linear test");
    lin.record(
        &kernel,
        &mut rec,
        MatView::window(&xg, xs as u32, xo as u32, inp as u32),
        MatView::window(&yg, ys as u32, yo as u32, out as u32),
        rows as u32,
        accumulate,
    );
    rec.submit().unwrap();
    let y: Vec<f32> = g.read(&yg, 0, rows * ys).unwrap();
    let want = cpu::linear::linear(&x, &w, Some(&b), inp, out);
    for r in 0..rows {
        for c in 0..ys {
            let got = y[r * ys + c];
            if c >= yo && c < yo + out {
                let mut e = want[r * out + c - yo];
                if accumulate {
                    e += y0[r * ys + c];
                }
                assert!(
                    (got - e).abs() <= 1e-4 * (1.0 + e.abs()),
                    "[{r},{c}] {got} vs {e}"
                );
            } else {
                assert_eq!(got, y0[r * ys + c], "outside the window at [{r},{c}]");
            }
        }
    }
}

#[test]
fn linear_matches_reference_on_odd_shapes() {
    run_linear(1, 4, 1, false, false);
    run_linear(37, 128, 256, false, false);
    run_linear(65, 256, 1, false, false);
    run_linear(130, 512, 257, true, false);
    run_linear(19, 256, 70, true, true);
}

#[test]
fn input_proj_matches_official() {
    let g = gpu();
    let weights = common::disk_lightglue();
    let (w, b) = weights
        .input_proj
        .as_ref()
        .expect("DISK LightGlue has input_proj");
    let lin = Linear::new(&g, "input_proj", w, Some(b), 1.0).unwrap();
    let kernel = LinearKernel::new(&g).unwrap();
    let f = fixture("disk_synth_easy_256");
    let desc = f.f32("desc0").unwrap();
    let want = f.f32("full.input0").unwrap();
    let rows = desc.shape[0];
    let xg = g.upload("desc", &desc.data).unwrap();
    let yg = g.storage("proj", (rows * 256 * 4) as u64).unwrap();
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(&g, &mut cache, "input_proj");
    lin.record(
        &kernel,
        &mut rec,
        MatView::full(&xg, 128),
        MatView::full(&yg, 256),
        rows as u32,
        false,
    );
    rec.submit().unwrap();
    let got: Vec<f32> = g.read(&yg, 0, rows * 256).unwrap();
    // The fixture keeps the projection of its first points (tools/slim.py).
    let (err, at) = max_abs_diff(&got[..want.data.len()], &want.data);
    // f32 dot products of length 128 over unit-norm descriptors: rounding is ~1e-6; the
    // reference itself is f32 with a different summation order.
    assert!(err < 2e-5, "input_proj max abs error {err} at {at}");
    eprintln!("input_proj max abs error {err:e}");
}
