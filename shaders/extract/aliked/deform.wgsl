// The sampling half of a deformable 3×3 convolution (torchvision.ops.deform_conv2d, stride 1,
// padding 1, one offset group, no mask), as ALIKED's DeformableConv2d calls it: the offsets,
// clamped to ±max(h, w)/4, move each tap; the input is read bilinearly there, zero outside
// the image. The result is torchvision's column matrix, planes [cin·9 + tap][h][w]; the
// regular weights then apply as a 1×1 over those planes (conv.wgsl).
//
// Offsets are [18][h][w]: tap t = 3·ky + kx moves by (dy, dx) = channels (2t, 2t + 1).

struct Params {
    w: u32,
    h: u32,
    cin: u32,
    max_offset: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> inp: array<f32>;
@group(0) @binding(2) var<storage, read> offsets: array<f32>;
@group(0) @binding(3) var<storage, read_write> cols: array<f32>;

fn at(c: u32, x: i32, y: i32) -> f32 {
    return inp[(c * p.h + u32(y)) * p.w + u32(x)];
}

// torchvision's bilinear_interpolate: 0 unless −1 < y < h and −1 < x < w; corners outside
// the image count as 0.
fn bilinear(c: u32, y: f32, x: f32) -> f32 {
    let h = i32(p.h);
    let w = i32(p.w);
    if (y <= -1.0 || f32(h) <= y || x <= -1.0 || f32(w) <= x) {
        return 0.0;
    }
    let y_low = i32(floor(y));
    let x_low = i32(floor(x));
    let y_high = y_low + 1;
    let x_high = x_low + 1;
    let ly = y - f32(y_low);
    let lx = x - f32(x_low);
    let hy = 1.0 - ly;
    let hx = 1.0 - lx;
    var v1 = 0.0;
    if (y_low >= 0 && x_low >= 0) {
        v1 = at(c, x_low, y_low);
    }
    var v2 = 0.0;
    if (y_low >= 0 && x_high <= w - 1) {
        v2 = at(c, x_high, y_low);
    }
    var v3 = 0.0;
    if (y_high <= h - 1 && x_low >= 0) {
        v3 = at(c, x_low, y_high);
    }
    var v4 = 0.0;
    if (y_high <= h - 1 && x_high <= w - 1) {
        v4 = at(c, x_high, y_high);
    }
    return hy * hx * v1 + hy * lx * v2 + ly * hx * v3 + ly * lx * v4;
}

@compute @workgroup_size(8, 8, 1)
fn sample(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h || c >= p.cin) {
        return;
    }
    let plane = p.w * p.h;
    let px = y * p.w + x;
    for (var t = 0u; t < 9u; t++) {
        let dy = clamp(offsets[(2u * t) * plane + px], -p.max_offset, p.max_offset);
        let dx = clamp(offsets[(2u * t + 1u) * plane + px], -p.max_offset, p.max_offset);
        let sy = f32(y) - 1.0 + f32(t / 3u) + dy;
        let sx = f32(x) - 1.0 + f32(t % 3u) + dx;
        cols[(c * 9u + t) * plane + px] = bilinear(c, sy, sx);
    }
}
