// ALIKED's descriptor head (SDDH, "sparse deformable descriptor head") at the keypoints:
// - offsets: the K×K patch of the normalised feature map at the keypoint (its corner from
//   the truncated position, clamped as get_patches does), a K×K conv to 2M channels, SELU,
//   a 1×1 conv, clamped to ±max(h, w)/4: M sampling offsets (x in channels 0..M, y in M..2M);
// - sample: the normalised feature map read bilinearly at keypoint + offset (grid_sample,
//   align_corners=True, zeros outside);
// - transform: the 1×1 sf_conv and SELU on each sample;
// - describe: Σ over samples and channels with agg_weights [M][C][C], L2-normalised.
//
// The feature map is never stored: a pixel's 4·(C/4) channels are the level-1 features and
// the three lower levels upsampled there (align_corners=True), normalised over channels
// (F.normalize, eps 1e-12), computed where SDDH reads them. The levels are [h][w][C/4], so
// 4 channels are one vec4 load (lavapipe pays per load, not per byte). Keypoints are
// processed in chunks; `n` is a keypoint's index, `n − kp0` its row in the chunk's scratch.

struct Params {
    wp: u32,        // padded size (the network's resolution)
    hp: u32,
    pad_x: u32,     // InputPadder's columns / rows before the image
    pad_y: u32,
    w: u32,         // the image (the unpadded feature map)
    h: u32,
    dim: u32,       // C
    quarter: u32,   // channels held by level 1 (C/4; C when it holds the whole map)
    m: u32,         // M sampling positions
    k: u32,         // K, the patch side
    kp0: u32,       // first keypoint of the chunk
    chunk: u32,
    max_offset: f32,
    o_w0: u32,      // float offsets into `wts` (multiples of 4): offset_conv.0 weight as
    o_b0: u32,      //   [2M][K·K][C], bias [2M]
    o_w1: u32,      // offset_conv.2 weight [2M][2M], bias [2M]
    o_b1: u32,
    o_sf: u32,      // sf_conv, transposed: [C_in][C_out]
    o_agg: u32,     // agg_weights [M][C][C]
    _pad: u32,
    levels: array<Level, 3>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x1: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> levels: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> state: array<u32>;
@group(0) @binding(4) var<storage, read> kpts_norm: array<vec2<f32>>;
@group(0) @binding(5) var<storage, read> wts: array<f32>;
@group(0) @binding(6) var<storage, read_write> offsets: array<f32>;
@group(0) @binding(7) var<storage, read_write> samples: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> desc: array<f32>;
// `wts` again, as vec4.
@group(0) @binding(9) var<storage, read> wts4: array<vec4<f32>>;

#import shared/math
#import shared/upsample

// state[3]: the keypoint count (shared/topk).
var<workgroup> count_wg: u32;

fn keypoint_count(lid: u32) -> u32 {
    if (lid == 0u) {
        count_wg = state[3];
    }
    return workgroupUniformLoad(&count_wg);
}

// Channels 4·c4 .. 4·c4 + 3 of a [h][w][C/4] level at full-resolution pixel (x, y).
fn level4_at(l: Level, c4: u32, x: u32, y: u32) -> vec4<f32> {
    let t = upsample_taps(l.size.x, l.size.y, l.scale, x, y);
    let w = l.size.x;
    let q4 = p.quarter / 4u;
    let at = l.base / 4u + c4;
    let top = (1.0 - t.lx) * levels[at + (t.y0 * w + t.x0) * q4] + t.lx * levels[at + (t.y0 * w + t.x1) * q4];
    let bottom = (1.0 - t.lx) * levels[at + (t.y1 * w + t.x0) * q4] + t.lx * levels[at + (t.y1 * w + t.x1) * q4];
    return (1.0 - t.ly) * top + t.ly * bottom;
}

// Channels 4·c4 .. 4·c4 + 3 of the aggregated (not yet normalised) feature map at image
// pixel (x, y).
fn feature4(c4: u32, x: u32, y: u32) -> vec4<f32> {
    let px = x + p.pad_x;
    let py = y + p.pad_y;
    let q4 = p.quarter / 4u;
    if (c4 < q4) {
        return x1[(py * p.wp + px) * q4 + c4];
    }
    return level4_at(p.levels[c4 / q4 - 1u], c4 % q4, px, py);
}

fn norm_at(x: u32, y: u32) -> f32 {
    var s = 0.0;
    for (var c4 = 0u; c4 < p.dim / 4u; c4++) {
        let v = feature4(c4, x, y);
        s += dot(v, v);
    }
    return max(sqrt(s), 1e-12);
}

// The keypoint in the image's pixels, as SDDH computes it: (k / 2 + 0.5) · (w − 1, h − 1).
fn keypoint_px(n: u32) -> vec2<f32> {
    let wh = vec2<f32>(f32(p.w - 1u), f32(p.h - 1u));
    return (kpts_norm[n] / 2.0 + 0.5) * wh;
}

const PATCH_MAX: u32 = 288u; // K² · C/4 for C = 128, K = 3
const HIDDEN_MAX: u32 = 64u; // 2M for M = 32
var<workgroup> patch_vals: array<vec4<f32>, PATCH_MAX>; // [tap][C/4]
var<workgroup> patch_norm: array<f32, 9>;
var<workgroup> hidden: array<f32, HIDDEN_MAX>;

@compute @workgroup_size(32, 1, 1)
fn offsets_conv(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let n = p.kp0 + wg.x;
    if (n >= keypoint_count(lid)) {
        return;
    }
    let kk = p.k * p.k;
    let c4n = p.dim / 4u;
    let kp = keypoint_px(n);
    // get_patches: corner = long(long(kp) − K/2 + 1), clamped to [0, size − 1 − K].
    let kl = vec2<f32>(vec2<u32>(kp));
    let cf = kl - f32(p.k) / 2.0 + 1.0;
    let cx = u32(clamp(i32(cf.x), 0, i32(p.w) - 1 - i32(p.k)));
    let cy = u32(clamp(i32(cf.y), 0, i32(p.h) - 1 - i32(p.k)));
    for (var e = lid; e < kk * c4n; e += 32u) {
        let t = e / c4n;
        patch_vals[e] = feature4(e % c4n, cx + t % p.k, cy + t / p.k);
    }
    workgroupBarrier();
    if (lid < kk) {
        var s = 0.0;
        for (var c4 = 0u; c4 < c4n; c4++) {
            let v = patch_vals[lid * c4n + c4];
            s += dot(v, v);
        }
        patch_norm[lid] = max(sqrt(s), 1e-12);
    }
    workgroupBarrier();
    for (var e = lid; e < kk * c4n; e += 32u) {
        patch_vals[e] = patch_vals[e] / patch_norm[e / c4n];
    }
    workgroupBarrier();
    let m2 = 2u * p.m;
    for (var j = lid; j < m2; j += 32u) {
        var o = wts[p.o_b0 + j];
        let row = p.o_w0 / 4u + j * kk * c4n;
        for (var e = 0u; e < kk * c4n; e++) {
            o += dot(wts4[row + e], patch_vals[e]);
        }
        hidden[j] = selu(o);
    }
    workgroupBarrier();
    for (var j = lid; j < m2; j += 32u) {
        var o = wts[p.o_b1 + j];
        for (var i = 0u; i < m2; i++) {
            o += wts[p.o_w1 + j * m2 + i] * hidden[i];
        }
        offsets[n * m2 + j] = clamp(o, -p.max_offset, p.max_offset);
    }
}

// Where sample s of keypoint n reads, in pixels: grid_sample's unnormalisation of
// 2·pos/(w − 1, h − 1) − 1, as the official code goes through [−1, 1].
fn sample_px(n: u32, s: u32) -> vec2<f32> {
    let m2 = 2u * p.m;
    let pos = keypoint_px(n) + vec2<f32>(offsets[n * m2 + s], offsets[n * m2 + p.m + s]);
    let wh = vec2<f32>(f32(p.w - 1u), f32(p.h - 1u));
    let g = 2.0 * pos / wh - 1.0;
    return (g + 1.0) / 2.0 * wh;
}

fn corner_of(at: vec2<f32>, c: u32) -> vec2<i32> {
    return vec2<i32>(floor(at)) + vec2<i32>(i32(c & 1u), i32(c >> 1u));
}

fn inside(q: vec2<i32>) -> bool {
    return q.x >= 0 && q.y >= 0 && q.x < i32(p.w) && q.y < i32(p.h);
}

var<workgroup> corner_norm: array<f32, 128>; // 4M for M = 32

@compute @workgroup_size(128, 1, 1)
fn sample(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let n = p.kp0 + wg.x;
    if (n >= keypoint_count(lid)) {
        return;
    }
    if (lid < 4u * p.m) {
        let q = corner_of(sample_px(n, lid / 4u), lid % 4u);
        corner_norm[lid] = select(1.0, norm_at(u32(q.x), u32(q.y)), inside(q));
    }
    workgroupBarrier();
    // Invocation (group g, channels c4): the samples g, g + groups, ...
    let c4n = p.dim / 4u;
    let c4 = lid % c4n;
    let groups = 128u / c4n;
    for (var s = lid / c4n; s < p.m; s += groups) {
        let at = sample_px(n, s);
        let f = at - floor(at);
        // grid_sample's weights: nw, ne, sw, se.
        let wk = vec4<f32>((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
        var v = vec4<f32>(0.0);
        for (var k = 0u; k < 4u; k++) {
            let q = corner_of(at, k);
            if (inside(q)) {
                v += feature4(c4, u32(q.x), u32(q.y)) / corner_norm[4u * s + k] * wk[k];
            }
        }
        samples[((n - p.kp0) * p.m + s) * c4n + c4] = v;
    }
}

// samples → SELU(sf_conv(samples)) cannot go in place (every output reads the whole
// sample), so transform writes the upper half of the scratch: rows chunk·M onwards. An
// invocation owns 8 sample rows × 8 output channels: per 4 input channels, 8 vec4 loads of
// samples and 8 of weights feed 256 FMAs.
@compute @workgroup_size(64, 1, 1)
fn transform(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c4n = p.dim / 4u;
    let o8n = c4n / 2u;
    let row = (gid.x / o8n) * 8u; // first of 8 (local keypoint, sample) rows
    let o4 = (gid.x % o8n) * 2u;
    let n = p.kp0 + row / p.m;
    if (row >= p.chunk * p.m || n >= state[3]) {
        return;
    }
    var a = array<vec4<f32>, 8>();
    var b = array<vec4<f32>, 8>();
    let wsf = p.o_sf / 4u + o4;
    for (var c4 = 0u; c4 < c4n; c4++) {
        let w = wsf + 4u * c4 * c4n;
        let wa = array<vec4<f32>, 4>(wts4[w], wts4[w + c4n], wts4[w + 2u * c4n], wts4[w + 3u * c4n]);
        let wb = array<vec4<f32>, 4>(wts4[w + 1u], wts4[w + c4n + 1u], wts4[w + 2u * c4n + 1u], wts4[w + 3u * c4n + 1u]);
        rows8(&a, &b, row * c4n + c4, c4n, wa, wb);
    }
    let out = (p.chunk * p.m + row) * c4n + o4;
    for (var r = 0u; r < 8u; r++) {
        samples[out + r * c4n] = selu4(a[r]);
        samples[out + r * c4n + 1u] = selu4(b[r]);
    }
}

// 8 rows (vec4 `at`, `stride` apart) of 4 input channels into two groups of 4 outputs.
fn rows8(a: ptr<function, array<vec4<f32>, 8>>, b: ptr<function, array<vec4<f32>, 8>>, at: u32, stride: u32,
         wa: array<vec4<f32>, 4>, wb: array<vec4<f32>, 4>) {
    let v0 = samples[at];
    let v1 = samples[at + stride];
    let v2 = samples[at + 2u * stride];
    let v3 = samples[at + 3u * stride];
    let v4 = samples[at + 4u * stride];
    let v5 = samples[at + 5u * stride];
    let v6 = samples[at + 6u * stride];
    let v7 = samples[at + 7u * stride];
    (*a)[0] += mix4(v0, wa[0], wa[1], wa[2], wa[3]);
    (*a)[1] += mix4(v1, wa[0], wa[1], wa[2], wa[3]);
    (*a)[2] += mix4(v2, wa[0], wa[1], wa[2], wa[3]);
    (*a)[3] += mix4(v3, wa[0], wa[1], wa[2], wa[3]);
    (*a)[4] += mix4(v4, wa[0], wa[1], wa[2], wa[3]);
    (*a)[5] += mix4(v5, wa[0], wa[1], wa[2], wa[3]);
    (*a)[6] += mix4(v6, wa[0], wa[1], wa[2], wa[3]);
    (*a)[7] += mix4(v7, wa[0], wa[1], wa[2], wa[3]);
    (*b)[0] += mix4(v0, wb[0], wb[1], wb[2], wb[3]);
    (*b)[1] += mix4(v1, wb[0], wb[1], wb[2], wb[3]);
    (*b)[2] += mix4(v2, wb[0], wb[1], wb[2], wb[3]);
    (*b)[3] += mix4(v3, wb[0], wb[1], wb[2], wb[3]);
    (*b)[4] += mix4(v4, wb[0], wb[1], wb[2], wb[3]);
    (*b)[5] += mix4(v5, wb[0], wb[1], wb[2], wb[3]);
    (*b)[6] += mix4(v6, wb[0], wb[1], wb[2], wb[3]);
    (*b)[7] += mix4(v7, wb[0], wb[1], wb[2], wb[3]);
}

// v · [w0; w1; w2; w3]: 4 input channels into 4 outputs.
fn mix4(v: vec4<f32>, w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>, w3: vec4<f32>) -> vec4<f32> {
    return v.x * w0 + v.y * w1 + v.z * w2 + v.w * w3;
}

fn selu4(v: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(selu(v.x), selu(v.y), selu(v.z), selu(v.w));
}

// 4 keypoints per workgroup, 4 output channels per invocation: per (sample, 4 channels),
// 4 vec4 of agg_weights and 4 of transformed samples feed 64 FMAs.
var<workgroup> sq: array<vec4<f32>, 32>;
var<workgroup> norms: vec4<f32>;

@compute @workgroup_size(32, 1, 1)
fn describe(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let n0 = p.kp0 + 4u * wg.x;
    let count = keypoint_count(lid);
    if (n0 >= count) {
        return;
    }
    let c4n = p.dim / 4u;
    let o4 = min(lid, c4n - 1u);
    // The rows of keypoints n0 .. n0 + 3 (the chunk's scratch holds whole multiples of 4).
    let stride = p.m * c4n;
    let base = (p.chunk * p.m + (n0 - p.kp0) * p.m) * c4n;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    let agg = p.o_agg / 4u + o4;
    for (var e4 = 0u; e4 < stride; e4++) {
        // Row e = 4·e4 + i of agg_weights viewed as [M·C][C].
        let w0 = wts4[agg + (4u * e4) * c4n];
        let w1 = wts4[agg + (4u * e4 + 1u) * c4n];
        let w2 = wts4[agg + (4u * e4 + 2u) * c4n];
        let w3 = wts4[agg + (4u * e4 + 3u) * c4n];
        a0 += mix4(samples[base + e4], w0, w1, w2, w3);
        a1 += mix4(samples[base + stride + e4], w0, w1, w2, w3);
        a2 += mix4(samples[base + 2u * stride + e4], w0, w1, w2, w3);
        a3 += mix4(samples[base + 3u * stride + e4], w0, w1, w2, w3);
    }
    let live = lid < c4n;
    sq[lid] = select(vec4<f32>(0.0), vec4<f32>(dot(a0, a0), dot(a1, a1), dot(a2, a2), dot(a3, a3)), live);
    workgroupBarrier();
    if (lid == 0u) {
        var s = vec4<f32>(0.0);
        for (var i = 0u; i < 32u; i++) {
            s += sq[i];
        }
        norms = max(sqrt(s), vec4<f32>(1e-12));
    }
    workgroupBarrier();
    if (!live) {
        return;
    }
    let nv = norms;
    let accs = array<vec4<f32>, 4>(a0 / nv.x, a1 / nv.y, a2 / nv.z, a3 / nv.w);
    for (var i = 0u; i < 4u; i++) {
        let n = n0 + i;
        if (n < count) {
            let v = accs[i];
            let at = n * p.dim + 4u * o4;
            desc[at] = v.x;
            desc[at + 1u] = v.y;
            desc[at + 2u] = v.z;
            desc[at + 3u] = v.w;
        }
    }
}
