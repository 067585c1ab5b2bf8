// The U-Net's glue between convolutions (kornia/feature/disk/_unets/blocks.py):
// - pool:      F.avg_pool2d(x, 2) (ThinUnetDownBlock, before its conv block)
// - upsample:  F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
//              (ThinUnetUpBlock; the skip is concatenated after it, as a channel list)
// - stats, normalize: InstanceNorm2d (no affine, biased variance) then PReLU per channel,
//              in place, before each conv but the first.
//
// Planes have the convolution layout (see conv.wgsl): pixel (x, y) of channel c at
// c·plane + (y + 2)·stride + x + 2; only the w × h interior is read or written.
// The z workgroup index is the channel within the dispatch.

struct Params {
    w: u32,          // interior of the planes written (pool, upsample) or normalised
    h: u32,
    stride: u32,
    plane: u32,
    src_w: u32,      // interior of the source planes
    src_h: u32,
    src_stride: u32,
    src_plane: u32,
    src_c0: u32,     // source plane of the dispatch's channel 0
    dst_c0: u32,     // destination plane of the dispatch's channel 0
    stat_c0: u32,    // statistics / PReLU slot of the dispatch's channel 0
    eps: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> alpha: array<f32>;
@group(0) @binding(3) var<storage, read_write> moments: array<f32>;
// The planes written: by pool and upsample as floats, by stats and normalize as vec4 (whole
// vec4s of the padded rows, masked to the interior).
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;
@group(0) @binding(5) var<storage, read_write> dst4: array<vec4<f32>>;

fn src_at(c: u32, x: u32, y: u32) -> f32 {
    return src[(p.src_c0 + c) * p.src_plane + (y + 2u) * p.src_stride + x + 2u];
}

fn dst_index(c: u32, x: u32, y: u32) -> u32 {
    return (p.dst_c0 + c) * p.plane + (y + 2u) * p.stride + x + 2u;
}

@compute @workgroup_size(8, 8, 1)
fn pool(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let c = gid.z;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let s = src_at(c, 2u * x, 2u * y) + src_at(c, 2u * x + 1u, 2u * y) + src_at(c, 2u * x, 2u * y + 1u)
        + src_at(c, 2u * x + 1u, 2u * y + 1u);
    dst[dst_index(c, x, y)] = s * 0.25;
}

// ×2 bilinear, align_corners=False: output 2i is 0.25·in[i − 1] + 0.75·in[i] (in[0] at i = 0),
// output 2i + 1 is 0.75·in[i] + 0.25·in[i + 1] (in[i] at the end), written in PyTorch's form
// (1 − λ)·a + λ·b. One invocation writes the 2×2 outputs of input pixel (i, j).
@compute @workgroup_size(8, 8, 1)
fn upsample(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let j = gid.y;
    let c = gid.z;
    if (i >= p.src_w || j >= p.src_h) {
        return;
    }
    let x0 = max(i, 1u) - 1u;
    let x2 = min(i + 1u, p.src_w - 1u);
    let y0 = max(j, 1u) - 1u;
    let y2 = min(j + 1u, p.src_h - 1u);
    // Weight of the second sample for the even and the odd output.
    let le = select(0.75, 0.0, i == 0u);
    let lo = 0.25;
    let me = select(0.75, 0.0, j == 0u);
    let mo = 0.25;
    let r0 = vec3<f32>(src_at(c, x0, y0), src_at(c, i, y0), src_at(c, x2, y0));
    let r1 = vec3<f32>(src_at(c, x0, j), src_at(c, i, j), src_at(c, x2, j));
    let r2 = vec3<f32>(src_at(c, x0, y2), src_at(c, i, y2), src_at(c, x2, y2));
    // Horizontal: even output from columns (0, 1), odd from (1, 2).
    let e0 = (1.0 - le) * r0.x + le * r0.y;
    let o0 = (1.0 - lo) * r0.y + lo * r0.z;
    let e1 = (1.0 - le) * r1.x + le * r1.y;
    let o1 = (1.0 - lo) * r1.y + lo * r1.z;
    let e2 = (1.0 - le) * r2.x + le * r2.y;
    let o2 = (1.0 - lo) * r2.y + lo * r2.z;
    let x = 2u * i;
    let y = 2u * j;
    dst[dst_index(c, x, y)] = (1.0 - me) * e0 + me * e1;
    dst[dst_index(c, x + 1u, y)] = (1.0 - me) * o0 + me * o1;
    dst[dst_index(c, x, y + 1u)] = (1.0 - mo) * e1 + mo * e2;
    dst[dst_index(c, x + 1u, y + 1u)] = (1.0 - mo) * o1 + mo * o2;
}

const WG: u32 = 256u;
var<workgroup> part: array<vec2<f32>, WG>;

// Interior mask of the vec4 at column 4q of a padded row.
fn interior(q: u32) -> vec4<bool> {
    let x = vec4<u32>(4u * q) + vec4<u32>(0u, 1u, 2u, 3u);
    return (x >= vec4<u32>(2u)) & (x < vec4<u32>(p.w + 2u));
}

// Mean and 1/sqrt(var + eps) of one channel (one workgroup per channel), reading whole
// vec4s of the padded rows. Sums are taken about the channel's first value, which keeps
// the variance accurate when the mean is large next to the spread.
@compute @workgroup_size(256, 1, 1)
fn stats(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    let c = wg.z;
    let base = (p.dst_c0 + c) * p.plane;
    let first = base + 2u * p.stride + 2u;
    let shift = dst4[first / 4u][first % 4u];
    let cols = (p.w + 5u) / 4u;
    var s = vec2<f32>(0.0);
    for (var y = 0u; y < p.h; y++) {
        let row = (base + (y + 2u) * p.stride) / 4u;
        for (var q = lid.x; q < cols; q += WG) {
            let d = select(vec4<f32>(0.0), dst4[row + q] - shift, interior(q));
            s += vec2<f32>(d.x + d.y + d.z + d.w, dot(d, d));
        }
    }
    part[lid.x] = s;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half /= 2u) {
        if (lid.x < half) {
            part[lid.x] += part[lid.x + half];
        }
        workgroupBarrier();
    }
    if (lid.x == 0u) {
        let n = f32(p.w * p.h);
        let m = part[0].x / n;
        let var_ = max(part[0].y / n - m * m, 0.0);
        moments[2u * (p.stat_c0 + c)] = shift + m;
        moments[2u * (p.stat_c0 + c) + 1u] = 1.0 / sqrt(var_ + p.eps);
    }
}

// In place, 8 rows of one vec4 column per invocation.
@compute @workgroup_size(8, 8, 1)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x;
    let y0 = gid.y * 8u;
    let c = gid.z;
    if (4u * q >= p.w + 2u || y0 >= p.h) {
        return;
    }
    let s = p.stat_c0 + c;
    let mean = moments[2u * s];
    let rstd = moments[2u * s + 1u];
    let a = alpha[s];
    let m = interior(q);
    let base = (p.dst_c0 + c) * p.plane;
    for (var y = y0; y < min(y0 + 8u, p.h); y++) {
        let i = (base + (y + 2u) * p.stride) / 4u + q;
        let v = dst4[i];
        let n = (v - mean) * rstd;
        dst4[i] = select(v, select(a * n, n, n >= vec4<f32>(0.0)), m);
    }
}
