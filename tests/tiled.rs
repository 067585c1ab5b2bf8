//! The GPU variant of the kernels (`shaders/matcher/tiled/`) against the CPU references (`src/cpu`),
//! on shapes that cross the 64-row blocks and the 32-query and key tiles unevenly, images of
//! different sizes in one dispatch; and the whole matcher with `gpu` kernels against the
//! `cpu` kernels beyond 4096 points.

// Per-image loops index several per-image arrays at once.
#![allow(clippy::needless_range_loop)]

mod common;

use common::{gpu, max_abs_diff, random};
use lightglue_wgpu::cpu;
use lightglue_wgpu::gpu::{GpuContext, GpuCounts, Recorder, RecorderState, Source};
use lightglue_wgpu::matcher::kernels::linear::Linear;
use lightglue_wgpu::matcher::kernels::mlp::LayerNormGeluRows;
use lightglue_wgpu::matcher::kernels::pairs::{Pair, Pairs};
use lightglue_wgpu::matcher::kernels::tiled::assignment::{
    TiledAssignment, TiledAssignmentBuffers,
};
use lightglue_wgpu::matcher::kernels::tiled::attention::{Heads, Reduction, TiledAttention};
use lightglue_wgpu::matcher::kernels::tiled::product::{Projection, Rows, TiledProduct};
use lightglue_wgpu::{Features, KernelChoice, Matcher, MatcherConfig, Precision, Tensor};

/// Points of (image 0, image 1) in one dispatch: a single point, either side of a 64-row
/// block and of a 32-query tile, and a block and a bit.
const SHAPES: [[usize; 2]; 4] = [[1, 65], [63, 1], [65, 33], [130, 97]];

/// Rows `rows` floats wide of both images, image 1 `cap` rows after image 0, from `data[i]`.
fn both(
    gpu: &GpuContext,
    label: &str,
    data: [&[f32]; 2],
    width: usize,
    cap: usize,
) -> wgpu::Buffer {
    let mut v = vec![0f32; 2 * cap * width];
    v[..data[0].len()].copy_from_slice(data[0]);
    v[cap * width..][..data[1].len()].copy_from_slice(data[1]);
    gpu.upload(label, &v).unwrap()
}

fn read_both(
    gpu: &GpuContext,
    b: &wgpu::Buffer,
    n: [usize; 2],
    width: usize,
    cap: usize,
) -> [Vec<f32>; 2] {
    let all: Vec<f32> = gpu.read(b, 0, 2 * cap * width).unwrap();
    [
        all[..n[0] * width].to_vec(),
        all[cap * width..][..n[1] * width].to_vec(),
    ]
}

/// Both images' row counts in slot 0 of GPU counts, as the matcher keeps its live points,
/// with the grids of every tiled kernel.
fn live(gpu: &GpuContext, n: [usize; 2]) -> GpuCounts {
    let grids = vec![
        TiledProduct::grid(768),
        TiledProduct::grid(512),
        TiledProduct::grid(256),
        TiledAttention::GRID,
        LayerNormGeluRows::GRID,
    ];
    let counts = GpuCounts::new(gpu, grids, 1).unwrap();
    submit(gpu, |rec| {
        counts.update(rec, 0, 0, n.map(|v| Source::Host(v as u32)), None)
    });
    counts
}

fn submit(gpu: &GpuContext, f: impl FnOnce(&mut Recorder)) {
    let mut binds = RecorderState::default();
    let mut rec = Recorder::new(gpu, &mut binds, "tiled test");
    f(&mut rec);
    rec.submit().unwrap();
}

fn layer(gpu: &GpuContext, out: usize, inp: usize, seed: u64) -> (Linear, Vec<f32>, Vec<f32>) {
    let w = random(out * inp, seed);
    let b = random(out, seed + 1);
    let t = (
        Tensor::new(vec![out, inp], w.clone()),
        Tensor::new(vec![out], b.clone()),
    );
    (
        Linear::new(gpu, "layer", &t.0, Some(&t.1), 1.0).unwrap(),
        w,
        b,
    )
}

/// Random rows `width` wide for both images' points, seeds `seed` and `seed + 1`.
fn per_image(n: [usize; 2], width: usize, seed: u64) -> Vec<Vec<f32>> {
    (0..2)
        .map(|i| random(n[i] * width, seed + i as u64))
        .collect()
}

/// f32 sums of 256-512 products of values in [-1, 1] (results up to ~30) against f64: a wrong
/// column, row, image or bias is off by ~1.
const PRODUCT_TOL: f32 = 1e-4;

#[test]
fn projection_with_rotary_and_message_columns() {
    let g = gpu();
    let k = TiledProduct::new(&g).unwrap();
    projections_against_references(&g, &k, Act(Precision::F32));
}

/// How a reference check stores and compares the scratch activations of a kernel compiled at
/// a precision. At f16 the inputs are f16-rounded first, so the CPU reference sees what the
/// kernel reads, and the tolerance grows by the output's rounding (`assert_f16_close`).
#[derive(Clone, Copy)]
struct Act(Precision);

impl Act {
    fn f16(self) -> bool {
        self.0 == Precision::F16
    }

    fn round(self, v: Vec<f32>) -> Vec<f32> {
        if self.f16() {
            f16_round(&v)
        } else {
            v
        }
    }

    fn upload(
        self,
        g: &GpuContext,
        label: &str,
        data: [&[f32]; 2],
        width: usize,
        cap: usize,
    ) -> wgpu::Buffer {
        if self.f16() {
            both16(g, label, data, width, cap)
        } else {
            both(g, label, data, width, cap)
        }
    }

    /// Both images' rows, `width` wide, `cap` rows each.
    fn rows(self, g: &GpuContext, label: &str, width: usize, cap: usize) -> wgpu::Buffer {
        let bytes = (2 * cap * width) as u64 * self.0.bytes() as u64;
        g.storage(label, bytes).unwrap()
    }

    fn read(
        self,
        g: &GpuContext,
        b: &wgpu::Buffer,
        n: [usize; 2],
        width: usize,
        cap: usize,
    ) -> [Vec<f32>; 2] {
        if self.f16() {
            read_both16(g, b, n, width, cap)
        } else {
            read_both(g, b, n, width, cap)
        }
    }

    fn check(self, got: &[f32], want: &[f32], tol: f32, what: &str) {
        if self.f16() {
            assert_f16_close(got, want, tol, what);
        } else {
            let (e, at) = max_abs_diff(got, want);
            assert!(e < tol, "{what} off by {e} at {at}");
        }
    }
}

/// The projections of f32 states into scratch rows stored as `act`: q | k | v with the
/// rotary encoding, and [x | m] as one K = 512 product (m in scratch).
fn projections_against_references(g: &GpuContext, k: &TiledProduct, act: Act) {
    for (s, n) in SHAPES.iter().enumerate() {
        let cap = n[0].max(n[1]);
        let x = per_image(*n, 256, 10 + 2 * s as u64);
        let xb: Vec<wgpu::Buffer> = (0..2).map(|i| g.upload("x", &x[i]).unwrap()).collect();
        // q | k | v with every pair of q and k turned by its point's angle.
        let theta = per_image(*n, 32, 30);
        let enc: Vec<Vec<f32>> = theta
            .iter()
            .map(|t| {
                t.iter()
                    .flat_map(|a| [(3.0 * a).cos(), (3.0 * a).sin()])
                    .collect()
            })
            .collect();
        let eb: Vec<wgpu::Buffer> = (0..2).map(|i| g.upload("enc", &enc[i]).unwrap()).collect();
        let (qkv, w, b) = layer(g, 768, 256, 40);
        let y = act.rows(g, "y", 768, cap);
        let counts = live(g, *n);
        let rows = counts.slot(0, [n[0] as u32, n[1] as u32]);
        submit(g, |rec| {
            k.project(
                rec,
                &Projection {
                    x: [&xb[0], &xb[1]],
                    m: None,
                    layer: &qkv,
                    rotary: Some([&eb[0], &eb[1]]),
                    y: Rows {
                        buffer: &y,
                        stride: 768,
                        image: (cap * 768) as u32,
                    },
                    rows,
                },
            )
        });
        let got = act.read(g, &y, *n, 768, cap);
        for i in 0..2 {
            let mut want = cpu::linear::linear(&x[i], &w, Some(&b), 256, 768);
            for (r, row) in want.chunks_mut(768).enumerate() {
                for c in (0..512).step_by(2) {
                    let at = (r * 32 + (c % 64) / 2) * 2;
                    let (cs, sn) = (enc[i][at], enc[i][at + 1]);
                    let (a, bb) = (row[c], row[c + 1]);
                    row[c] = a * cs - bb * sn;
                    row[c + 1] = bb * cs + a * sn;
                }
            }
            let what = format!("{n:?} image {i}: rotary projection");
            act.check(&got[i], &want, PRODUCT_TOL, &what);
        }
        // [x | m] as one K = 512 product (the update MLP's first layer).
        let m: Vec<Vec<f32>> = per_image(*n, 256, 50)
            .into_iter()
            .map(|v| act.round(v))
            .collect();
        let mb = act.upload(g, "m", [&m[0], &m[1]], 256, cap);
        let (fc0, w0, b0) = layer(g, 512, 512, 60);
        let h = act.rows(g, "h", 512, cap);
        submit(g, |rec| {
            k.project(
                rec,
                &Projection {
                    x: [&xb[0], &xb[1]],
                    m: Some(Rows {
                        buffer: &mb,
                        stride: 256,
                        image: (cap * 256) as u32,
                    }),
                    layer: &fc0,
                    rotary: None,
                    y: Rows {
                        buffer: &h,
                        stride: 512,
                        image: (cap * 512) as u32,
                    },
                    rows,
                },
            )
        });
        let got = act.read(g, &h, *n, 512, cap);
        for i in 0..2 {
            let xm: Vec<f32> = x[i]
                .chunks(256)
                .zip(m[i].chunks(256))
                .flat_map(|(a, b)| a.iter().chain(b).copied())
                .collect();
            let want = cpu::linear::linear(&xm, &w0, Some(&b0), 512, 512);
            let what = format!("{n:?} image {i}: [x | m] product");
            act.check(&got[i], &want, PRODUCT_TOL, &what);
        }
    }
}

#[test]
fn scratch_products_and_the_residual() {
    let g = gpu();
    let k = TiledProduct::new(&g).unwrap();
    scratch_products_against_references(&g, &k, Act(Precision::F32));
}

/// Products over scratch rows stored as `act`: into scratch, and added to the f32 states
/// (the residual keeps the f32 tolerance at either precision).
fn scratch_products_against_references(g: &GpuContext, k: &TiledProduct, act: Act) {
    for (s, n) in SHAPES.iter().enumerate() {
        let cap = n[0].max(n[1]) + 3;
        let counts = live(g, *n);
        let rows = counts.slot(0, [n[0] as u32, n[1] as u32]);
        let a: Vec<Vec<f32>> = per_image(*n, 512, 70 + 2 * s as u64)
            .into_iter()
            .map(|v| act.round(v))
            .collect();
        let ab = act.upload(g, "a", [&a[0], &a[1]], 512, cap);
        let (fc1, w, b) = layer(g, 256, 512, 80);
        let y = act.rows(g, "y", 256, cap);
        let x = per_image(*n, 256, 90);
        let xb: Vec<wgpu::Buffer> = (0..2).map(|i| g.upload("x", &x[i]).unwrap()).collect();
        let a_rows = Rows {
            buffer: &ab,
            stride: 512,
            image: (cap * 512) as u32,
        };
        submit(g, |rec| {
            k.to_scratch(
                rec,
                a_rows,
                &fc1,
                Rows {
                    buffer: &y,
                    stride: 256,
                    image: (cap * 256) as u32,
                },
                &rows,
            );
            k.to_states(rec, a_rows, &fc1, [&xb[0], &xb[1]], &rows);
        });
        let got = act.read(g, &y, *n, 256, cap);
        for i in 0..2 {
            let want = cpu::linear::linear(&a[i], &w, Some(&b), 512, 256);
            act.check(
                &got[i],
                &want,
                PRODUCT_TOL,
                &format!("{n:?} image {i}: product"),
            );
            let states: Vec<f32> = g.read(&xb[i], 0, n[i] * 256).unwrap();
            let want: Vec<f32> = want.iter().zip(&x[i]).map(|(p, x)| p + x).collect();
            let (e, at) = max_abs_diff(&states, &want);
            assert!(
                e < PRODUCT_TOL,
                "{n:?} image {i}: residual off by {e} at {at}"
            );
        }
    }
}

#[test]
fn layernorm_gelu_per_row_for_both_images() {
    let g = gpu();
    layernorm_gelu_against_the_reference(
        &g,
        &LayerNormGeluRows::new(&g).unwrap(),
        Act(Precision::F32),
    );
}

/// `k` (its rows stored as `act`) against the CPU reference on every shape.
fn layernorm_gelu_against_the_reference(g: &GpuContext, k: &LayerNormGeluRows, act: Act) {
    let gamma = random(512, 400);
    let beta = random(512, 401);
    let (gb, bb) = (
        g.upload("gamma", &gamma).unwrap(),
        g.upload("beta", &beta).unwrap(),
    );
    for (s, n) in SHAPES.iter().enumerate() {
        let cap = n[0].max(n[1]);
        // Rows with an offset and a spread, as the first layer's outputs have.
        let h: Vec<Vec<f32>> = per_image(*n, 512, 410 + 2 * s as u64)
            .into_iter()
            .map(|v| {
                act.round(
                    v.iter()
                        .enumerate()
                        .map(|(i, x)| 3.0 * x + (i % 7) as f32 - 2.0)
                        .collect(),
                )
            })
            .collect();
        let hb = act.upload(g, "h", [&h[0], &h[1]], 512, cap);
        let counts = live(g, *n);
        let rows = counts.slot(0, [n[0] as u32, n[1] as u32]);
        submit(g, |rec| {
            k.record_images(rec, &gb, &bb, (&hb, (cap * 512) as u32), &rows)
        });
        let got = act.read(g, &hb, *n, 512, cap);
        for i in 0..2 {
            let want = cpu::mlp::layernorm_gelu(&h[i], &gamma, &beta, 1e-5);
            let what = format!("{n:?} image {i}: LayerNorm + GELU");
            act.check(&got[i], &want, 1e-5, &what);
        }
    }
}

/// Attention outputs are convex combinations of values in [-1, 1]: f32 against f64.
const ATTENTION_TOL: f32 = 2e-5;

/// Both reductions: through workgroup memory everywhere, and with subgroup shuffles, which
/// lavapipe's subgroups of 8 allow (a driver that has `SUBGROUP` with subgroups of 8 or more
/// but fails the probe fails here).
fn attention_kernels(g: &GpuContext, precision: Precision) -> Vec<TiledAttention> {
    let mut v = vec![TiledAttention::with(g, precision, Reduction::Workgroup).unwrap()];
    let claims =
        g.features().contains(wgpu::Features::SUBGROUP) && g.adapter().subgroup_min_size >= 8;
    assert_eq!(
        g.subgroup_shuffles(8).unwrap(),
        claims,
        "{}: subgroups of at least 8 whose shuffles do not work",
        g.adapter().name
    );
    if claims {
        v.push(TiledAttention::with(g, precision, Reduction::Subgroups).unwrap());
    } else {
        eprintln!(
            "{}: no subgroups of 8: only the workgroup reductions run",
            g.adapter().name
        );
    }
    v
}

#[test]
fn attention_within_and_across_images() {
    let g = gpu();
    for k in attention_kernels(&g, Precision::F32) {
        attention_against_references(&g, &k, Act(Precision::F32));
    }
}

/// `k` (storing its projections and output as `act`) against the CPU references, on every
/// shape, within and across images.
fn attention_against_references(g: &GpuContext, k: &TiledAttention, act: Act) {
    for (s, n) in SHAPES.iter().enumerate() {
        let cap = n[0].max(n[1]);
        // [q | k | v] per row, 768 wide; cross-attention reads qk at 0 and v at 256.
        let p: Vec<Vec<f32>> = per_image(*n, 768, 100 + 2 * s as u64)
            .into_iter()
            .map(|v| act.round(v))
            .collect();
        let proj = act.upload(g, "proj", [&p[0], &p[1]], 768, cap);
        let out = act.rows(g, "out", 256, cap);
        let read = |g: &GpuContext| act.read(g, &out, *n, 256, cap);
        let check =
            |got: &[f32], want: &[f32], what: String| act.check(got, want, ATTENTION_TOL, &what);
        let cols = |i: usize, c: usize| -> Vec<f32> {
            p[i].chunks(768)
                .flat_map(|r| r[c..c + 256].iter().copied())
                .collect()
        };
        let heads = |q, kk, v| Heads {
            proj: &proj,
            stride: 768,
            image: (cap * 768) as u32,
            q,
            k: kk,
            v,
        };
        let counts = live(g, *n);
        let rows = counts.slot(0, [n[0] as u32, n[1] as u32]);
        let alone = g.upload("pairs", &[Pair::ALONE]).unwrap();
        let pairs = Pairs::alone(&alone, rows.most);
        let out_rows = (&out, (cap * 256) as u32);
        submit(g, |rec| {
            k.record(rec, &heads(0, 256, 512), false, out_rows, (&rows, &pairs))
        });
        let got = read(g);
        for i in 0..2 {
            let want = cpu::self_attention::self_attention(
                &cols(i, 0),
                &cols(i, 256),
                &cols(i, 512),
                0.125,
            );
            check(&got[i], &want, format!("{n:?} image {i}: self-attention"));
        }
        submit(g, |rec| {
            k.record(rec, &heads(0, 0, 256), true, out_rows, (&rows, &pairs))
        });
        let got = read(g);
        for i in 0..2 {
            let o = 1 - i;
            // S_ij = qk_i·qk_o / 8; the 1 <- 0 direction is the same matrix transposed.
            let sim = cpu::cross_attention::similarity(&cols(i, 0), &cols(o, 0), 0.125);
            let want = cpu::cross_attention::rows(&sim, n[i], n[o], &cols(o, 256));
            check(&got[i], &want, format!("{n:?} image {i}: cross-attention"));
        }
    }
}

#[test]
fn assignment_statistics_from_partials() {
    let g = gpu();
    let k = TiledAssignment::new(&g).unwrap();
    for (s, n) in SHAPES.iter().enumerate() {
        let cap = n[0].max(n[1]);
        let m: Vec<Vec<f32>> = (0..2)
            .map(|i| {
                random(n[i] * 256, 200 + 2 * s as u64 + i as u64)
                    .iter()
                    .map(|v| v * 0.3)
                    .collect()
            })
            .collect();
        let z: Vec<Vec<f32>> = (0..2).map(|i| random(n[i], 210 + i as u64)).collect();
        let mproj = both(&g, "mproj", [&m[0], &m[1]], 256, cap);
        let zb: Vec<wgpu::Buffer> = (0..2).map(|i| g.upload("z", &z[i]).unwrap()).collect();
        let [pr, pc] = TiledAssignment::partial_bytes(n[0] as u32, n[1] as u32);
        let part = [
            g.storage("rows", pr).unwrap(),
            g.storage("cols", pc).unwrap(),
        ];
        let lse: Vec<wgpu::Buffer> = (0..2)
            .map(|i| g.storage("lse", 4 * n[i] as u64).unwrap())
            .collect();
        let best: Vec<wgpu::Buffer> = (0..2)
            .map(|i| g.storage("best", 4 * n[i] as u64).unwrap())
            .collect();
        let arg: Vec<wgpu::Buffer> = (0..2)
            .map(|i| g.storage("arg", 4 * n[i] as u64).unwrap())
            .collect();
        let b = TiledAssignmentBuffers {
            mproj: (&mproj, (cap * 256) as u32),
            z: [&zb[0], &zb[1]],
            partials: [&part[0], &part[1]],
            lse: [&lse[0], &lse[1]],
            best: [(&best[0], &arg[0]), (&best[1], &arg[1])],
        };
        let size = [n[0] as u32, n[1] as u32];
        let table = g.upload("pairs", &[Pair::sized(size)]).unwrap();
        submit(&g, |rec| k.record(rec, &b, &Pairs::sized(&table, 1, size)));
        let sim = cpu::linear::linear(&m[0], &m[1], None, 256, n[1]);
        let simt = cpu::linear::linear(&m[1], &m[0], None, 256, n[0]);
        let row_lse = cpu::assignment::row_lse(&sim, n[0], n[1]);
        let col_lse = cpu::assignment::row_lse(&simt, n[1], n[0]);
        for (i, want) in [&row_lse, &col_lse].iter().enumerate() {
            let got: Vec<f32> = g.read(&lse[i], 0, n[i]).unwrap();
            let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
            let (e, at) = max_abs_diff(&got, &want);
            assert!(
                e < 1e-5,
                "{n:?}: log-sum-exp of image {i} off by {e} at {at}"
            );
        }
        let (lse, zz) = ((&row_lse[..], &col_lse[..]), (&z[0][..], &z[1][..]));
        let rows = cpu::assignment::row_max(&sim, n[0], 0, lse, zz);
        let mut cols = vec![(0f64, 0u32); n[1]];
        cpu::assignment::col_max(&mut cols, &sim, (n[0], 0), lse, zz, true);
        for (i, want) in [&rows, &cols].iter().enumerate() {
            let got_v: Vec<f32> = g.read(&best[i], 0, n[i]).unwrap();
            let got_a: Vec<u32> = g.read(&arg[i], 0, n[i]).unwrap();
            let want_v: Vec<f32> = want.iter().map(|w| w.0 as f32).collect();
            let want_a: Vec<u32> = want.iter().map(|w| w.1).collect();
            assert_eq!(got_a, want_a, "{n:?}: argmax of image {i}");
            let (e, at) = max_abs_diff(&got_v, &want_v);
            assert!(e < 1e-4, "{n:?}: max of P for image {i} off by {e} at {at}");
        }
    }
}

/// Distinct random features of 4100 and 1000 points, one layer and the assignment head: the
/// tiled kernels give the layered kernels' states and matches beyond the fixtures' 2048
/// points, with neither size a multiple of a block (a second image of 4096 would triple the
/// time on lavapipe and test nothing more).
#[test]
fn gpu_kernels_agree_with_cpu_kernels_beyond_4096_points() {
    let g = gpu();
    let w = common::disk_lightglue();
    let n = [4100usize, 1000];
    let kpts: Vec<Vec<[f32; 2]>> = (0..2)
        .map(|i| {
            random(2 * n[i], 300 + i as u64)
                .chunks(2)
                .map(|c| [(c[0] + 1.0) * 320.0, (c[1] + 1.0) * 240.0])
                .collect()
        })
        .collect();
    let desc: Vec<Vec<f32>> = (0..2)
        .map(|i| {
            let mut d = random(128 * n[i], 310 + i as u64);
            for row in d.chunks_mut(128) {
                let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
                row.iter_mut().for_each(|v| *v /= norm);
            }
            d
        })
        .collect();
    let f: Vec<Features> = (0..2)
        .map(|i| Features::new(&kpts[i], &desc[i], [640.0, 480.0]))
        .collect();
    let run = |kernels| {
        let cfg = MatcherConfig::full().with_n_layers(1).with_kernels(kernels);
        let m = Matcher::new(&g, &w, cfg).unwrap();
        assert_eq!(m.kernels(), kernels);
        m.match_traced(&f[0], &f[1], false).unwrap()
    };
    let (cm, ct) = run(KernelChoice::PerPoint);
    let (gm, gt) = run(KernelChoice::Tiled);
    for (l, (c, t)) in ct.layers.iter().zip(&gt.layers).enumerate() {
        for i in 0..2 {
            let (e, at) = max_abs_diff(&t.states[i], &c.states[i]);
            assert!(
                e < 1e-4,
                "layer {l} image {i}: states differ by {e} at {at}"
            );
        }
    }
    let differ = (0..n[0])
        .filter(|&i| cm.matches0[i] != gm.matches0[i])
        .count();
    let (e, _) = max_abs_diff(&gm.scores0, &cm.scores0);
    eprintln!("4100 × 1000: {} matches (cpu kernels), {} (gpu); {differ} points differ; scores within {e:.1e}", cm.matches.len(), gm.matches.len());
    assert!(
        differ <= n[0] / 1000,
        "{differ} of image 0's matches differ"
    );
    assert!(e < 1e-3, "match scores differ by {e}");
}

/// The `gpu` variant's shape of work: a full-mode layer is 12 dispatches in one compute pass,
/// and no buffer grows as M×N.
#[test]
fn a_layer_is_one_pass_of_twelve_dispatches_in_full_mode() {
    let g = gpu();
    let f = common::fixture("disk_synth_tiny_32");
    let pair = common::Pair::load(&f);
    let cfg = MatcherConfig::full().with_kernels(KernelChoice::Tiled);
    let m = Matcher::new(&g, &common::disk_lightglue(), cfg).unwrap();
    let (_, stats) = m
        .match_profiled(&pair.features(0), &pair.features(1), false)
        .unwrap();
    assert_eq!(stats.layer_work, vec![(12, 1); 9]);
    // Adaptive: the two confidence kernels; from layer 1 on, each image's compaction (scan
    // and gather) and the update of the live counts before the layer. Still one pass.
    let adaptive = Matcher::new(
        &g,
        &common::disk_lightglue(),
        MatcherConfig::default().with_kernels(KernelChoice::Tiled),
    )
    .unwrap();
    let (m2, stats) = adaptive
        .match_profiled(&pair.features(0), &pair.features(1), false)
        .unwrap();
    let mut want = vec![(14, 1)];
    want.resize(m2.stop_layer + stats.discarded_layers as usize, (19, 1));
    if m2.stop_layer == 9 {
        // The last layer counts nothing.
        *want.last_mut().unwrap() = (17, 1);
    }
    assert_eq!(stats.layer_work, want);
    let small = m.largest_buffer_bytes(2048, 2048).unwrap();
    let big = m.largest_buffer_bytes(4096, 4096).unwrap();
    eprintln!("largest buffer: {small} bytes at 2048², {big} at 4096²");
    assert!(big <= 2 * small && big < 32 << 20, "{small} → {big}");
}

// The f16-storage variant (`Precision::F16`): the same kernels with scratch rows as f16.
// Every input that the variant stores as f16 is first rounded to f16 here, and the CPU
// references take those rounded values, so the only rounding the variant adds is the f16
// store of each output, at most half an ulp: |y| · 2⁻¹¹ (normal range; outputs here are
// below 100, far from f16's 65504). Tolerance: that plus the f32 kernel's own tolerance. A
// misread half, a wrong row, column or image is off by about |y|, hundreds of times more.

const HALF_ULP: f32 = 1.0 / 2048.0;

fn f16_round(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect()
}

fn to_f16(v: &[f32]) -> Vec<u16> {
    v.iter()
        .map(|&x| half::f16::from_f32(x).to_bits())
        .collect()
}

/// [`both`] stored as f16.
fn both16(
    gpu: &GpuContext,
    label: &str,
    data: [&[f32]; 2],
    width: usize,
    cap: usize,
) -> wgpu::Buffer {
    let mut v = vec![0u16; 2 * cap * width];
    v[..data[0].len()].copy_from_slice(&to_f16(data[0]));
    v[cap * width..][..data[1].len()].copy_from_slice(&to_f16(data[1]));
    gpu.upload(label, &v).unwrap()
}

/// [`read_both`] of f16 rows.
fn read_both16(
    gpu: &GpuContext,
    b: &wgpu::Buffer,
    n: [usize; 2],
    width: usize,
    cap: usize,
) -> [Vec<f32>; 2] {
    let all: Vec<u16> = gpu.read(b, 0, 2 * cap * width).unwrap();
    let f = |s: &[u16]| -> Vec<f32> {
        s.iter()
            .map(|&h| half::f16::from_bits(h).to_f32())
            .collect()
    };
    [
        f(&all[..n[0] * width]),
        f(&all[cap * width..][..n[1] * width]),
    ]
}

/// Asserts |got - want| <= |want| · 2⁻¹¹ + `tol` everywhere: f16 output rounding on top of
/// the f32 kernel's error.
fn assert_f16_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let mut worst = (0f32, 0usize);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let excess = (g - w).abs() - (w.abs() * HALF_ULP + tol);
        if excess > worst.0 || excess.is_nan() {
            worst = (excess, i);
        }
    }
    let i = worst.1;
    assert!(
        worst.0 <= 0.0,
        "{what}: at {i} got {} want {} (beyond f16 rounding by {})",
        got[i],
        want[i],
        worst.0
    );
}

fn f16_gpu() -> GpuContext {
    let g = gpu();
    assert!(
        g.device().features().contains(wgpu::Features::SHADER_F16),
        "{} has no SHADER_F16, which the f16 tests need: run them on lavapipe \
         (apt-get install mesa-vulkan-drivers), which has it",
        g.adapter().name
    );
    g
}

#[test]
fn f16_products_against_the_references() {
    let g = f16_gpu();
    let k = TiledProduct::with_precision(&g, Precision::F16).unwrap();
    projections_against_references(&g, &k, Act(Precision::F16));
    scratch_products_against_references(&g, &k, Act(Precision::F16));
}

#[test]
fn f16_layernorm_gelu_against_the_reference() {
    let g = f16_gpu();
    let k = LayerNormGeluRows::with_precision(&g, Precision::F16).unwrap();
    layernorm_gelu_against_the_reference(&g, &k, Act(Precision::F16));
}

#[test]
fn f16_attention_against_the_references() {
    let g = f16_gpu();
    for k in attention_kernels(&g, Precision::F16) {
        attention_against_references(&g, &k, Act(Precision::F16));
    }
}
