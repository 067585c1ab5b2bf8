// The 3×3 (padding 1, zeros outside) and 1×1 convolutions of ALIKED (blocks, aggregation,
// score head; the deformable blocks' 1×1 over their sampled columns, see deform.wgsl), with
// BatchNorm folded into weights and bias at load, and the epilogue each needs: an optional
// residual add (ResBlock's identity), then SELU or sigmoid.
//
// Planes are dense, [c][h][w]. Weights are [cin][taps][cout4] vec4 (output channels
// innermost, padded to 4), so a deformable conv's columns [cin·9 + tap] read the 3×3 layout
// as a 1×1 over cin·9 planes. An invocation owns 4 pixels of a row × 8 output channels:
// per input row, 6 loads and 6 weight vec4s feed 24 vec4 FMAs (lavapipe runs at the pace
// of its loads).

struct Params {
    w: u32,        // plane size (input = output)
    h: u32,
    cin: u32,      // input planes
    cout: u32,     // output channels
    cout4: u32,    // ceil(cout / 4): weight row width in vec4
    tiles_x: u32,  // ceil(w / 4)
    act: u32,      // 0 none, 1 SELU, 2 sigmoid
    residual: u32, // 1: add `res` (same layout as out) before the activation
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
    let at = (co * p.h + y) * p.w + x;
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

// Bias, then the epilogue, of one vec4 group of channels at 4 pixels.
fn store(g: u32, x0: u32, y: u32, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, d: vec4<f32>) {
    if (g >= p.cout4) {
        return;
    }
    let bv = bias[g];
    for (var l = 0u; l < 4u; l++) {
        finish(4u * g + l, x0, y, a[l] + bv[l]);
        finish(4u * g + l, x0 + 1u, y, b[l] + bv[l]);
        finish(4u * g + l, x0 + 2u, y, c[l] + bv[l]);
        finish(4u * g + l, x0 + 3u, y, d[l] + bv[l]);
    }
}

@compute @workgroup_size(8, 8, 1)
fn conv3x3(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.tiles_x || gid.y >= p.h) {
        return;
    }
    let x0 = gid.x * 4u;
    let y = gid.y;
    let g0 = gid.z * 2u;
    let g1 = g0 + 1u;
    let s = p.cout4;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var b0 = vec4<f32>(0.0);
    var b1 = vec4<f32>(0.0);
    var b2 = vec4<f32>(0.0);
    var b3 = vec4<f32>(0.0);
    let xi = i32(x0);
    for (var ci = 0u; ci < p.cin; ci++) {
        for (var ky = 0u; ky < 3u; ky++) {
            let yy = y + ky;
            if (yy < 1u || yy > p.h) {
                continue;
            }
            let v0 = pixel(ci, xi - 1, yy - 1u);
            let v1 = pixel(ci, xi, yy - 1u);
            let v2 = pixel(ci, xi + 1, yy - 1u);
            let v3 = pixel(ci, xi + 2, yy - 1u);
            let v4 = pixel(ci, xi + 3, yy - 1u);
            let v5 = pixel(ci, xi + 4, yy - 1u);
            let at = (ci * 9u + ky * 3u) * s;
            let w0 = weight(at + g0, g0);
            let w1 = weight(at + s + g0, g0);
            let w2 = weight(at + 2u * s + g0, g0);
            let u0 = weight(at + g1, g1);
            let u1 = weight(at + s + g1, g1);
            let u2 = weight(at + 2u * s + g1, g1);
            a0 += v0 * w0 + v1 * w1 + v2 * w2;
            a1 += v1 * w0 + v2 * w1 + v3 * w2;
            a2 += v2 * w0 + v3 * w1 + v4 * w2;
            a3 += v3 * w0 + v4 * w1 + v5 * w2;
            b0 += v0 * u0 + v1 * u1 + v2 * u2;
            b1 += v1 * u0 + v2 * u1 + v3 * u2;
            b2 += v2 * u0 + v3 * u1 + v4 * u2;
            b3 += v3 * u0 + v4 * u1 + v5 * u2;
        }
    }
    store(g0, x0, y, a0, a1, a2, a3);
    store(g1, x0, y, b0, b1, b2, b3);
}

@compute @workgroup_size(8, 8, 1)
fn conv1x1(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.tiles_x || gid.y >= p.h) {
        return;
    }
    let x0 = gid.x * 4u;
    let y = gid.y;
    let g0 = gid.z * 2u;
    let g1 = g0 + 1u;
    let s = p.cout4;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    var b0 = vec4<f32>(0.0);
    var b1 = vec4<f32>(0.0);
    var b2 = vec4<f32>(0.0);
    var b3 = vec4<f32>(0.0);
    let xi = i32(x0);
    for (var ci = 0u; ci < p.cin; ci++) {
        let v0 = pixel(ci, xi, y);
        let v1 = pixel(ci, xi + 1, y);
        let v2 = pixel(ci, xi + 2, y);
        let v3 = pixel(ci, xi + 3, y);
        let w0 = weight(ci * s + g0, g0);
        let u0 = weight(ci * s + g1, g1);
        a0 += v0 * w0;
        a1 += v1 * w0;
        a2 += v2 * w0;
        a3 += v3 * w0;
        b0 += v0 * u0;
        b1 += v1 * u0;
        b2 += v2 * u0;
        b3 += v3 * u0;
    }
    store(g0, x0, y, a0, a1, a2, a3);
    store(g1, x0, y, b0, b1, b2, b3);
}
