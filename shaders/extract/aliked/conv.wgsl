// The 3×3 (padding 1, zeros outside) and 1×1 convolutions of ALIKED (blocks, aggregation,
// score head; the deformable blocks' 1×1 over their sampled columns, see deform.wgsl), with
// BatchNorm folded into weights and bias at load, and the epilogue each needs: an optional
// residual add (ResBlock's identity), then SELU or sigmoid (or ReLU: SuperPoint's VGG
// encoder and heads run here too).
//
// Planes are dense, [c][h][w] (or [h][w][c], the aggregated levels SDDH reads as vec4). Weights are [cin][taps][cout4] vec4 (output channels
// innermost, padded to 4), so a deformable conv's columns [cin·9 + tap] read the 3×3 layout
// as a 1×1 over cin·9 planes. An invocation owns 8 pixels of a row × 8 output channels:
// per input row, 10 loads and 6 weight vec4s feed 48 vec4 FMAs (lavapipe runs at the pace
// of its loads). conv3x3_x16 owns 16 pixels, so each weight vec4 feeds twice the FMAs.

struct Params {
    w: u32,        // plane size (input = output)
    h: u32,
    cin: u32,      // input planes
    cout: u32,     // output channels
    cout4: u32,    // ceil(cout / 4): weight row width in vec4
    tiles_x: u32,  // ceil(w / 8)
    act: u32,      // 0 none, 1 SELU, 2 sigmoid, 3 ReLU (SuperPoint)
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
    } else if (p.act == 3u) {
        r = max(r, 0.0);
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

// 8 pixels × the vec4 groups g0 and, with `two`, g0 + 1 of output channels. `two` is a
// constant of each entry point (the compiler drops the other branch).
fn conv3x3_groups(gid: vec3<u32>, g0: u32, two: bool) {
    if (gid.x >= p.tiles_x || gid.y >= p.h) {
        return;
    }
    let x0 = gid.x * 8u;
    let y = gid.y;
    let g1 = g0 + 1u;
    let s = p.cout4;
    var a = array<vec4<f32>, 8>();
    var b = array<vec4<f32>, 8>();
    for (var ci = 0u; ci < p.cin; ci++) {
        for (var ky = 0u; ky < 3u; ky++) {
            let yy = y + ky;
            if (yy < 1u || yy > p.h) {
                continue;
            }
            let r = row10(ci, i32(x0), yy - 1u);
            let at = (ci * 9u + ky * 3u) * s;
            taps3(&a, r, weight(at + g0, g0), weight(at + s + g0, g0), weight(at + 2u * s + g0, g0));
            if (two) {
                taps3(&b, r, weight(at + g1, g1), weight(at + s + g1, g1), weight(at + 2u * s + g1, g1));
            }
        }
    }
    store(g0, x0, y, a);
    if (two) {
        store(g1, x0, y, b);
    }
}

// 8 pixels × 8 output channels (two vec4 groups): per input row, one row load feeds both.
@compute @workgroup_size(8, 8, 1)
fn conv3x3(@builtin(global_invocation_id) gid: vec3<u32>) {
    conv3x3_groups(gid, gid.z * 2u, true);
}

// One group: the score head's 4- and 1-channel layers, where a second would be zeros.
@compute @workgroup_size(8, 8, 1)
fn conv3x3_c4(@builtin(global_invocation_id) gid: vec3<u32>) {
    conv3x3_groups(gid, gid.z, false);
}

// 16 pixels (two tiles of 8) × 8 output channels: each weight load feeds twice the FMAs of
// conv3x3, for SuperPoint's wide layers; the same sums in the same order.
@compute @workgroup_size(8, 8, 1)
fn conv3x3_x16(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x * 2u >= p.tiles_x || gid.y >= p.h) {
        return;
    }
    let x0 = gid.x * 16u;
    let y = gid.y;
    let g0 = gid.z * 2u;
    let g1 = g0 + 1u;
    let s = p.cout4;
    var a = array<vec4<f32>, 8>();
    var b = array<vec4<f32>, 8>();
    var c = array<vec4<f32>, 8>();
    var d = array<vec4<f32>, 8>();
    for (var ci = 0u; ci < p.cin; ci++) {
        for (var ky = 0u; ky < 3u; ky++) {
            let yy = y + ky;
            if (yy < 1u || yy > p.h) {
                continue;
            }
            let r0 = row10(ci, i32(x0), yy - 1u);
            let r1 = row10(ci, i32(x0) + 8, yy - 1u);
            let at = (ci * 9u + ky * 3u) * s;
            let w00 = weight(at + g0, g0);
            let w01 = weight(at + s + g0, g0);
            let w02 = weight(at + 2u * s + g0, g0);
            let w10 = weight(at + g1, g1);
            let w11 = weight(at + s + g1, g1);
            let w12 = weight(at + 2u * s + g1, g1);
            taps3(&a, r0, w00, w01, w02);
            taps3(&b, r0, w10, w11, w12);
            taps3(&c, r1, w00, w01, w02);
            taps3(&d, r1, w10, w11, w12);
        }
    }
    store(g0, x0, y, a);
    store(g1, x0, y, b);
    store(g0, x0 + 8u, y, c);
    store(g1, x0 + 8u, y, d);
}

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
