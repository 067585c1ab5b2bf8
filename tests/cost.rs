//! The cost model of the benches (`benches/support/cost.rs`): what `docs/BENCHMARKS.md`
//! quotes of it.

#[allow(dead_code)]
#[path = "../benches/support/cost.rs"]
mod cost;

use cost::*;

fn total(v: &[KernelCost]) -> (f64, f64) {
    v.iter()
        .fold((0.0, 0.0), |a, k| (a.0 + k.flops, a.1 + k.bytes))
}

#[test]
fn a_full_2048_forward_is_the_benches_flop_count() {
    // benches/matcher.rs counts 230.0 GFLOP for 9 layers at 2048 × 2048 (products and
    // attention only); the model adds the softmax and element-wise work, a few per cent.
    let (f, _) = total(&layer(false, 2048.0, 2048.0));
    let (a, _) = total(&assignment(false, 2048.0, 2048.0));
    let gflop = (9.0 * f + a) / 1e9;
    assert!((230.0..245.0).contains(&gflop), "{gflop}");
}

#[test]
fn the_tiled_layer_moves_no_m_by_n_bytes() {
    let (_, small) = total(&layer(true, 2048.0, 2048.0));
    let (_, big) = total(&layer(true, 4096.0, 4096.0));
    assert!(big < 2.1 * small, "{small} → {big}");
    let (_, layered) = total(&layer(false, 2048.0, 2048.0));
    // The similarity chunk's 64 MiB, written and read 4 times, dominate the layered layer.
    assert!(layered > 3.0 * small, "{layered} vs {small}");
    assert_eq!(layer(true, 1.0, 1.0).len(), 12);
}

#[test]
fn aliked_n16_at_640_by_480_is_a_few_gflop() {
    let n16 = AlikedWidths {
        c: [16.0, 32.0, 64.0, 128.0],
        dim: 128.0,
        m: 16.0,
    };
    let (f, b) = total(&aliked(n16, 640.0, 480.0, 2048.0));
    // 8.26 GFLOP: the convolutions ~3 GMAC (blocks 1 and 2 most of it), SDDH at 2048
    // keypoints ~1.5 GFLOP more (docs/BENCHMARKS.md); 1146 MiB moved.
    assert!((7.0e9..10.0e9).contains(&f), "{f}");
    assert!((1.0e9..1.4e9).contains(&b), "{b}");
}
