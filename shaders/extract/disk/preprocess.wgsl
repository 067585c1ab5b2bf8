// DISK's input: RGB bytes → [0, 1] planes, resized as LightGlue's DISK wrapper does with
// kornia.geometry.transform.resize(img, side_len, side="long", antialias=True): a separable
// Gaussian blur (reflect border) when downscaling, then bilinear interpolation with
// align_corners=False (torch.nn.functional.interpolate), all in f32 as PyTorch computes it.
// The result lands in the interior of the U-Net's input planes, zero-padded to the padded
// size (right/bottom, kornia's pad_if_not_divisible).
//
// Planes are written at dst[offset + y·stride + x]; one channel per dispatch.

struct Params {
    w: u32,       // source width
    h: u32,       // source height
    ow: u32,      // destination width (the resized image)
    oh: u32,      // destination height
    stride: u32,  // destination row stride
    offset: u32,  // destination index of pixel (0, 0)
    cw: u32,      // destination region written (zeros outside ow × oh)
    ch: u32,
    channel: u32, // RGB channel (unpack)
    taps: u32,    // blur taps (odd)
    tap0: u32,    // first tap in the taps buffer
    axis: u32,    // blur: 0 horizontal, 1 vertical
    sx: f32,      // source / destination width ratio, as PyTorch's f32 scale
    sy: f32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> rgb: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<f32>;
@group(0) @binding(3) var<storage, read> taps: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

fn byte_at(i: u32) -> u32 {
    return (rgb[i / 4u] >> (8u * (i % 4u))) & 255u;
}

// Packed RGB bytes (row-major, 3 per pixel) → channel `p.channel` / 255, zeros outside w × h.
@compute @workgroup_size(8, 8, 1)
fn unpack(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.cw || y >= p.ch) {
        return;
    }
    var v = 0.0;
    if (x < p.w && y < p.h) {
        v = f32(byte_at((y * p.w + x) * 3u + p.channel)) / 255.0;
    }
    dst[p.offset + y * p.stride + x] = v;
}

// torch's "reflect" padding: the edge is not repeated.
fn reflect(i: i32, n: u32) -> u32 {
    if (n == 1u) {
        return 0u;
    }
    let period = 2 * (i32(n) - 1);
    var j = i % period;
    if (j < 0) {
        j += period;
    }
    if (j >= i32(n)) {
        j = period - j;
    }
    return u32(j);
}

// One pass of the separable blur over a dense w × h plane, along `axis`.
@compute @workgroup_size(8, 8, 1)
fn blur(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let r = i32(p.taps / 2u);
    let step = select(vec2<i32>(1, 0), vec2<i32>(0, 1), p.axis == 1u);
    var s = 0.0;
    for (var k = 0u; k < p.taps; k++) {
        let at = vec2<i32>(i32(x), i32(y)) + step * (i32(k) - r);
        s += taps[p.tap0 + k] * src[reflect(at.y, p.h) * p.w + reflect(at.x, p.w)];
    }
    dst[y * p.w + x] = s;
}

// PyTorch's source coordinate for bilinear, align_corners=False: (i0, i1, weight of i1).
fn source(d: u32, scale: f32, n: u32) -> vec3<f32> {
    let s = max(scale * (f32(d) + 0.5) - 0.5, 0.0);
    let i0 = min(u32(s), n - 1u);
    let i1 = select(i0, i0 + 1u, i0 < n - 1u);
    let l1 = clamp(s - f32(i0), 0.0, 1.0);
    return vec3<f32>(f32(i0), f32(i1), l1);
}

// Bilinear interpolation of a dense w × h plane to ow × oh, zeros outside.
@compute @workgroup_size(8, 8, 1)
fn resize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.cw || y >= p.ch) {
        return;
    }
    var v = 0.0;
    if (x < p.ow && y < p.oh) {
        let sx = source(x, p.sx, p.w);
        let sy = source(y, p.sy, p.h);
        let r0 = u32(sy.x) * p.w;
        let r1 = u32(sy.y) * p.w;
        let c0 = u32(sx.x);
        let c1 = u32(sx.y);
        let wx1 = sx.z;
        let wx0 = 1.0 - wx1;
        let wy1 = sy.z;
        let wy0 = 1.0 - wy1;
        v = wy0 * (wx0 * src[r0 + c0] + wx1 * src[r0 + c1]) + wy1 * (wx0 * src[r1 + c0] + wx1 * src[r1 + c1]);
    }
    dst[p.offset + y * p.stride + x] = v;
}
