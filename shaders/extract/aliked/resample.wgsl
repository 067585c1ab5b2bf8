// What ALIKED does around its convolutions: the input padded to a multiple of 32 by
// replication (InputPadder, centred), average pooling (nn.AvgPool2d 2 and 4; and SuperPoint's
// max pooling), and the
// aggregation of the four levels (bilinear ×2, ×8, ×32 upsampling, align_corners=True) into
// the score head's first activation.

struct Params {
    w: u32,        // output size
    h: u32,
    src_w: u32,    // pad: the image; pool: the input
    src_h: u32,
    pad_x: u32,    // pad: columns and rows added before the image
    pad_y: u32,
    src_stride: u32, // pad: the preprocessed planes' layout (DISK's activation planes)
    src_plane: u32,
    src_at: u32,   // pad: index of pixel (0, 0) in plane 0
    factor: u32,   // pool, max_pool: window side
    channels: u32,
    act: u32,      // aggregate: 1 applies SELU after the sum
    levels: array<Level, 3>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> levels: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

#import shared/math
#import shared/upsample

// Channel c of a [c][h][w] level at the full-resolution pixel whose taps are `t`; reads
// `levels`.
fn tapped(l: Level, t: Taps, c: u32) -> f32 {
    let w = l.size.x;
    let at = l.base + c * l.plane;
    let top = (1.0 - t.lx) * levels[at + t.y0 * w + t.x0] + t.lx * levels[at + t.y0 * w + t.x1];
    let bottom = (1.0 - t.lx) * levels[at + t.y1 * w + t.x0] + t.lx * levels[at + t.y1 * w + t.x1];
    return (1.0 - t.ly) * top + t.ly * bottom;
}

@compute @workgroup_size(8, 8, 1)
fn pad(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h || c >= p.channels) {
        return;
    }
    let sx = u32(clamp(i32(x) - i32(p.pad_x), 0, i32(p.src_w) - 1));
    let sy = u32(clamp(i32(y) - i32(p.pad_y), 0, i32(p.src_h) - 1));
    dst[(c * p.h + y) * p.w + x] = src[c * p.src_plane + p.src_at + sy * p.src_stride + sx];
}

@compute @workgroup_size(8, 8, 1)
fn pool(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h || c >= p.channels) {
        return;
    }
    let f = p.factor;
    var sum = 0.0;
    for (var dy = 0u; dy < f; dy++) {
        let row = (c * p.src_h + y * f + dy) * p.src_w + x * f;
        for (var dx = 0u; dx < f; dx++) {
            sum += src[row + dx];
        }
    }
    dst[(c * p.h + y) * p.w + x] = sum / f32(f * f);
}

// nn.MaxPool2d(f, f) (SuperPoint's encoder): the window's maximum, the remainder rows and
// columns dropped.
@compute @workgroup_size(8, 8, 1)
fn max_pool(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h || c >= p.channels) {
        return;
    }
    let f = p.factor;
    // The window's first tap, not a literal -f32::MAX: browsers' WGSL compilers refuse
    // -3.4028235e38 as not representable.
    var m = src[(c * p.src_h + y * f) * p.src_w + x * f];
    for (var dy = 0u; dy < f; dy++) {
        let row = (c * p.src_h + y * f + dy) * p.src_w + x * f;
        for (var dx = 0u; dx < f; dx++) {
            m = max(m, src[row + dx]);
        }
    }
    dst[(c * p.h + y) * p.w + x] = m;
}

// dst (the level-1 term, full resolution) += the three upsampled lower levels; then SELU.
// An invocation does every channel of one pixel: the taps are computed once per level.
@compute @workgroup_size(8, 8, 1)
fn aggregate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let l0 = p.levels[0];
    let l1 = p.levels[1];
    let l2 = p.levels[2];
    let t0 = upsample_taps(l0.size.x, l0.size.y, l0.scale, x, y);
    let t1 = upsample_taps(l1.size.x, l1.size.y, l1.scale, x, y);
    let t2 = upsample_taps(l2.size.x, l2.size.y, l2.scale, x, y);
    for (var c = 0u; c < p.channels; c++) {
        let at = (c * p.h + y) * p.w + x;
        var v = dst[at] + tapped(l0, t0, c) + tapped(l1, t1, c) + tapped(l2, t2, c);
        if (p.act == 1u) {
            v = selu(v);
        }
        dst[at] = v;
    }
}
