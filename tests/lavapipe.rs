//! The driver's loop budget (Mesa lavapipe 22.x silently ends loops after 65,535 iterations
//! per invocation) and the guard that keeps kernels under it.

mod common;

use lightglue_wgpu::gpu::{measure_loops, probe_loops, Metered};
use lightglue_wgpu::weights::pretrained::Pretrained;

/// The budget this run expects: none (Mesa 25, what CI installs), unless
/// `LIGHTGLUE_EXPECT_LOOP_BUDGET` names one (CI's run on the unpacked Mesa 22.3.6).
fn expected_budget() -> Option<u32> {
    std::env::var("LIGHTGLUE_EXPECT_LOOP_BUDGET")
        .ok()
        .map(|v| v.parse().expect("LIGHTGLUE_EXPECT_LOOP_BUDGET is a number"))
}

#[test]
fn loop_budget() {
    let gpu = common::gpu();
    let full = probe_loops(&gpu, 1_000_000, 0).unwrap();
    let shared = probe_loops(&gpu, 65_000, 1_000).unwrap();
    eprintln!(
        "driver: {} ({}); a loop of 10^6 took {}; loops of 65,000 then 1,000 took {} and {}",
        gpu.adapter().name,
        gpu.adapter().driver,
        full.first,
        shared.first,
        shared.second
    );
    match expected_budget() {
        None => {
            assert_eq!(full.first, 1_000_000, "this driver cuts loops short");
            assert_eq!((shared.first, shared.second), (65_000, 1_000));
            assert_eq!(gpu.loop_budget().unwrap(), None);
        }
        Some(b) => {
            assert_eq!(full.first, b);
            assert_eq!(shared.first, 65_000);
            assert!(
                65_000 + shared.second <= b,
                "the budget is shared by all loops"
            );
            assert_eq!(gpu.loop_budget().unwrap(), Some(b));
        }
    }
}

/// The budget of the driver under test; these tests are for one that has it.
fn budget() -> u32 {
    let gpu = common::gpu();
    gpu.loop_budget().unwrap().unwrap_or_else(|| {
        panic!(
            "{} ({}) has no loop budget; run this test on Mesa 22.3.6 as .ci/run does \
             (VK_DRIVER_FILES pointing at its lvp_icd json)",
            gpu.adapter().name,
            gpu.adapter().driver
        )
    })
}

/// One kernel's modelled and measured loop iterations at one size.
struct Case {
    kernel: &'static str,
    size: String,
    model: u64,
    measured: u32,
}

fn measure(
    entry: &str,
    src: lightglue_wgpu::gpu::ShaderSource,
    consts: &[(&str, u32)],
    params: &[u32],
    mib: u64,
) -> u32 {
    measure_with(entry, src, consts, params, mib, &[])
}

/// [`measure`] with the named buffers starting with these words.
fn measure_with(
    entry: &str,
    src: lightglue_wgpu::gpu::ShaderSource,
    consts: &[(&str, u32)],
    params: &[u32],
    mib: u64,
    inputs: &[(&str, &[u32])],
) -> u32 {
    let m = Metered {
        src: &src,
        entry,
        consts,
        params,
        buffer_bytes: mib << 20,
        inputs,
        groups: [1, 1, 1],
    };
    measure_loops(&common::gpu(), &m).unwrap()
}

/// The loop models of the kernels whose loops grow with the input are the driver's own
/// counts: measured by running each kernel with a loop meter after it, at small sizes and at
/// the largest the guard lets through.
#[test]
#[ignore = "needs a driver with a loop budget: CI runs it on the unpacked Mesa 22.3.6"]
fn loop_models_are_the_measured_counts() {
    use lightglue_wgpu::matcher::kernels::compact::Compact;
    use lightglue_wgpu::matcher::kernels::per_point::{
        assignment::Assignment, cross_attention::CrossAttention,
    };
    use lightglue_wgpu::shader;
    let b = budget() as u64;
    let f = |x: f32| x.to_bits();
    let sa = |n: u32| {
        lightglue_wgpu::matcher::kernels::per_point::self_attention::loop_iterations(1, 8, n)
    };
    let largest =
        |model: &dyn Fn(u32) -> u64| (1..=b as u32).rev().find(|&n| model(n) <= b).unwrap();
    let (sa_max, rows_max) = (
        largest(&sa),
        largest(&|n| CrossAttention::rows_loop_iterations(n)),
    );
    let mut cases = Vec::new();
    for n in [1000u32, 2048, sa_max] {
        cases.push(Case {
            kernel: "self_attention (TQ 1)",
            size: format!("n={n}"),
            model: sa(n),
            measured: measure(
                "main",
                shader!("matcher/per_point/self_attention"),
                &[("TQ", 1), ("TK", 8)],
                &[n, f(0.125)],
                ((n as u64 * 1024) >> 20) + 1,
            ),
        });
    }
    for n in [1000u32, rows_max] {
        let mib = ((4 * 64 * n as u64 * 4) >> 20) + 1;
        cases.push(Case {
            kernel: "cross_attention.rows",
            size: format!("n={n}"),
            model: CrossAttention::rows_loop_iterations(n),
            measured: measure(
                "rows",
                shader!("matcher/per_point/cross_attention"),
                &[("TQ", 1)],
                &[64, n, 0, 1, 1],
                mib,
            ),
        });
        cases.push(Case {
            kernel: "cross_attention.cols",
            size: format!("rows={n}"),
            model: CrossAttention::cols_loop_iterations(n),
            measured: measure(
                "cols",
                shader!("matcher/per_point/cross_attention"),
                &[("TQ", 1)],
                &[n, 64, 0, 0, 0],
                mib,
            ),
        });
        cases.push(Case {
            kernel: "assignment.row_lse_pass",
            size: format!("n={n}"),
            model: Assignment::row_loop_iterations(n),
            measured: measure(
                "row_lse_pass",
                shader!("matcher/per_point/assignment"),
                &[],
                &[64, n, 0, 64, 1, 1],
                mib,
            ),
        });
        cases.push(Case {
            kernel: "assignment.col_lse_pass",
            size: format!("rows={n}"),
            model: Assignment::col_loop_iterations(n),
            measured: measure(
                "col_lse_pass",
                shader!("matcher/per_point/assignment"),
                &[],
                &[n, 64, 0, n, 0, 1],
                mib,
            ),
        });
    }
    // The tiled (gpu) attention, for a caller who asks for those kernels on such a driver:
    // one block of 32 queries against n keys of the same image (slot 0 of its live counts),
    // with either reduction where the driver has subgroup shuffles.
    use lightglue_wgpu::matcher::kernels::tiled::attention::{loop_iterations, Reduction};
    let mut reductions = vec![(Reduction::Workgroup, shader!("matcher/tiled/attention"))];
    if common::gpu().subgroup_shuffles(8).unwrap() {
        reductions.push((
            Reduction::Subgroups,
            shader!("matcher/tiled/attention_subgroups"),
        ));
    }
    for (reduction, src) in reductions {
        for (bk, n) in [(32u32, 1000u32), (32, 2048), (16, 1000), (16, 2048)] {
            cases.push(Case {
                kernel: "tiled.attention",
                size: format!("n={n}, BK={bk}, {reduction:?}"),
                model: loop_iterations(bk, reduction, n),
                measured: measure_with(
                    "main",
                    src,
                    &[("BK", bk)],
                    &[0, 0, 0, 0, 0, 192, 0, 0, 0, 64, 128, f(0.125)],
                    ((n as u64 * 768 * 4) >> 20) + 1,
                    // One pair alone (`Pair::ALONE`): its points are the live counts.
                    &[
                        ("live", &[n, n, 0, 0]),
                        ("pairs", &[0, 0, u32::MAX, u32::MAX, 0, 0, 1, 1]),
                    ],
                ),
            });
        }
    }
    for n in [4096u32, 65_536] {
        cases.push(Case {
            kernel: "compact.scan",
            size: format!("n={n}"),
            model: Compact::scan_loop_iterations(n),
            measured: measure("scan", shader!("matcher/compact"), &[], &[n, 1], 1),
        });
    }
    for (w, h) in [(1024u32, 768u32), (4096, 4096)] {
        let stride = (w + 4).next_multiple_of(4);
        let plane = stride * (h + 4);
        cases.push(Case {
            kernel: "disk.unet (stats)",
            size: format!("{w}x{h}"),
            model: lightglue_wgpu::extract::disk::unet::loop_iterations(w, h),
            measured: measure(
                "stats",
                shader!("extract/disk/unet"),
                &[],
                &[w, h, stride, plane, w, h, stride, plane, 0, 0, 0, f(1e-5)],
                ((plane as u64 * 4) >> 20) + 1,
            ),
        });
    }
    // ALIKED: the detection's loops grow with the map (the mean) and the limit (the rank
    // sort); the descriptor head's with the model's widths.
    {
        use lightglue_wgpu::extract::aliked::dkd::Detection;
        let det = |w: u32, h: u32, max_k: u32| Detection {
            w,
            h,
            radius: 2,
            threshold: 0.2,
            max_k,
        };
        for (w, h) in [(640u32, 480u32), (2048, 2048)] {
            let d = det(w, h, 2048);
            cases.push(Case {
                kernel: "aliked.dkd (mean)",
                size: format!("{w}x{h}"),
                model: d.mean_loop_iterations(),
                measured: measure(
                    "mean_score",
                    shader!("extract/aliked/dkd"),
                    &[],
                    &[
                        w,
                        h,
                        w,
                        0,
                        2,
                        f(0.2),
                        2048,
                        0,
                        0,
                        0,
                        0,
                        0,
                        f(1.0),
                        f(1.0),
                        0,
                        0,
                    ],
                    ((w as u64 * h as u64 * 4) >> 20) + 1,
                ),
            });
        }
        for k in [2048u32, 20_000] {
            let d = det(4096, 4096, k);
            cases.push(Case {
                kernel: "aliked.dkd (order)",
                size: format!("k={k}"),
                model: d.order_loop_iterations(),
                measured: measure_with(
                    "order",
                    shader!("extract/aliked/dkd"),
                    &[],
                    &[
                        64,
                        64,
                        64,
                        0,
                        2,
                        f(0.2),
                        k,
                        0,
                        0,
                        0,
                        1 << 20,
                        0,
                        f(1.0),
                        f(1.0),
                        0,
                        0,
                    ],
                    1,
                    &[("state", &[k + 1, 0, 0, k, 0, 0, 0, 0])],
                ),
            });
        }
    }
    eprintln!(
        "{:<26} {:>12} {:>8} {:>8}",
        "kernel", "size", "model", "measured"
    );
    for c in &cases {
        eprintln!(
            "{:<26} {:>12} {:>8} {:>8}",
            c.kernel, c.size, c.model, c.measured
        );
    }
    for c in &cases {
        assert!(
            c.measured as u64 <= b,
            "{} at {}: the meter ran out",
            c.kernel,
            c.size
        );
        assert!(
            c.measured as u64 <= c.model,
            "{} at {}: measured {} above the model's {}",
            c.kernel,
            c.size,
            c.measured,
            c.model
        );
        assert!(
            c.model - c.measured as u64 <= 8,
            "{} at {}: the model ({}) is far above the driver's count ({})",
            c.kernel,
            c.size,
            c.model,
            c.measured
        );
    }
    eprintln!("largest sizes within the budget of {b}: self-attention {sa_max} keys, rows {rows_max} columns");
}

/// Inputs whose kernels would outrun the budget are refused with a message naming the
/// driver's limit, before any GPU work; inputs within it go through.
#[test]
#[ignore = "needs a driver with a loop budget: CI runs it on the unpacked Mesa 22.3.6"]
fn guard_refuses_what_the_budget_cannot_hold() {
    use lightglue_wgpu::{Disk, DiskConfig, Error, ExtractWith, Features, Matcher, MatcherConfig};
    let b = budget();
    let gpu = common::gpu();
    let matcher = Matcher::new(&gpu, &common::disk_lightglue(), MatcherConfig::default()).unwrap();
    let too_many = 27_600;
    let kpts: Vec<[f32; 2]> = (0..too_many)
        .map(|i| [(i % 640) as f32, (i / 640) as f32])
        .collect();
    let desc = common::random(too_many * 128, 7);
    let few = Features::new(&kpts[..16], &desc[..16 * 128], [640.0, 480.0]);
    let many = Features::new(&kpts, &desc, [640.0, 480.0]);
    let err = matcher.match_features(&many, &few).unwrap_err();
    let msg = err.to_string();
    eprintln!("{msg}");
    assert!(matches!(err, Error::TooLarge(_)), "{err:?}");
    assert!(
        msg.contains("self_attention") && msg.contains(&b.to_string()),
        "{msg}"
    );
    // Few points against many: image 1's self-attention and the row passes overflow.
    assert!(matches!(
        matcher.match_features(&few, &many),
        Err(Error::TooLarge(_))
    ));
    // Within the budget the call goes through.
    matcher.match_features(&few, &few).unwrap();

    let disk = Disk::from_file(&gpu, common::weights_path(Pretrained::DiskDepth)).unwrap();
    let side = 8192u32;
    let rgb = vec![0u8; (side * side * 3) as usize];
    let config = DiskConfig {
        resize: None,
        ..DiskConfig::default()
    };
    let err = disk
        .extract_rgb8_with(&rgb, side, side, &config)
        .unwrap_err();
    eprintln!("{err}");
    assert!(matches!(err, Error::TooLarge(_)) && err.to_string().contains("disk.unet"));

    // ALIKED's detection averages the whole map in one workgroup (the official fallback
    // threshold): 8192² pixels outrun the budget.
    use lightglue_wgpu::extract::{ExtractOptions, Extractor};
    use lightglue_wgpu::{Aliked, AlikedModel};
    let n16 = Pretrained::AlikedN16;
    let aliked = Aliked::from_file(&gpu, AlikedModel::N16, common::weights_path(n16)).unwrap();
    let options = ExtractOptions {
        resize: None,
        ..ExtractOptions::default()
    };
    let err = aliked.extract_rgb8(&rgb, side, side, &options).unwrap_err();
    eprintln!("{err}");
    assert!(matches!(err, Error::TooLarge(_)) && err.to_string().contains("aliked.dkd"));
}

/// Several queries per invocation (what CPU adapters without a loop budget use) give what one
/// query per invocation gives, at 4096 keys; drivers with a budget keep one.
#[test]
fn attention_tiles_agree_at_4096_points() {
    use lightglue_wgpu::gpu::{Recorder, RecorderState};
    use lightglue_wgpu::matcher::kernels::per_point::self_attention::SelfAttention;
    let gpu = common::gpu();
    let n = 4096u32;
    let len = n as usize * 256;
    let q = gpu.upload("q", &common::random(len, 1)).unwrap();
    let k = gpu.upload("k", &common::random(len, 2)).unwrap();
    let v = gpu.upload("v", &common::random(len, 3)).unwrap();
    let run = |sa: &SelfAttention| {
        let out = gpu.storage("out", len as u64 * 4).unwrap();
        let mut binds = RecorderState::default();
        let mut rec = Recorder::new(&gpu, &mut binds, "attention");
        sa.record(&mut rec, &q, &k, &v, &out, n);
        rec.submit().unwrap();
        gpu.read::<f32>(&out, 0, len).unwrap()
    };
    let chosen = SelfAttention::new(&gpu).unwrap();
    if gpu.loop_budget().unwrap().is_some() {
        assert_eq!(
            chosen.tiles(),
            (1, 8),
            "a driver with a loop budget keeps TQ = 1"
        );
        return;
    }
    let expected = if gpu.adapter().is_cpu() {
        (4, 8)
    } else {
        (1, 8)
    };
    assert_eq!(
        chosen.tiles(),
        expected,
        "CPU adapters without a budget take TQ = 4"
    );
    let one = run(&SelfAttention::with_tiles(&gpu, 1, 8).unwrap());
    let variants = [(4, 8), (8, 8)];
    for (tq, tk) in variants {
        let got = run(&SelfAttention::with_tiles(&gpu, tq, tk).unwrap());
        let (d, i) = common::max_abs_diff(&got, &one);
        eprintln!("TQ={tq}: max |Δ| {d:e} against TQ=1");
        assert!(d < 1e-5, "TQ={tq} differs by {d} at row {}", i / 256);
    }
}
