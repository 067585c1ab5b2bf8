// The 3×3 (padding 1, zeros outside) and 1×1 convolutions of ALIKED (blocks, aggregation,
// score head; the deformable blocks' 1×1 over their sampled columns, see deform.wgsl), with
// BatchNorm folded into weights and bias at load, and the epilogue each needs: an optional
// residual add (ResBlock's identity), then SELU or sigmoid.
//
// Planes are dense, [c][h][w] (or [h][w][c], the aggregated levels SDDH reads as vec4). Weights are [cin][taps][cout4] vec4 (output channels
// innermost, padded to 4), so a deformable conv's columns [cin·9 + tap] read the 3×3 layout
// as a 1×1 over cin·9 planes. Register tiles of 8 pixels × 8 output channels (and 4 rows
// for the 3×3s): lavapipe runs at the pace of its loads.

struct Params {
    w: u32,        // plane size (input = output)
    h: u32,
    cin: u32,      // input planes
    cout: u32,     // output channels
    cout4: u32,    // ceil(cout / 4): weight row width in vec4
    tiles_x: u32,  // ceil(w / 8)
    act: u32,      // 0 none, 1 SELU, 2 sigmoid
    residual: u32, // 1: add `res` (same layout as out) before the activation
    planes: u32,   // bit 0: the input is [h][w][c]; bit 1: the output is (else [c][h][w])
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> inp: array<f32>;
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> res: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

#import shared/math

fn pixel(c: u32, x: i32, y: u32) -> f32 {
    if (x < 0 || x >= i32(p.w)) {
        return 0.0;
    }
    if ((p.planes & 1u) != 0u) {
        return inp[(y * p.w + u32(x)) * p.cin + c];
    }
    return inp[(c * p.h + y) * p.w + u32(x)];
}

// Weight vec4 `at`, zeros past the last group (cout4 odd).
fn weight(at: u32, group: u32) -> vec4<f32> {
    return select(vec4<f32>(0.0), wts[at], group < p.cout4);
}

fn finish(co: u32, x: u32, y: u32, v: f32) {
    if (co >= p.cout || x >= p.w) {
        return;
    }
    var at = (co * p.h + y) * p.w + x;
    if ((p.planes & 2u) != 0u) {
        at = (y * p.w + x) * p.cout + co;
    }
    var r = v;
    if (p.residual == 1u) {
        r += res[at];
    }
    if (p.act == 1u) {
        r = selu(r);
    } else if (p.act == 2u) {
        r = sigmoid(r);
    }
    out[at] = r;
}

// Bias, then the epilogue, of one vec4 group of channels at 8 pixels (runs once per
// invocation: dynamic indexing is fine here).
fn store(g: u32, x0: u32, y: u32, acc: array<vec4<f32>, 8>) {
    if (g >= p.cout4) {
        return;
    }
    let bv = bias[g];
    for (var i = 0u; i < 8u; i++) {
        let v = acc[i] + bv;
        for (var l = 0u; l < 4u; l++) {
            finish(4u * g + l, x0 + i, y, v[l]);
        }
    }
}

// Pixels x0 − 1 .. x0 + 8 of row y of plane c (zeros outside).
fn row10(c: u32, x0: i32, y: u32) -> array<f32, 10> {
    return array<f32, 10>(pixel(c, x0 - 1, y), pixel(c, x0, y), pixel(c, x0 + 1, y), pixel(c, x0 + 2, y),
        pixel(c, x0 + 3, y), pixel(c, x0 + 4, y), pixel(c, x0 + 5, y), pixel(c, x0 + 6, y),
        pixel(c, x0 + 7, y), pixel(c, x0 + 8, y));
}

// Pixels x0 .. x0 + 7.
fn row8(c: u32, x0: i32, y: u32) -> array<f32, 8> {
    return array<f32, 8>(pixel(c, x0, y), pixel(c, x0 + 1, y), pixel(c, x0 + 2, y), pixel(c, x0 + 3, y),
        pixel(c, x0 + 4, y), pixel(c, x0 + 5, y), pixel(c, x0 + 6, y), pixel(c, x0 + 7, y));
}

// One kernel row's 3 taps for 4 channels at 8 pixels (constant indices only: registers).
fn taps3(acc: ptr<function, array<vec4<f32>, 8>>, r: array<f32, 10>, w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>) {
    (*acc)[0] += r[0] * w0 + r[1] * w1 + r[2] * w2;
    (*acc)[1] += r[1] * w0 + r[2] * w1 + r[3] * w2;
    (*acc)[2] += r[2] * w0 + r[3] * w1 + r[4] * w2;
    (*acc)[3] += r[3] * w0 + r[4] * w1 + r[5] * w2;
    (*acc)[4] += r[4] * w0 + r[5] * w1 + r[6] * w2;
    (*acc)[5] += r[5] * w0 + r[6] * w1 + r[7] * w2;
    (*acc)[6] += r[6] * w0 + r[7] * w1 + r[8] * w2;
    (*acc)[7] += r[7] * w0 + r[8] * w1 + r[9] * w2;
}

fn tap1(acc: ptr<function, array<vec4<f32>, 8>>, r: array<f32, 8>, w: vec4<f32>) {
    (*acc)[0] += r[0] * w;
    (*acc)[1] += r[1] * w;
    (*acc)[2] += r[2] * w;
    (*acc)[3] += r[3] * w;
    (*acc)[4] += r[4] * w;
    (*acc)[5] += r[5] * w;
    (*acc)[6] += r[6] * w;
    (*acc)[7] += r[7] * w;
}

// Pixels x0 − 1 .. x0 + 8 of row y (zeros for rows outside the plane).
fn row_at(c: u32, x0: i32, y: i32) -> array<f32, 10> {
    if (y < 0 || y >= i32(p.h)) {
        return array<f32, 10>();
    }
    return row10(c, x0, u32(y));
}

// The 9 taps' weights of one vec4 group of output channels for input channel ci.
fn taps9(ci: u32, g: u32) -> array<vec4<f32>, 9> {
    let s = p.cout4;
    let at = ci * 9u * s + g;
    return array<vec4<f32>, 9>(weight(at, g), weight(at + s, g), weight(at + 2u * s, g),
        weight(at + 3u * s, g), weight(at + 4u * s, g), weight(at + 5u * s, g),
        weight(at + 6u * s, g), weight(at + 7u * s, g), weight(at + 8u * s, g));
}

// Output rows y0 .. y0 + 3 of one group from input rows y0 − 1 .. y0 + 4 (r0 .. r5): each
// input row feeds the (up to 3) output rows it is a kernel row of.
fn rows4(a0: ptr<function, array<vec4<f32>, 8>>, a1: ptr<function, array<vec4<f32>, 8>>,
         a2: ptr<function, array<vec4<f32>, 8>>, a3: ptr<function, array<vec4<f32>, 8>>,
         r0: array<f32, 10>, r1: array<f32, 10>, r2: array<f32, 10>, r3: array<f32, 10>,
         r4: array<f32, 10>, r5: array<f32, 10>, w: array<vec4<f32>, 9>) {
    taps3(a0, r0, w[0], w[1], w[2]);
    taps3(a0, r1, w[3], w[4], w[5]);
    taps3(a0, r2, w[6], w[7], w[8]);
    taps3(a1, r1, w[0], w[1], w[2]);
    taps3(a1, r2, w[3], w[4], w[5]);
    taps3(a1, r3, w[6], w[7], w[8]);
    taps3(a2, r2, w[0], w[1], w[2]);
    taps3(a2, r3, w[3], w[4], w[5]);
    taps3(a2, r4, w[6], w[7], w[8]);
    taps3(a3, r3, w[0], w[1], w[2]);
    taps3(a3, r4, w[3], w[4], w[5]);
    taps3(a3, r5, w[6], w[7], w[8]);
}

fn store_rows(g: u32, x0: u32, y0: u32, a0: array<vec4<f32>, 8>, a1: array<vec4<f32>, 8>,
              a2: array<vec4<f32>, 8>, a3: array<vec4<f32>, 8>) {
    store(g, x0, y0, a0);
    if (y0 + 1u < p.h) {
        store(g, x0, y0 + 1u, a1);
    }
    if (y0 + 2u < p.h) {
        store(g, x0, y0 + 2u, a2);
    }
    if (y0 + 3u < p.h) {
        store(g, x0, y0 + 3u, a3);
    }
}

// 4 rows × 8 pixels × 8 output channels (two vec4 groups): per input channel, 6 input rows
// (60 loads) and 18 weight vec4s feed 96 vec4 FMAs; the weights, most of a one-row tile's
// loads, serve 4 rows. `conv3x3_c4`: one group, for the score head's 4- and 1-channel layers.
@compute @workgroup_size(8, 8, 1)
fn conv3x3(@builtin(global_invocation_id) gid: vec3<u32>) {
    let y0 = gid.y * 4u;
    if (gid.x >= p.tiles_x || y0 >= p.h) {
        return;
    }
    let x0 = gid.x * 8u;
    let g0 = gid.z * 2u;
    let g1 = g0 + 1u;
    var a0 = array<vec4<f32>, 8>();
    var a1 = array<vec4<f32>, 8>();
    var a2 = array<vec4<f32>, 8>();
    var a3 = array<vec4<f32>, 8>();
    var b0 = array<vec4<f32>, 8>();
    var b1 = array<vec4<f32>, 8>();
    var b2 = array<vec4<f32>, 8>();
    var b3 = array<vec4<f32>, 8>();
    let xi = i32(x0);
    let yi = i32(y0);
    for (var ci = 0u; ci < p.cin; ci++) {
        let r0 = row_at(ci, xi, yi - 1);
        let r1 = row_at(ci, xi, yi);
        let r2 = row_at(ci, xi, yi + 1);
        let r3 = row_at(ci, xi, yi + 2);
        let r4 = row_at(ci, xi, yi + 3);
        let r5 = row_at(ci, xi, yi + 4);
        rows4(&a0, &a1, &a2, &a3, r0, r1, r2, r3, r4, r5, taps9(ci, g0));
        rows4(&b0, &b1, &b2, &b3, r0, r1, r2, r3, r4, r5, taps9(ci, g1));
    }
    store_rows(g0, x0, y0, a0, a1, a2, a3);
    store_rows(g1, x0, y0, b0, b1, b2, b3);
}

@compute @workgroup_size(8, 8, 1)
fn conv3x3_c4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let y0 = gid.y * 4u;
    if (gid.x >= p.tiles_x || y0 >= p.h) {
        return;
    }
    let x0 = gid.x * 8u;
    let g = gid.z;
    var a0 = array<vec4<f32>, 8>();
    var a1 = array<vec4<f32>, 8>();
    var a2 = array<vec4<f32>, 8>();
    var a3 = array<vec4<f32>, 8>();
    let xi = i32(x0);
    let yi = i32(y0);
    for (var ci = 0u; ci < p.cin; ci++) {
        let r0 = row_at(ci, xi, yi - 1);
        let r1 = row_at(ci, xi, yi);
        let r2 = row_at(ci, xi, yi + 1);
        let r3 = row_at(ci, xi, yi + 2);
        let r4 = row_at(ci, xi, yi + 3);
        let r5 = row_at(ci, xi, yi + 4);
        rows4(&a0, &a1, &a2, &a3, r0, r1, r2, r3, r4, r5, taps9(ci, g));
    }
    store_rows(g, x0, y0, a0, a1, a2, a3);
}

// One row × 8 pixels × 8 output channels: per input channel, 8 loads and 2 weight vec4s
// feed 16 vec4 FMAs. (4 rows, as the 3×3s have, measured slower: the deformable blocks'
// columns are small planes, and a 4-row tile leaves most of their lanes idle.)
@compute @workgroup_size(8, 8, 1)
fn conv1x1(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.tiles_x || gid.y >= p.h) {
        return;
    }
    let x0 = gid.x * 8u;
    let y = gid.y;
    let g0 = gid.z * 2u;
    let g1 = g0 + 1u;
    let s = p.cout4;
    var a = array<vec4<f32>, 8>();
    var b = array<vec4<f32>, 8>();
    for (var ci = 0u; ci < p.cin; ci++) {
        let r = row8(ci, i32(x0), y);
        tap1(&a, r, weight(ci * s + g0, g0));
        tap1(&b, r, weight(ci * s + g1, g1));
    }
    store(g0, x0, y, a);
    store(g1, x0, y, b);
}
