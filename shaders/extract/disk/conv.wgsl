// 5×5 "same" convolution with bias (torch.nn.Conv2d(cin, cout, 5, padding="same")), the
// convolution of every DISK U-Net block.
//
// Activations are planar channel planes with a zero border of 2 pixels (the conv's padding)
// and rows/columns rounded up to whole tiles, so the hot loop reads without bounds checks:
// pixel (x, y) of channel c is at c·plane + (y + 2)·stride + x + 2. A buffer holds a chunk of
// the channels (one storage binding cannot hold 80 full-resolution planes); a dispatch reads
// one input chunk and adds to (or, the first, overwrites with bias) its output chunk.
//
// Weights are [cin_total][25][cout4] vec4 (output channels innermost, padded to 4).
//
// Each invocation owns TY rows × 8 columns × 8 output channels in registers and walks the
// input channel by channel, kernel row by kernel row: 3 vec4 loads give the 12 input columns
// an output row's 8 pixels need, 2 × 5 vec4 loads the 8 channels' weights of the 5 taps.
// lavapipe turns each non-constant buffer load into a per-lane loop, so speed follows FMAs
// per load: big register tiles, no workgroup memory. (Loading each input row once for all
// the output rows it touches, with all 25 taps' weights in registers, halves the loads but
// measured no faster.)

struct Params {
    w: u32,          // output width (interior)
    h: u32,          // output height
    tiles_x: u32,    // ceil(w / TX)
    tiles: u32,      // tiles_x · ceil(h / TY)
    stride: u32,     // row stride of input and output planes, floats (multiple of 4)
    plane: u32,      // plane size, floats (multiple of 4)
    cin: u32,        // input channels in this chunk
    w_c0: u32,       // weight row of the chunk's first channel
    cout4: u32,      // weight row width, vec4
    co0: u32,        // first output channel of workgroup row 0 (multiple of 4)
    co_end: u32,     // output channels >= co_end are not written, nor those < co_lo
    out_c0: u32,     // first channel held by the output buffer
    accumulate: u32, // 1: add to the output, 0: overwrite with bias + result
    out_row: u32,    // describe: floats per descriptor row
    co_lo: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> inp: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
// describe: kept keypoints (raster indices into the w-wide image) and their count (state[3]).
@group(0) @binding(5) var<storage, read> index: array<u32>;
@group(0) @binding(6) var<storage, read> state: array<u32>;

// The register tile is written out by hand: naga bounds-checks every dynamic index and
// bounds every loop, which stops Mesa from unrolling loops over register arrays, and a
// register array indexed dynamically lives in memory, where lavapipe gathers lane by lane.
// So the hot loop indexes registers with constants only, through small functions that
// inline to straight-line code.
// TY: rows per tile of conv_c8 (4 or 8, set by the host); TX is 8.
const TY: u32 = 4u;
const TX: u32 = 8u;

// acc[2·i + h] += pixels (4h .. 4h + 3) · w[i]: one tap for 4 channels × 8 pixels.
fn tap(acc: ptr<function, array<vec4<f32>, 8>>, lo: vec4<f32>, hi: vec4<f32>, w: vec4<f32>) {
    (*acc)[0] = fma(lo, vec4<f32>(w.x), (*acc)[0]);
    (*acc)[1] = fma(hi, vec4<f32>(w.x), (*acc)[1]);
    (*acc)[2] = fma(lo, vec4<f32>(w.y), (*acc)[2]);
    (*acc)[3] = fma(hi, vec4<f32>(w.y), (*acc)[3]);
    (*acc)[4] = fma(lo, vec4<f32>(w.z), (*acc)[4]);
    (*acc)[5] = fma(hi, vec4<f32>(w.z), (*acc)[5]);
    (*acc)[6] = fma(lo, vec4<f32>(w.w), (*acc)[6]);
    (*acc)[7] = fma(hi, vec4<f32>(w.w), (*acc)[7]);
}

// The 5 taps of one kernel row: input columns x0 - 2 .. x0 + 9 are a, b, c.
fn taps(acc: ptr<function, array<vec4<f32>, 8>>, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, w: array<vec4<f32>, 5>) {
    tap(acc, a, b, w[0]);
    tap(acc, vec4<f32>(a.yzw, b.x), vec4<f32>(b.yzw, c.x), w[1]);
    tap(acc, vec4<f32>(a.zw, b.xy), vec4<f32>(b.zw, c.xy), w[2]);
    tap(acc, vec4<f32>(a.w, b.xyz), vec4<f32>(b.w, c.xyz), w[3]);
    tap(acc, b, c, w[4]);
}

// One output row, 8 channels: loads the input row at `at` (vec4 index) once.
fn row(acc0: ptr<function, array<vec4<f32>, 8>>, acc1: ptr<function, array<vec4<f32>, 8>>, at: u32,
       w0: array<vec4<f32>, 5>, w1: array<vec4<f32>, 5>) {
    let a = inp[at];
    let b = inp[at + 1u];
    let c = inp[at + 2u];
    taps(acc0, a, b, c, w0);
    taps(acc1, a, b, c, w1);
}

// Weights of one kernel row for 4 channels: vec4 index `at`, taps `cout4` apart.
fn wrow(at: u32) -> array<vec4<f32>, 5> {
    let s = p.cout4;
    return array<vec4<f32>, 5>(wts[at], wts[at + s], wts[at + 2u * s], wts[at + 3u * s], wts[at + 4u * s]);
}

fn put(ch: u32, y: u32, x: u32, v: vec4<f32>) {
    if (ch < p.co_lo || ch >= p.co_end || y >= p.h) {
        return;
    }
    let base = (ch - p.out_c0) * p.plane + (y + 2u) * p.stride + 2u;
    for (var i = 0u; i < 4u; i++) {
        if (x + i < p.w) {
            var r = v[i];
            if (p.accumulate != 0u) {
                r += out[base + x + i];
            } else {
                r += bias[ch];
            }
            out[base + x + i] = r;
        }
    }
}

#import shared/registers

// Stores one row's 8 channels × 8 pixels: a loop over the 16 vec4s rather than 16 inlined
// `put`s (see shared/registers.wgsl: 112 s to compile cold at TY = 4 on Mesa 25, 4.5 s
// now); the stores run once per tile.
fn store(acc0: ptr<function, array<vec4<f32>, 8>>, acc1: ptr<function, array<vec4<f32>, 8>>, co: u32, y: u32, x: u32) {
    for (var k = 0u; k < min(16u, arrayLength(&out)); k++) {
        let v = select(sel8(*acc0, k & 7u), sel8(*acc1, k & 7u), k >= 8u);
        put(co + k / 2u, y, x + 4u * (k & 1u), v);
    }
}

// One entry point; the host sets TY per tile: 8 rows (the large levels) or 4 (the small ones,
// more tiles to share out). Measured on lavapipe (2 cores, 96 → 64 channels at 256×192): about
// 40 GFLOP/s for both, and for 16 channels × 4 rows; 16 × 8 or 8 × 16 were slower and took
// minutes to compile.
const_assert TY == 4u || TY == 8u;

fn tile_origin(gid: u32) -> vec2<u32> {
    let t = min(gid, p.tiles - 1u);
    return vec2<u32>((t % p.tiles_x) * TX, (t / p.tiles_x) * TY);
}

// 8 channels × TY rows × 8 columns per invocation. Rows 4 .. 7 sit behind `TY == 8u`, a
// constant: the compiler drops the branch and its registers when TY is 4.
@compute @workgroup_size(64, 1, 1)
fn conv_c8(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    // No early return: lanes past the end compute the last tile and do not store.
    let o = tile_origin(gid.x);
    let co = p.co0 + wg.y * 8u;
    let s4 = p.stride / 4u;
    var a00: array<vec4<f32>, 8>;
    var a01: array<vec4<f32>, 8>;
    var a10: array<vec4<f32>, 8>;
    var a11: array<vec4<f32>, 8>;
    var a20: array<vec4<f32>, 8>;
    var a21: array<vec4<f32>, 8>;
    var a30: array<vec4<f32>, 8>;
    var a31: array<vec4<f32>, 8>;
    var a40: array<vec4<f32>, 8>;
    var a41: array<vec4<f32>, 8>;
    var a50: array<vec4<f32>, 8>;
    var a51: array<vec4<f32>, 8>;
    var a60: array<vec4<f32>, 8>;
    var a61: array<vec4<f32>, 8>;
    var a70: array<vec4<f32>, 8>;
    var a71: array<vec4<f32>, 8>;
    for (var c = 0u; c < p.cin; c++) {
        let wbase = (p.w_c0 + c) * 25u * p.cout4 + co / 4u;
        let ibase = (c * p.plane + o.y * p.stride + o.x) / 4u;
        for (var ky = 0u; ky < 5u; ky++) {
            let wb = wbase + ky * 5u * p.cout4;
            let w0 = wrow(wb);
            let w1 = wrow(wb + 1u);
            let ib = ibase + ky * s4;
            row(&a00, &a01, ib, w0, w1);
            row(&a10, &a11, ib + s4, w0, w1);
            row(&a20, &a21, ib + 2u * s4, w0, w1);
            row(&a30, &a31, ib + 3u * s4, w0, w1);
            if (TY == 8u) {
                row(&a40, &a41, ib + 4u * s4, w0, w1);
                row(&a50, &a51, ib + 5u * s4, w0, w1);
                row(&a60, &a61, ib + 6u * s4, w0, w1);
                row(&a70, &a71, ib + 7u * s4, w0, w1);
            }
        }
    }
    if (gid.x >= p.tiles) {
        return;
    }
    store(&a00, &a01, co, o.y, o.x);
    store(&a10, &a11, co, o.y + 1u, o.x);
    store(&a20, &a21, co, o.y + 2u, o.x);
    store(&a30, &a31, co, o.y + 3u, o.x);
    if (TY == 8u) {
        store(&a40, &a41, co, o.y + 4u, o.x);
        store(&a50, &a51, co, o.y + 5u, o.x);
        store(&a60, &a61, co, o.y + 6u, o.x);
        store(&a70, &a71, co, o.y + 7u, o.x);
    }
}

// One output channel (the heatmap, channel 128 of the last block): TY rows × 8 columns per
// invocation. Weights are [cin][28] (25 taps, padded to 7 vec4). Each input row is loaded
// once and feeds the up to 5 output rows it touches.

fn taps1(acc: ptr<function, array<vec4<f32>, 16>>, r: u32, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, w: array<f32, 5>) {
    let i = 2u * r;
    (*acc)[i] = fma(a, vec4<f32>(w[0]), (*acc)[i]);
    (*acc)[i + 1u] = fma(b, vec4<f32>(w[0]), (*acc)[i + 1u]);
    (*acc)[i] = fma(vec4<f32>(a.yzw, b.x), vec4<f32>(w[1]), (*acc)[i]);
    (*acc)[i + 1u] = fma(vec4<f32>(b.yzw, c.x), vec4<f32>(w[1]), (*acc)[i + 1u]);
    (*acc)[i] = fma(vec4<f32>(a.zw, b.xy), vec4<f32>(w[2]), (*acc)[i]);
    (*acc)[i + 1u] = fma(vec4<f32>(b.zw, c.xy), vec4<f32>(w[2]), (*acc)[i + 1u]);
    (*acc)[i] = fma(vec4<f32>(a.w, b.xyz), vec4<f32>(w[3]), (*acc)[i]);
    (*acc)[i + 1u] = fma(vec4<f32>(b.w, c.xyz), vec4<f32>(w[3]), (*acc)[i + 1u]);
    (*acc)[i] = fma(b, vec4<f32>(w[4]), (*acc)[i]);
    (*acc)[i + 1u] = fma(c, vec4<f32>(w[4]), (*acc)[i + 1u]);
}

// Input row j of the tile (0 .. TY + 3, a constant at every call) feeds output rows j − ky.
fn feed(acc: ptr<function, array<vec4<f32>, 16>>, j: u32, at: u32, w: array<array<f32, 5>, 5>) {
    if (j >= TY + 4u) {
        return;
    }
    let a = inp[at];
    let b = inp[at + 1u];
    let c = inp[at + 2u];
    if (j < TY) {
        taps1(acc, j, a, b, c, w[0]);
    }
    if (j >= 1u && j - 1u < TY) {
        taps1(acc, j - 1u, a, b, c, w[1]);
    }
    if (j >= 2u && j - 2u < TY) {
        taps1(acc, j - 2u, a, b, c, w[2]);
    }
    if (j >= 3u && j - 3u < TY) {
        taps1(acc, j - 3u, a, b, c, w[3]);
    }
    if (j >= 4u) {
        taps1(acc, j - 4u, a, b, c, w[4]);
    }
}

// The host runs it at TY = 4: the heatmap is one channel of 129, so its speed matters little,
// and 8 rows took 5.1 s to compile cold against 3.5 (12 input rows of loads instead of 8).
@compute @workgroup_size(64, 1, 1)
fn conv_c1(@builtin(global_invocation_id) gid: vec3<u32>) {
    let o = tile_origin(gid.x);
    let s4 = p.stride / 4u;
    var acc: array<vec4<f32>, 16>;
    for (var c = 0u; c < p.cin; c++) {
        let wb = (p.w_c0 + c) * 7u;
        let v0 = wts[wb];
        let v1 = wts[wb + 1u];
        let v2 = wts[wb + 2u];
        let v3 = wts[wb + 3u];
        let v4 = wts[wb + 4u];
        let v5 = wts[wb + 5u];
        let v6 = wts[wb + 6u];
        let w = array<array<f32, 5>, 5>(
            array<f32, 5>(v0.x, v0.y, v0.z, v0.w, v1.x),
            array<f32, 5>(v1.y, v1.z, v1.w, v2.x, v2.y),
            array<f32, 5>(v2.z, v2.w, v3.x, v3.y, v3.z),
            array<f32, 5>(v3.w, v4.x, v4.y, v4.z, v4.w),
            array<f32, 5>(v5.x, v5.y, v5.z, v5.w, v6.x),
        );
        let ib = (c * p.plane + o.y * p.stride + o.x) / 4u;
        feed(&acc, 0u, ib, w);
        feed(&acc, 1u, ib + s4, w);
        feed(&acc, 2u, ib + 2u * s4, w);
        feed(&acc, 3u, ib + 3u * s4, w);
        feed(&acc, 4u, ib + 4u * s4, w);
        feed(&acc, 5u, ib + 5u * s4, w);
        feed(&acc, 6u, ib + 6u * s4, w);
        feed(&acc, 7u, ib + 7u * s4, w);
        feed(&acc, 8u, ib + 8u * s4, w);
        feed(&acc, 9u, ib + 9u * s4, w);
        feed(&acc, 10u, ib + 10u * s4, w);
        feed(&acc, 11u, ib + 11u * s4, w);
    }
    if (gid.x >= p.tiles) {
        return;
    }
    for (var k = 0u; k < min(2u * TY, arrayLength(&out)); k++) {
        put(p.co0, o.y + k / 2u, o.x + 4u * (k & 1u), sel16(acc, k));
    }
}

// The 8 values of two vec4s, the j-th (0 .. 7).
fn pick(a: vec4<f32>, b: vec4<f32>, j: u32) -> f32 {
    let v = select(a, b, j >= 4u);
    let k = j % 4u;
    return select(select(v.x, v.y, k == 1u), select(v.z, v.w, k == 3u), k >= 2u);
}

// Weights of the 5 taps of one kernel row for 16 channels: tap t, quad q at [4t + q].
fn wtaps(at: u32) -> array<vec4<f32>, 20> {
    let s = p.cout4;
    return array<vec4<f32>, 20>(
        wts[at], wts[at + 1u], wts[at + 2u], wts[at + 3u],
        wts[at + s], wts[at + s + 1u], wts[at + s + 2u], wts[at + s + 3u],
        wts[at + 2u * s], wts[at + 2u * s + 1u], wts[at + 2u * s + 2u], wts[at + 2u * s + 3u],
        wts[at + 3u * s], wts[at + 3u * s + 1u], wts[at + 3u * s + 2u], wts[at + 3u * s + 3u],
        wts[at + 4u * s], wts[at + 4u * s + 1u], wts[at + 4u * s + 2u], wts[at + 4u * s + 3u],
    );
}

// Keypoint k's 16 channels are acc[4k .. 4k + 3]; k is a constant at every call, so the
// indices are too once inlined.
fn tap16(acc: ptr<function, array<vec4<f32>, 16>>, k: u32, v: f32, w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>, w3: vec4<f32>) {
    let i = 4u * k;
    (*acc)[i] = fma(vec4<f32>(v), w0, (*acc)[i]);
    (*acc)[i + 1u] = fma(vec4<f32>(v), w1, (*acc)[i + 1u]);
    (*acc)[i + 2u] = fma(vec4<f32>(v), w2, (*acc)[i + 2u]);
    (*acc)[i + 3u] = fma(vec4<f32>(v), w3, (*acc)[i + 3u]);
}

// One kernel row at keypoint k: the 5 inputs from float index `at` on.
fn point(acc: ptr<function, array<vec4<f32>, 16>>, k: u32, at: u32, w: array<vec4<f32>, 20>) {
    let off = at % 4u;
    let va = inp[at / 4u];
    let vb = inp[at / 4u + 1u];
    tap16(acc, k, pick(va, vb, off), w[0], w[1], w[2], w[3]);
    tap16(acc, k, pick(va, vb, off + 1u), w[4], w[5], w[6], w[7]);
    tap16(acc, k, pick(va, vb, off + 2u), w[8], w[9], w[10], w[11]);
    tap16(acc, k, pick(va, vb, off + 3u), w[12], w[13], w[14], w[15]);
    tap16(acc, k, pick(va, vb, off + 4u), w[16], w[17], w[18], w[19]);
}

// Window origin of keypoint i (clamped to the last one): pixel (x − 2, y − 2) is padded (x, y).
fn origin(i: u32, n: u32) -> u32 {
    let idx = index[min(i, n - 1u)];
    return (idx / p.w) * p.stride + idx % p.w;
}

fn put4(i: u32, n: u32, ch: u32, v: vec4<f32>) {
    if (i >= n) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        if (ch + j < p.co_end) {
            let at = i * p.out_row + ch + j;
            var r = v[j];
            if (p.accumulate != 0u) {
                r += out[at];
            } else {
                r += bias[ch + j];
            }
            out[at] = r;
        }
    }
}

// 16 output channels at 4 kept keypoints per invocation (the dense descriptors are needed
// nowhere else); the workgroup row picks the channels. Each weight load serves 4 points:
// weights are uniform across the workgroup, one load rather than one per lane, so 8 points
// saved little (the whole extraction took as long with 4) and took 4.1 s to compile cold
// against 3.1.
@compute @workgroup_size(64, 1, 1)
fn describe(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    let n = state[3];
    let i0 = gid.x * 4u;
    if (i0 >= n) {
        return;
    }
    let co = p.co0 + wg.y * 16u;
    let b0 = origin(i0, n);
    let b1 = origin(i0 + 1u, n);
    let b2 = origin(i0 + 2u, n);
    let b3 = origin(i0 + 3u, n);
    var acc: array<vec4<f32>, 16>;
    for (var c = 0u; c < p.cin; c++) {
        let wb = (p.w_c0 + c) * 25u * p.cout4 + co / 4u;
        for (var ky = 0u; ky < 5u; ky++) {
            let w = wtaps(wb + ky * 5u * p.cout4);
            let rb = c * p.plane + ky * p.stride;
            point(&acc, 0u, rb + b0, w);
            point(&acc, 1u, rb + b1, w);
            point(&acc, 2u, rb + b2, w);
            point(&acc, 3u, rb + b3, w);
        }
    }
    for (var k = 0u; k < min(16u, arrayLength(&out)); k++) {
        put4(i0 + k / 4u, n, co + 4u * (k & 3u), sel16(acc, k));
    }
}
