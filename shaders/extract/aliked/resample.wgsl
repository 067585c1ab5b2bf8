// What ALIKED does around its convolutions: the input padded to a multiple of 32 by
// replication (InputPadder, centred), average pooling (nn.AvgPool2d 2 and 4), and the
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
    factor: u32,   // pool: window side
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

// Channel c of a [c][h][w] level at full-resolution pixel (x, y); reads `levels`.
fn level_at(l: Level, c: u32, x: u32, y: u32) -> f32 {
    let t = upsample_taps(l.size.x, l.size.y, l.scale, x, y);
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

// dst (the level-1 term, full resolution) += the three upsampled lower levels; then SELU.
@compute @workgroup_size(8, 8, 1)
fn aggregate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h || c >= p.channels) {
        return;
    }
    let at = (c * p.h + y) * p.w + x;
    var v = dst[at];
    for (var l = 0u; l < 3u; l++) {
        v += level_at(p.levels[l], c, x, y);
    }
    if (p.act == 1u) {
        v = selu(v);
    }
    dst[at] = v;
}
