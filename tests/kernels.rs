//! Every matcher kernel family against its CPU reference (`lightglue_wgpu::cpu`, feature
//! `cpu-reference`) on awkward shapes: no points, one, around the 64-wide workgroups (63, 65)
//! and the 256-wide scan (257, 300), similarity chunks whose row count does not divide M,
//! of one row and of all rows, images pruned to one point, M ≠ N.
//!
//! The GPU side goes through the public kernel modules exactly as the matcher does; each
//! kernel is compiled once ([`kernels`]). Inputs are `common::random` (deterministic).
//!
//! Tolerances: the references compute in f64, the shaders in f32 (unit roundoff 6e-8). Each
//! check states its bound next to it: a few hundred ulps of the quantity compared, far below
//! what a wrong index, a missing block, a dropped rescale or a wrong constant moves (1e-3 or
//! more on these inputs, typically 1e-2 to 1).

mod common;

use std::sync::OnceLock;

use common::{gpu, random};
use lightglue_wgpu::cpu;
use lightglue_wgpu::gpu::{Recorder, RecorderState};
use lightglue_wgpu::matcher::kernels::compact::{Compact, CompactBuffers, Points};
use lightglue_wgpu::matcher::kernels::confidence::{self, Confidence, ConfidenceBuffers};
use lightglue_wgpu::matcher::kernels::filter::{Filter, FilterSide};
use lightglue_wgpu::matcher::kernels::mlp::LayerNormGelu;
use lightglue_wgpu::matcher::kernels::pairs::{Pair, Pairs};
use lightglue_wgpu::matcher::kernels::per_point::assignment::{
    self, Assignment, AssignmentBuffers,
};
use lightglue_wgpu::matcher::kernels::per_point::cross_attention::{self, CrossAttention};
use lightglue_wgpu::matcher::kernels::per_point::self_attention::SelfAttention;
use lightglue_wgpu::matcher::kernels::rotary::{Encode, Rotary, RotarySplit};
use lightglue_wgpu::GpuContext;

/// State width, head count and width, encoding width (floats).
const D: usize = 256;
const HEADS: usize = 4;
const HD: usize = 64;
const ENC: usize = 64;

/// A value the kernels never write: outputs start as this, so a write out of bounds or a
/// missing write shows.
const SENTINEL: f32 = 1234.5;

/// The kernels, compiled once for the whole file.
struct Kernels {
    rotary: Rotary,
    rotary_split: RotarySplit,
    /// The variant `SelfAttention::new` picks for this adapter, and the one-query tile the
    /// other adapters get.
    self_attention: [SelfAttention; 2],
    cross: CrossAttention,
    assignment: Assignment,
    filter: Filter,
    confidence: Confidence,
    compact: Compact,
    mlp: LayerNormGelu,
}

fn kernels() -> (GpuContext, &'static Kernels) {
    static K: OnceLock<Kernels> = OnceLock::new();
    let g = gpu();
    let k = K.get_or_init(|| {
        let picked = SelfAttention::new(&g).unwrap();
        let other = if picked.tiles().0 == 1 { 4 } else { 1 };
        Kernels {
            rotary: Rotary::new(&g).unwrap(),
            rotary_split: RotarySplit::new(&g).unwrap(),
            self_attention: [picked, SelfAttention::with_tiles(&g, other, 8).unwrap()],
            cross: CrossAttention::new(&g).unwrap(),
            assignment: Assignment::new(&g).unwrap(),
            filter: Filter::new(&g).unwrap(),
            confidence: Confidence::new(&g).unwrap(),
            compact: Compact::new(&g).unwrap(),
            mlp: LayerNormGelu::new(&g).unwrap(),
        }
    });
    (g, k)
}

/// Records with `f` and submits.
fn record(g: &GpuContext, label: &str, f: impl FnOnce(&mut Recorder)) {
    let mut cache = RecorderState::default();
    let mut rec = Recorder::new(g, &mut cache, label);
    f(&mut rec);
    rec.submit().unwrap();
}

/// The first `n` elements of a buffer (`GpuContext::read` reads at least one).
fn read_f32(g: &GpuContext, b: &wgpu::Buffer, n: usize) -> Vec<f32> {
    let mut v: Vec<f32> = g.read(b, 0, n).unwrap();
    v.truncate(n);
    v
}

fn read_u32(g: &GpuContext, b: &wgpu::Buffer, n: usize) -> Vec<u32> {
    let mut v: Vec<u32> = g.read(b, 0, n).unwrap();
    v.truncate(n);
    v
}

/// A buffer of `n` floats, all [`SENTINEL`].
fn sentinel(g: &GpuContext, label: &str, n: usize) -> wgpu::Buffer {
    g.upload(label, &vec![SENTINEL; n.max(1)]).unwrap()
}

/// The pair table of one pair of `n` points per image, as the matcher writes it for a pair
/// alone.
struct OnePair(wgpu::Buffer, [u32; 2]);

impl OnePair {
    fn new(g: &GpuContext, n: [u32; 2]) -> Self {
        Self(g.upload("pairs", &[Pair::sized(n)]).unwrap(), n)
    }

    fn table(&self) -> Pairs<'_> {
        Pairs::sized(&self.0, 1, self.1)
    }
}

/// `|got − want| <= atol + rtol·|want|` everywhere; reports the worst element.
#[track_caller]
fn assert_close(what: &str, got: &[f32], want: &[f64], atol: f64, rtol: f64) -> f64 {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let mut worst = (0f64, 0usize);
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        let err = (a as f64 - b).abs();
        let excess = err - (atol + rtol * b.abs());
        // NaN fails too.
        if excess.is_nan() || excess > 0.0 {
            panic!("{what}: element {i}: got {a}, want {b} (error {err:e})");
        }
        if err > worst.0 {
            worst = (err, i);
        }
    }
    worst.0
}

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// `n` values uniform in `[lo, hi)`.
fn uniform(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    random(n, seed)
        .into_iter()
        .map(|r| lo + (r + 1.0) / 2.0 * (hi - lo))
        .collect()
}

/// A sorted subset of `0..n_orig` of size `n` (the index map after pruning), deterministic.
fn subset(n_orig: usize, n: usize, seed: u64) -> Vec<u32> {
    assert!(n <= n_orig);
    let r = random(n_orig, seed);
    let mut order: Vec<usize> = (0..n_orig).collect();
    order.sort_by(|&a, &b| r[a].total_cmp(&r[b]));
    let mut s: Vec<u32> = order[..n].iter().map(|&i| i as u32).collect();
    s.sort();
    s
}

// ---------------------------------------------------------------------------------------
// rotary.wgsl

#[test]
fn rotary_encode_matches_reference() {
    let (g, k) = kernels();
    for (n, pos_dims, size) in [
        (0, 2, [640.0, 480.0]),
        (1, 2, [640.0, 480.0]),
        (63, 2, [300.0, 1000.0]),
        (65, 4, [1024.0, 768.0]),
        (257, 2, [513.0, 511.0]),
        (257, 4, [480.0, 640.0]),
    ] {
        // Keypoints anywhere in (and a little outside) the image; for pos_dims 4 a scale in
        // [0, 8) and an orientation in [−π, π), raw as SIFT gives them.
        let mut kpts = Vec::with_capacity(n * pos_dims);
        let r = random(n * pos_dims, 11 + n as u64);
        for i in 0..n {
            for c in 0..pos_dims {
                let u = r[i * pos_dims + c];
                kpts.push(match c {
                    0 => (u * 0.55 + 0.5) * size[0],
                    1 => (u * 0.55 + 0.5) * size[1],
                    2 => (u + 1.0) * 4.0,
                    _ => u * std::f32::consts::PI,
                });
            }
        }
        // |Wr| up to 2: angles up to ~±20 with scale and orientation, ~±4 without.
        let wr: Vec<f32> = random(32 * pos_dims, 12).iter().map(|v| v * 2.0).collect();
        let kb = g.upload("kpts", &kpts).unwrap();
        let wb = g.upload("wr", &wr).unwrap();
        let enc = sentinel(&g, "enc", n * ENC);
        record(&g, "encode", |rec| {
            k.rotary.encode(
                rec,
                &Encode {
                    kpts: &kb,
                    wr: &wb,
                    enc: &enc,
                    pos_dims: pos_dims as u32,
                    first: 0,
                },
                n as u32,
                size,
            )
        });
        let want = cpu::rotary::encode(&kpts, pos_dims, &wr, size);
        if n == 0 {
            assert_eq!(read_f32(&g, &enc, 1), [SENTINEL], "n = 0 wrote");
            continue;
        }
        // cos and sin of f32 angles |θ| ≤ 20: the angle's own rounding is ≤ 20 · 6e-8 · a few
        // terms, the driver's sin/cos a few ulps: 1e-5 absolute. A wrong normalization
        // (H for max(W, H), a missing shift) moves θ by > 1e-2.
        let err = assert_close(
            "encode",
            &read_f32(&g, &enc, n * ENC),
            &widen(&want),
            1e-5,
            0.0,
        );
        eprintln!("encode n={n} pos_dims={pos_dims}: max error {err:e}");
    }
}

#[test]
fn rotary_split_matches_reference() {
    let (g, k) = kernels();
    for n in [0usize, 1, 63, 65, 257] {
        let qkv = random(n * 3 * D, 21 + n as u64);
        // A real encoding (unit (cos, sin) pairs) of random angles.
        let theta = uniform(n * 32, 22, -10.0, 10.0);
        let enc: Vec<f32> = theta.iter().flat_map(|t| [t.cos(), t.sin()]).collect();
        let qkvb = g.upload("qkv", &qkv).unwrap();
        let encb = g.upload("enc", &enc).unwrap();
        let out: Vec<_> = ["q", "k", "v"]
            .iter()
            .map(|l| sentinel(&g, l, n * D))
            .collect();
        record(&g, "split", |rec| {
            k.rotary_split
                .split(rec, (&qkvb, &encb), [&out[0], &out[1], &out[2]], n as u32)
        });
        if n == 0 {
            for b in &out {
                assert_eq!(read_f32(&g, b, 1), [SENTINEL], "n = 0 wrote");
            }
            continue;
        }
        let (q, kk, v) = cpu::rotary::split(&qkv, &enc);
        // Two f32 products and a sum of values ≤ 1: ≤ 3 ulps of 1; v is a copy (exact).
        // A wrong interleave or pair turns values by O(1).
        for (name, b, want, tol) in [("q", &out[0], &q, 1e-6), ("k", &out[1], &kk, 1e-6)] {
            assert_close(name, &read_f32(&g, b, n * D), &widen(want), tol, 0.0);
        }
        assert_eq!(read_f32(&g, &out[2], n * D), v, "v is copied exactly");
    }
}

// ---------------------------------------------------------------------------------------
// self_attention.wgsl

#[test]
fn self_attention_matches_reference() {
    let (g, k) = kernels();
    for n in [0usize, 1, 7, 63, 65, 257] {
        let mut q = random(n * D, 31 + n as u64);
        let kk = random(n * D, 32 + n as u64);
        let v = random(n * D, 33 + n as u64);
        // Logits q·k/8 of uniform entries have a spread of only ~0.3; scale most queries by
        // 4 (spread ~1.3), and the first query of every head by 200: its logits reach ~±100,
        // where exp overflows unless the max is taken first, and its softmax is nearly
        // one-hot, so a key block skipped or misplaced shows.
        for i in 0..n {
            let s = if i == 0 { 200.0 } else { 4.0 };
            q[i * D..(i + 1) * D].iter_mut().for_each(|x| *x *= s);
        }
        let (qb, kb, vb) = (
            g.upload("q", &q).unwrap(),
            g.upload("k", &kk).unwrap(),
            g.upload("v", &v).unwrap(),
        );
        let want = cpu::self_attention::self_attention(&q, &kk, &v, 0.125);
        for sa in &k.self_attention {
            let out = sentinel(&g, "out", n * D);
            record(&g, "self attention", |rec| {
                sa.record(rec, &qb, &kb, &vb, &out, n as u32)
            });
            if n == 0 {
                assert_eq!(read_f32(&g, &out, 1), [SENTINEL], "n = 0 wrote");
                continue;
            }
            // The output is a convex combination of v (|v| < 1). f32 logits of magnitude L
            // carry an error ~L·1e-6 (a 64-term dot), which moves the weights by that
            // relatively: with L ≤ 100 for the first query, ≤ 1e-4; other queries (L ≤ 5)
            // stay below 1e-5. A dropped key or a missed rescale errs by ≥ 1e-3.
            let got = read_f32(&g, &out, n * D);
            let first = assert_close("query 0", &got[..D], &widen(&want[..D]), 2e-4, 0.0);
            let rest = assert_close("queries", &got[D..], &widen(&want[D..]), 2e-5, 0.0);
            eprintln!(
                "self attention n={n} tiles={:?}: max error {first:e} (query 0), {rest:e}",
                sa.tiles()
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// cross_attention.wgsl

/// Similarities `[4, m, n]`: uniform logits of spread ±3 (softmaxes far from one-hot), plus
/// a late maximum: the last row of image 0 is +30 in column 0 of every head, so that column's
/// max rises in the last chunk and the carried state must be rescaled; and row 0 is +30 in the
/// last column (a max at the end of a row).
fn cross_similarity(m: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut s: Vec<f32> = random(HEADS * m * n, seed)
        .iter()
        .map(|v| v * 3.0)
        .collect();
    for h in 0..HEADS {
        s[(h * m + m - 1) * n] += 30.0;
        s[h * m * n + n - 1] += 30.0;
    }
    s
}

/// (M, N, rows per chunk) of the passes that walk image 0 in chunks of rows: one point each;
/// R = M; R not dividing M (65 = 64 + 1); R = 1 (a chunk per row); many chunks of a long
/// image 1; N = 1; M = 1 against a long image 1.
const CHUNKED: [(usize, usize, usize); 7] = [
    (1, 1, 1),
    (63, 65, 63),
    (65, 63, 64),
    (63, 257, 1),
    (257, 65, 100),
    (65, 1, 7),
    (1, 65, 1),
];

/// (first row, rows) of each chunk when `m` rows go `rows` at a time.
fn row_chunks(m: usize, rows: usize) -> Vec<(usize, usize)> {
    (0..m)
        .step_by(rows)
        .map(|i0| (i0, rows.min(m - i0)))
        .collect()
}

#[test]
fn cross_attention_matches_reference_over_chunks() {
    let (g, k) = kernels();
    for (m, n, rows) in CHUNKED {
        let sim = cross_similarity(m, n, 41 + m as u64);
        let v0 = random(m * D, 42);
        let v1 = random(n * D, 43);
        let (v0b, v1b) = (g.upload("v0", &v0).unwrap(), g.upload("v1", &v1).unwrap());
        let (m0b, m1b) = (sentinel(&g, "m0", m * D), sentinel(&g, "m1", n * D));
        let stats = g.storage("col_stats", (HEADS * n * 2 * 4) as u64).unwrap();
        let acc = g.storage("col_acc", (HEADS * n * HD * 4) as u64).unwrap();
        let chunks = row_chunks(m, rows);
        // The CPU side walks the same chunks, checked against the unchunked oracle below.
        let mut state = cpu::cross_attention::ColState::new(n);
        let mut m1_chunked = None;
        let mut m0_rows = Vec::new();
        let sims: Vec<wgpu::Buffer> = chunks
            .iter()
            .map(|&(i0, r)| {
                g.upload("sim", &cpu::cross_attention::chunk(&sim, m, n, i0, r))
                    .unwrap()
            })
            .collect();
        let dispatch = |rec: &mut Recorder, c: usize| {
            let (i0, r) = chunks[c];
            let ch = cross_attention::CrossChunk {
                rows: r as u32,
                n: n as u32,
                i0: i0 as u32,
                first: (i0 == 0) as u32,
                last: (i0 + r == m) as u32,
                _pad: [0; 3],
            };
            k.cross.rows(rec, &ch, &sims[c], &v1b, &m0b);
            k.cross
                .cols(rec, &ch, &sims[c], (&v0b, &m1b), (&stats, &acc));
        };
        for (c, &(i0, r)) in chunks.iter().enumerate() {
            let part = cpu::cross_attention::chunk(&sim, m, n, i0, r);
            m0_rows.extend(cpu::cross_attention::rows(&part, r, n, &v1));
            m1_chunked = cpu::cross_attention::cols(
                &mut state,
                &part,
                r,
                i0,
                &v0,
                c == 0,
                c + 1 == chunks.len(),
            );
            if c + 2 == chunks.len() {
                // Before the last chunk: the carried column state, as the GPU holds it.
                let cpu_state = state.clone();
                record(&g, "cross chunks", |rec| {
                    (0..=c).for_each(|c| dispatch(rec, c))
                });
                let st = read_f32(&g, &stats, HEADS * n * 2);
                let want_max: Vec<f64> = cpu_state.stats.iter().map(|s| s.0).collect();
                let want_sum: Vec<f64> = cpu_state.stats.iter().map(|s| s.1).collect();
                let got_max: Vec<f32> = st.iter().step_by(2).copied().collect();
                let got_sum: Vec<f32> = st.iter().skip(1).step_by(2).copied().collect();
                // The running max is a copy of an input (exact). The running sum and message
                // add up to 256 terms of magnitude ≤ 1 in f32: ≤ 256 · 6e-8 ≈ 1.5e-5 at worst
                // (measured: ~1e-6). A row dropped or not rescaled moves them by O(e^−3).
                assert_close("col max", &got_max, &want_max, 0.0, 0.0);
                assert_close("col sum", &got_sum, &want_sum, 2e-5, 2e-6);
                assert_close(
                    "col acc",
                    &read_f32(&g, &acc, HEADS * n * HD),
                    &cpu_state.acc,
                    2e-5,
                    2e-6,
                );
            }
        }
        let first_gpu = if chunks.len() >= 2 {
            chunks.len() - 1
        } else {
            0
        };
        record(&g, "cross last", |rec| {
            (first_gpu..chunks.len()).for_each(|c| dispatch(rec, c))
        });

        let m1_chunked = m1_chunked.expect("the last chunk returns m1");
        let whole = cpu::cross_attention::rows(&sim, m, n, &v1);
        // The unchunked oracle: one chunk of all rows, i.e. the plain two-pass softmax.
        let mut one = cpu::cross_attention::ColState::new(n);
        let m1_whole = cpu::cross_attention::cols(&mut one, &sim, m, 0, &v0, true, true).unwrap();
        // Reference against reference: the chunked walk is the same math in another order.
        assert_close("cpu m0", &m0_rows, &widen(&whole), 1e-6, 0.0);
        assert_close("cpu m1", &m1_chunked, &widen(&m1_whole), 1e-6, 0.0);
        // Convex combinations of v (|v| < 1) with f32 weights exp(S − max) of logits ≤ 33:
        // ≤ 1e-6 from the exponentials and sums. A chunk dropped or a state not rescaled moves
        // a message by its chunk's share, ≥ 1e-3 here.
        let e0 = assert_close("m0", &read_f32(&g, &m0b, m * D), &widen(&whole), 1e-5, 0.0);
        let e1 = assert_close(
            "m1",
            &read_f32(&g, &m1b, n * D),
            &widen(&m1_whole),
            1e-5,
            0.0,
        );
        eprintln!("cross attention M={m} N={n} R={rows}: max error m0 {e0:e}, m1 {e1:e}");
    }
}

// ---------------------------------------------------------------------------------------
// assignment.wgsl

/// Similarities `[m, n]` and logits with planted exact ties: columns 3 and 7 are equal (and
/// their z1), and win rows 1 and 2; rows 0 and m−1 are equal (and their z0) and win columns
/// 0..3. So the row argmax of rows 1, 2 must be 3 and the column argmax of columns 0..3 must
/// be 0, by the lowest-index rule (across chunks for the rows).
fn assignment_inputs(m: usize, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut s: Vec<f32> = random(m * n, seed).iter().map(|v| v * 4.0).collect();
    let mut z0: Vec<f32> = random(m, seed + 1).iter().map(|v| v * 3.0).collect();
    let mut z1: Vec<f32> = random(n, seed + 2).iter().map(|v| v * 3.0).collect();
    // Rows first (columns 0..3), then the column copy, which keeps rows 0 and m−1 equal.
    if m > 3 && n > 7 {
        s[..3].fill(9.0);
        for j in 0..n {
            s[(m - 1) * n + j] = s[j];
        }
        z0[m - 1] = z0[0];
    }
    if n > 7 && m > 3 {
        for i in 0..m {
            s[i * n + 7] = s[i * n + 3];
        }
        for i in [1, 2] {
            s[i * n + 3] = 9.0;
            s[i * n + 7] = 9.0;
        }
        z1[7] = z1[3];
    }
    (s, z0, z1)
}

#[test]
fn assignment_matches_reference_over_chunks() {
    let (g, k) = kernels();
    for (m, n, rows) in CHUNKED {
        let (sim, z0, z1) = assignment_inputs(m, n, 51 + (m * n) as u64);
        let chunks = row_chunks(m, rows);
        let sims: Vec<wgpu::Buffer> = chunks
            .iter()
            .map(|&(i0, r)| g.upload("sim", &sim[i0 * n..(i0 + r) * n]).unwrap())
            .collect();
        let (z0b, z1b) = (g.upload("z0", &z0).unwrap(), g.upload("z1", &z1).unwrap());
        let row_lse = sentinel(&g, "row_lse", m);
        let col_lse = sentinel(&g, "col_lse", n);
        let col_sum = sentinel(&g, "col_sum", n);
        let (max0, arg0) = (sentinel(&g, "max0", m), sentinel(&g, "arg0", m));
        let (max1, arg1) = (sentinel(&g, "max1", n), sentinel(&g, "arg1", n));
        let scores_b = sentinel(&g, "scores", (m + 1) * (n + 1));
        let chunk = |c: usize| {
            let (i0, r) = chunks[c];
            assignment::AssignmentChunk {
                rows: r as u32,
                n: n as u32,
                i0: i0 as u32,
                m: m as u32,
                first: (i0 == 0) as u32,
                last: (i0 + r == m) as u32,
                _pad: [0; 2],
            }
        };
        let bufs = |c: usize| AssignmentBuffers {
            sim: &sims[c],
            z: [&z0b, &z1b],
            row_lse: &row_lse,
            col_lse: &col_lse,
            col_sum: &col_sum,
            row_best: (&max0, &arg0),
            col_best: (&max1, &arg1),
        };

        // CPU: the same chunks.
        let mut lse_state = cpu::assignment::ColLse::new(n);
        let mut cpu_row_lse = Vec::new();
        let mut cpu_col_lse = None;
        let last = chunks.len() - 1;
        for (c, &(i0, r)) in chunks.iter().enumerate() {
            let part = &sim[i0 * n..(i0 + r) * n];
            cpu_row_lse.extend(cpu::assignment::row_lse(part, r, n));
            if c == last && c > 0 {
                // Pass 1 up to the last chunk, on the GPU too: the carried column state.
                record(&g, "lse chunks", |rec| {
                    (0..c).for_each(|c| k.assignment.lse(rec, &chunk(c), &bufs(c)))
                });
                let got_max = read_f32(&g, &col_lse, n);
                let got_sum = read_f32(&g, &col_sum, n);
                assert_close("col running max", &got_max, &lse_state.max, 0.0, 0.0);
                // Sums of ≤ 256 terms ≤ 1 in f32: ≤ 1.5e-5 at worst.
                assert_close("col running sum", &got_sum, &lse_state.sum, 2e-5, 2e-6);
            }
            cpu_col_lse = cpu::assignment::col_lse(&mut lse_state, part, r, c == 0, c == last);
        }
        let cpu_col_lse = cpu_col_lse.unwrap();
        // The unchunked oracle agrees with the chunked reference.
        let whole =
            cpu::assignment::col_lse(&mut cpu::assignment::ColLse::new(n), &sim, m, true, true)
                .unwrap();
        for (a, b) in whole.iter().zip(&cpu_col_lse) {
            assert!((a - b).abs() < 1e-12, "chunked CPU col_lse {b} vs {a}");
        }
        let (lse, z) = ((&cpu_row_lse[..], &cpu_col_lse[..]), (&z0[..], &z1[..]));
        let cpu_row = cpu::assignment::row_max(&sim, m, 0, lse, z);
        let mut cpu_col = vec![(0f64, 0u32); n];
        for (c, &(i0, r)) in chunks.iter().enumerate() {
            let part = &sim[i0 * n..(i0 + r) * n];
            cpu::assignment::col_max(&mut cpu_col, part, (r, i0), lse, z, c == 0);
        }
        let cpu_scores = cpu::assignment::scores(&sim, &cpu_row_lse, &cpu_col_lse, &z0, &z1);

        record(&g, "assignment", |rec| {
            let from = if chunks.len() > 1 { last } else { 0 };
            for c in from..chunks.len() {
                k.assignment.lse(rec, &chunk(c), &bufs(c));
            }
            for c in 0..chunks.len() {
                k.assignment.best(rec, &chunk(c), &bufs(c));
                k.assignment.scores(rec, &chunk(c), &bufs(c), &scores_b);
            }
        });

        // Log-sum-exps of logits ≤ 9 over ≤ 257 terms: f32 sum and log, 1e-6 relative
        // to 1 + |lse|. A missing chunk or row changes an lse by ≥ 1e-3 on these inputs.
        assert_close(
            "row_lse",
            &read_f32(&g, &row_lse, m),
            &cpu_row_lse,
            2e-6,
            2e-6,
        );
        assert_close(
            "col_lse",
            &read_f32(&g, &col_lse, n),
            &cpu_col_lse,
            2e-6,
            2e-6,
        );
        // P sums four terms of magnitude ≤ ~30: 4e-6 relative to 1 + |P|.
        let (tol_a, tol_r) = (5e-6, 5e-6);
        let p = |i: usize, j: usize| cpu_scores[i * (n + 1) + j];
        let got_max0 = read_f32(&g, &max0, m);
        let got_arg0 = read_u32(&g, &arg0, m);
        let got_max1 = read_f32(&g, &max1, n);
        let got_arg1 = read_u32(&g, &arg1, n);
        assert_close(
            "max0",
            &got_max0,
            &cpu_row.iter().map(|b| b.0).collect::<Vec<_>>(),
            tol_a,
            tol_r,
        );
        assert_close(
            "max1",
            &got_max1,
            &cpu_col.iter().map(|b| b.0).collect::<Vec<_>>(),
            tol_a,
            tol_r,
        );
        // Argmaxes: equal, or (f32 vs f64) a near-tie within the score tolerance.
        for i in 0..m {
            let (want, got) = (cpu_row[i].1 as usize, got_arg0[i] as usize);
            assert!(
                got == want
                    || (got < n
                        && (p(i, got) - p(i, want)).abs() <= tol_a + tol_r * p(i, want).abs()),
                "M={m} N={n} R={rows}: arg0[{i}] = {got}, want {want}"
            );
        }
        for j in 0..n {
            let (want, got) = (cpu_col[j].1 as usize, got_arg1[j] as usize);
            assert!(
                got == want
                    || (got < m
                        && (p(got, j) - p(want, j)).abs() <= tol_a + tol_r * p(want, j).abs()),
                "M={m} N={n} R={rows}: arg1[{j}] = {got}, want {want}"
            );
        }
        // The planted exact ties: the lowest index, on both sides.
        if n > 7 && m > 3 {
            for i in [1, 2] {
                assert_eq!(
                    (got_arg0[i], cpu_row[i].1),
                    (3, 3),
                    "row {i}: the tie 3 = 7 keeps 3"
                );
            }
        }
        if m > 3 && n > 7 {
            for j in 0..3 {
                assert_eq!(
                    (got_arg1[j], cpu_col[j].1),
                    (0, 0),
                    "column {j}: the tie 0 = {} keeps 0",
                    m - 1
                );
            }
        }
        let e = assert_close(
            "scores",
            &read_f32(&g, &scores_b, (m + 1) * (n + 1)),
            &cpu_scores,
            tol_a,
            tol_r,
        );
        eprintln!("assignment M={m} N={n} R={rows}: max score error {e:e}");
    }
}

// ---------------------------------------------------------------------------------------
// filter.wgsl

#[test]
fn filter_matches_reference_with_index_maps() {
    let (g, k) = kernels();
    let threshold = 0.1f32;
    // (survivors 0, originals 0, survivors 1, originals 1): unpruned; pruned to one point on
    // one side and on both; M ≠ N; an image with no survivors.
    for (n0, o0, n1, o1) in [
        (1usize, 1usize, 1usize, 1usize),
        (1, 70, 1, 3),
        (63, 63, 65, 65),
        (65, 100, 1, 65),
        (257, 300, 63, 257),
        (0, 5, 0, 3),
    ] {
        let seed = (n0 * 1000 + n1) as u64;
        let ind0 = subset(o0, n0, seed);
        let ind1 = subset(o1, n1, seed + 1);
        let pick = |n: usize, len: usize, s: u64| -> Vec<u32> {
            uniform(len, s, 0.0, n as f32)
                .iter()
                .map(|&v| (v as u32).min(n.max(1) as u32 - 1))
                .collect()
        };
        let arg0 = pick(n1, n0, seed + 2);
        let mut arg1 = pick(n0, n1, seed + 3);
        // Make about half of image 0's rows mutual.
        for i in (0..n0).step_by(2) {
            arg1[arg0[i] as usize] = i as u32;
        }
        // log-scores in [−4.6, 0): exp from 0.01 to 1, about half above the threshold.
        let max0 = uniform(n0, seed + 4, -4.6, 0.0);
        // No score within 1e-4 (relative) of the threshold, where f32 and f64 exp may
        // disagree on the comparison.
        assert!(max0
            .iter()
            .all(|&v| (v as f64 - (threshold as f64).ln()).abs() > 1e-4));
        let b = |l: &str, v: &[u32]| g.upload(l, v).unwrap();
        let (a0, a1, i0b, i1b) = (
            b("arg0", &arg0),
            b("arg1", &arg1),
            b("ind0", &ind0),
            b("ind1", &ind1),
        );
        let mb = g.upload("max0", &max0).unwrap();
        let out0 = (sentinel(&g, "matches0", o0), sentinel(&g, "scores0", o0));
        let out1 = (sentinel(&g, "matches1", o1), sentinel(&g, "scores1", o1));
        let pairs = OnePair::new(&g, [n0 as u32, n1 as u32]);
        record(&g, "filter", |rec| {
            k.filter.init(rec, o0 as u32, &out0.0, &out0.1);
            k.filter.init(rec, o1 as u32, &out1.0, &out1.1);
            let s0 = FilterSide {
                pairs: pairs.table(),
                arg_self: &a0,
                arg_other: &a1,
                ind: (&i0b, &i1b),
                out: (&out0.0, &out0.1),
            };
            let s1 = FilterSide {
                pairs: pairs.table(),
                arg_self: &a1,
                arg_other: &a0,
                ind: (&i1b, &i0b),
                out: (&out1.0, &out1.1),
            };
            k.filter.record(rec, 0, &s0, &mb, threshold);
            k.filter.record(rec, 1, &s1, &mb, threshold);
        });
        let (mut m0, mut s0) = cpu::filter::init(o0);
        let (mut m1, mut s1) = cpu::filter::init(o1);
        let cpu0 = (&mut m0[..], &mut s0[..]);
        cpu::filter::filter(0, (&arg0, &arg1), &max0, (&ind0, &ind1), threshold, cpu0);
        let cpu1 = (&mut m1[..], &mut s1[..]);
        cpu::filter::filter(1, (&arg1, &arg0), &max0, (&ind1, &ind0), threshold, cpu1);
        let got_m0: Vec<i32> = g.read(&out0.0, 0, o0).unwrap();
        let got_m1: Vec<i32> = g.read(&out1.0, 0, o1).unwrap();
        assert_eq!(got_m0, m0, "matches0 ({n0} of {o0}, {n1} of {o1})");
        assert_eq!(got_m1, m1, "matches1 ({n0} of {o0}, {n1} of {o1})");
        // exp of f32 arguments in [−4.6, 0]: a few ulps.
        assert_close(
            "scores0",
            &read_f32(&g, &out0.1, o0),
            &widen(&s0),
            0.0,
            1e-6,
        );
        assert_close(
            "scores1",
            &read_f32(&g, &out1.1, o1),
            &widen(&s1),
            0.0,
            1e-6,
        );
        let matched = m0.iter().filter(|&&v| v >= 0).count();
        eprintln!("filter {n0}/{o0} × {n1}/{o1}: {matched} matches");
    }
}

// ---------------------------------------------------------------------------------------
// confidence.wgsl

#[test]
fn confidence_matches_reference() {
    let (g, k) = kernels();
    for (n, use_confidence, counter) in [
        (0usize, true, 0u32),
        (1, true, 1),
        (63, false, 0),
        (65, true, 1),
        (257, true, 0),
        (257, false, 1),
    ] {
        let x = random(n * D, 61 + n as u64);
        let w_conf: Vec<f32> = random(D, 62).iter().map(|v| v * 0.2).collect();
        let w_match: Vec<f32> = random(D, 63).iter().map(|v| v * 0.2).collect();
        // Logits ~ N(1, 1) and N(−2, 1): confidences straddle λ, matchabilities the keep
        // threshold, so every branch of the mask is taken.
        let biases = [1.0f32, -2.0];
        let t = cpu::confidence::Thresholds {
            use_confidence,
            lambda: 0.8411,
            keep_above: 0.15,
        };
        let want = cpu::confidence::confidence(&x, &w_conf, &w_match, biases, t);
        // No point within 1e-5 of a threshold, where f32 and f64 may decide differently.
        for (c, s) in want.conf.iter().zip(&want.matchability) {
            assert!(
                (c - t.lambda).abs() > 1e-5 && (s - t.keep_above).abs() > 1e-5,
                "borderline input"
            );
        }
        let xb = g.upload("x", &x).unwrap();
        let weights = g
            .upload(
                "weights",
                &confidence::pack_weights(&w_conf, &w_match, biases),
            )
            .unwrap();
        let (cb, sb, kb) = (
            sentinel(&g, "conf", n),
            sentinel(&g, "match", n),
            sentinel(&g, "keep", n),
        );
        let counts = g.upload("counts", &[0u32; 4]).unwrap();
        record(&g, "confidence", |rec| {
            let th = confidence::Thresholds {
                n: n as u32,
                use_confidence: use_confidence as u32,
                lambda: t.lambda,
                keep_above: t.keep_above,
                image: counter,
                slot: 0,
                _pad: [0; 2],
            };
            let bufs = ConfidenceBuffers {
                x: &xb,
                weights: &weights,
                out: (&cb, &sb, &kb),
                counts: &counts,
            };
            k.confidence.record(rec, &th, &bufs);
        });
        let mut want_counts = [0u32; 4];
        want_counts[2 * counter as usize] = want.unconfident;
        want_counts[2 * counter as usize + 1] = want.kept;
        assert_eq!(
            read_u32(&g, &counts, 4),
            want_counts,
            "counts (n = {n}, counter {counter})"
        );
        if n == 0 {
            assert_eq!(read_f32(&g, &cb, 1), [SENTINEL], "n = 0 wrote");
            continue;
        }
        // σ of a 256-term f32 dot (error ≤ ~1e-6 on logits of ±4): σ' ≤ 1/4, so ≤ 3e-7;
        // 2e-6 leaves room for the driver's exp. A wrong weight or bias moves it by > 1e-3.
        assert_close("conf", &read_f32(&g, &cb, n), &widen(&want.conf), 2e-6, 0.0);
        assert_close(
            "matchability",
            &read_f32(&g, &sb, n),
            &widen(&want.matchability),
            2e-6,
            0.0,
        );
        assert_eq!(read_u32(&g, &kb, n), want.keep, "keep mask (n = {n})");
        eprintln!(
            "confidence n={n}: {} unconfident, {} kept",
            want.unconfident, want.kept
        );
    }
}

// ---------------------------------------------------------------------------------------
// compact.wgsl

#[test]
fn compact_matches_reference() {
    let (g, k) = kernels();
    // Index maps of an earlier pruning: n of n_orig original points survive.
    let cases: Vec<(usize, usize, &str)> = vec![
        (0, 4, "random"),
        (1, 1, "all"),
        (1, 9, "none"),
        (63, 80, "random"),
        (65, 65, "last"),
        (257, 300, "random"),
        (257, 257, "first"),
        (300, 400, "all"),
        (1000, 1000, "random"),
    ];
    for (n, n_orig, pattern) in cases {
        let seed = 71 + n as u64;
        let keep: Vec<u32> = match pattern {
            "all" => vec![1; n],
            "none" => vec![0; n],
            "first" => (0..n).map(|i| (i == 0) as u32).collect(),
            "last" => (0..n).map(|i| (i + 1 == n) as u32).collect(),
            _ => random(n, seed).iter().map(|&v| (v > 0.0) as u32).collect(),
        };
        let x = random(n * D, seed + 1);
        let enc = random(n * ENC, seed + 2);
        let ind = subset(n_orig, n, seed + 3);
        let prune0: Vec<u32> = (0..n_orig as u32).map(|i| 1 + i % 3).collect();
        let keepb = g.upload("keep", &keep).unwrap();
        let pos = sentinel(&g, "pos", n);
        let from = (
            g.upload("x", &x).unwrap(),
            g.upload("enc", &enc).unwrap(),
            g.upload("ind", &ind).unwrap(),
        );
        let to = (
            sentinel(&g, "x_out", n * D),
            sentinel(&g, "enc_out", n * ENC),
            sentinel(&g, "ind_out", n),
        );
        let prune = g.upload("prune", &prune0).unwrap();
        record(&g, "compact", |rec| {
            let b = CompactBuffers {
                keep: &keepb,
                pos: &pos,
                from: (&from.0, &from.1, &from.2),
                to: (&to.0, &to.1, &to.2),
                prune: &prune,
            };
            k.compact.record(rec, n as u32, &b);
        });
        let want_pos = cpu::compact::scan(&keep);
        let mut want_prune = prune0.clone();
        let want = cpu::compact::gather(&keep, &x, &enc, &ind, &mut want_prune);
        let kept = want.ind.len();
        let what = format!("n = {n} of {n_orig}, keep {pattern}");
        // Integer scan and copies: exact.
        assert_eq!(read_u32(&g, &pos, n), want_pos, "scan, {what}");
        let gx = read_f32(&g, &to.0, n * D);
        let ge = read_f32(&g, &to.1, n * ENC);
        let gi = read_u32(&g, &to.2, n);
        assert_eq!(gx[..kept * D], want.x[..], "states, {what}");
        assert_eq!(ge[..kept * ENC], want.enc[..], "encodings, {what}");
        assert_eq!(gi[..kept], want.ind[..], "index map, {what}");
        assert!(
            gx[kept * D..].iter().all(|&v| v == SENTINEL),
            "states written past the survivors, {what}"
        );
        assert!(
            gi[kept..].iter().all(|&v| v == SENTINEL.to_bits()),
            "index map written past the survivors, {what}"
        );
        assert_eq!(
            read_u32(&g, &prune, n_orig),
            want_prune,
            "prune counters, {what}"
        );
    }
}

#[test]
fn compact_init_matches_reference() {
    let (g, k) = kernels();
    for (n, start) in [(0usize, 1u32), (1, 1), (65, 1), (257, 3)] {
        let ind = sentinel(&g, "ind", n);
        let prune = sentinel(&g, "prune", n);
        record(&g, "init", |rec| {
            k.compact
                .init(rec, Points::alone(n as u32), &ind, &prune, start)
        });
        let (want_ind, want_prune) = cpu::compact::init(n, start);
        if n == 0 {
            assert_eq!(read_f32(&g, &ind, 1), [SENTINEL], "n = 0 wrote");
            continue;
        }
        assert_eq!(read_u32(&g, &ind, n), want_ind);
        assert_eq!(read_u32(&g, &prune, n), want_prune);
    }
}

// ---------------------------------------------------------------------------------------
// mlp.wgsl

#[test]
fn layernorm_gelu_matches_reference() {
    let (g, k) = kernels();
    let hidden = cpu::mlp::HIDDEN;
    for n in [0usize, 1, 63, 65, 257] {
        // Rows of spread 3 around offsets up to ±10 (LayerNorm must remove the mean), and
        // the last row constant (variance 0: only eps keeps it finite; the output is GELU(β)).
        let mut h: Vec<f32> = random(n * hidden, 81 + n as u64)
            .iter()
            .map(|v| v * 3.0)
            .collect();
        let offsets = random(n, 82);
        for i in 0..n {
            h[i * hidden..(i + 1) * hidden]
                .iter_mut()
                .for_each(|v| *v += offsets[i] * 10.0);
        }
        if n > 1 {
            h[(n - 1) * hidden..].iter_mut().for_each(|v| *v = 2.5);
        }
        let gamma: Vec<f32> = uniform(hidden, 83, 0.5, 2.0);
        let beta: Vec<f32> = random(hidden, 84);
        let want = cpu::mlp::layernorm_gelu(&h, &gamma, &beta, 1e-5);
        let hb = g
            .upload("h", &if n == 0 { vec![SENTINEL] } else { h.clone() })
            .unwrap();
        let (gb, bb) = (
            g.upload("gamma", &gamma).unwrap(),
            g.upload("beta", &beta).unwrap(),
        );
        record(&g, "layernorm gelu", |rec| {
            k.mlp.record(rec, &gb, &bb, &hb, n as u32)
        });
        if n == 0 {
            assert_eq!(read_f32(&g, &hb, 1), [SENTINEL], "n = 0 wrote");
            continue;
        }
        // Normalized values |y| ≤ ~4 after γ, β: the f32 statistics carry ~1e-6 relative,
        // the shader's erf ≤ 1.5e-7 (times |y|/2): 1e-5·(1 + |out|). tanh-GELU instead of
        // erf differs by up to 5e-4; a biased/unbiased variance mix-up by 1e-3.
        let e = assert_close(
            "layernorm_gelu",
            &read_f32(&g, &hb, n * hidden),
            &widen(&want),
            1e-5,
            1e-5,
        );
        eprintln!("layernorm_gelu n={n}: max error {e:e}");
    }
}
