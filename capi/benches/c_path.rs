//! The C path against the Rust call on the same pair, in one run: `lg_match` (the C ABI:
//! handle lookups, the views checked, the result registered) against
//! `Matcher::match_features`, on one fixture's features, interleaved, median of several.
//!
//!     cargo bench -p lightglue-c --bench c_path [-- FIXTURE [REPEATS]]
//!
//! Neither copies the features (the C view is read in place) nor the result (it moves into
//! its handle): the difference is the boundary's bookkeeping.

#[path = "../../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use lightglue::{
    context::lg_context_new, features::LgFeatureView, matcher::lg_match, matcher::lg_matcher_new,
    matches::lg_matches_free, matches::lg_matches_view, LgMatches, LgMatchesView, LgStatus,
};
use lightglue_wgpu::{Matcher, MatcherConfig};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let name = args.first().map_or("disk_synth_easy_256", String::as_str);
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let f = common::fixture(name);
    let pair = common::Pair::load(&f);

    let gpu = common::gpu();
    let rust = Matcher::new(&gpu, &common::disk_lightglue(), MatcherConfig::default()).unwrap();
    let view = |i: usize| LgFeatureView {
        keypoints: pair.kpts[i].as_ptr().cast(),
        descriptors: pair.desc[i].as_ptr(),
        scores: std::ptr::null(),
        scale_orientation: std::ptr::null(),
        count: pair.kpts[i].len(),
        descriptor_dim: pair.desc[i].len() / pair.kpts[i].len(),
        width: pair.size[i][0],
        height: pair.size[i][1],
    };
    let (v0, v1) = (view(0), view(1));
    let (mut ctx, mut c) = (std::ptr::null_mut(), std::ptr::null_mut());
    unsafe {
        assert_eq!(lg_context_new(&mut ctx), LgStatus::LG_OK);
        let s = lg_matcher_new(
            ctx,
            c"disk".as_ptr(),
            std::ptr::null(),
            std::ptr::null(),
            &mut c,
        );
        assert_eq!(s, LgStatus::LG_OK);
    }

    let (mut t_rust, mut t_c) = (Vec::new(), Vec::new());
    for round in 0..=repeats {
        let t = Instant::now();
        let want = rust
            .match_features(&pair.features(0), &pair.features(1))
            .unwrap();
        let rust_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut m: *mut LgMatches = std::ptr::null_mut();
        let mut got = std::mem::MaybeUninit::<LgMatchesView>::uninit();
        unsafe {
            assert_eq!(lg_match(c, &v0, &v1, &mut m), LgStatus::LG_OK);
            assert_eq!(lg_matches_view(m, got.as_mut_ptr()), LgStatus::LG_OK);
        }
        let c_s = t.elapsed().as_secs_f64();
        let got = unsafe { got.assume_init() };
        assert_eq!(got.count, want.matches.len(), "the same matches both ways");
        unsafe { lg_matches_free(m) };
        // The first round compiles nothing (the matchers did) but fills the workspaces.
        if round > 0 {
            t_rust.push(rust_s);
            t_c.push(c_s);
        }
    }
    let (r, c_ms) = (median(t_rust) * 1e3, median(t_c) * 1e3);
    println!(
        "adapter: {} ({:?})",
        gpu.adapter().name,
        gpu.adapter().backend
    );
    println!("| pair | points | Rust `match_features` | C `lg_match` | C / Rust |");
    println!("|---|---|---|---|---|");
    println!(
        "| {name} | {} + {} | {r:.1} ms | {c_ms:.1} ms | {:.3} |",
        pair.kpts[0].len(),
        pair.kpts[1].len(),
        c_ms / r
    );
    // The boundary alone: pairs without points return at once, so what is left is the
    // C path's bookkeeping (lookups, checks, the result's handle, its view and its free).
    let (e0, e1) = (
        LgFeatureView { count: 0, ..v0 },
        LgFeatureView { count: 0, ..v1 },
    );
    let empty = pair.prefix(0, 0);
    let n = 10_000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(rust.match_features(&empty, &empty).unwrap());
    }
    let rust_us = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    let t = Instant::now();
    for _ in 0..n {
        let mut m: *mut LgMatches = std::ptr::null_mut();
        let mut got = std::mem::MaybeUninit::<LgMatchesView>::uninit();
        unsafe {
            assert_eq!(lg_match(c, &e0, &e1, &mut m), LgStatus::LG_OK);
            assert_eq!(lg_matches_view(m, got.as_mut_ptr()), LgStatus::LG_OK);
            lg_matches_free(m);
        }
    }
    let c_us = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    println!(
        "| no points (the boundary alone, mean of {n}) | 0 + 0 | {rust_us:.2} µs | {c_us:.2} µs | +{:.2} µs |",
        c_us - rust_us
    );
    unsafe {
        lightglue::matcher::lg_matcher_free(c);
        lightglue::context::lg_context_free(ctx);
    }
}
