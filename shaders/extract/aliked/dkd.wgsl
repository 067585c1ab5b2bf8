// ALIKED's keypoint detection (DKD in the authors' aliked.py) on the score map, without
// reading it back:
// - peaks, suppress, grow: simple_nms, the SuperPoint-style NMS: maxima of the
//   (2r + 1)² window (ties all kept), then twice: suppress the window around every
//   maximum, and keep the maxima of what is left outside the suppressed area;
// - candidates: maxima off the border (r pixels; SuperPoint's remove_borders) strictly
//   above the threshold become keys of shared/topk; when none is, the official fallback:
//   above the score map's mean (mean, then candidates again; SuperPoint has none);
// - the shared top-k selection (select_byte, hist_byte, count, scan, emit): at most
//   n_limit, in raster order (ties at the cut: raster order);
// - order: when more candidates than n_limit passed, the kept are listed by score,
//   highest first, as the official sort does (ties: raster order; torch's sort does not
//   promise one);
// - refine: the soft-argmax in the (2r + 1)² window (temperature 0.1, zeros outside the
//   map), the keypoint's score sampled bilinearly there (grid_sample, align_corners=True),
//   the keypoint in [−1, 1] for SDDH, and in the original image's pixels,
//   (k + 0.5) / scale − 0.5 (LightGlue's Extractor).

struct Params {
    w: u32,           // score map (the image, cropped from the padded network output)
    h: u32,
    stride: u32,      // score map layout: pixel (x, y) at offset + y·stride + x
    offset: u32,
    radius: u32,
    threshold: f32,   // strictly above
    max_k: u32,       // n_limit
    shift: u32,       // radix pass
    segs_x: u32,
    n_segs: u32,
    cand_cap: u32,
    fallback: u32,    // candidates: 1 for the mean-threshold pass
    sx: f32,          // resized / original width
    sy: f32,
    border: u32,      // candidates: pixels off each edge
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> heat: array<f32>;
@group(0) @binding(2) var<storage, read_write> keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> cand: array<u32>;
@group(0) @binding(4) var<storage, read_write> hist: array<atomic<u32>, 256>;
@group(0) @binding(5) var<storage, read_write> state: array<atomic<u32>, 8>;
@group(0) @binding(6) var<storage, read_write> seg: array<u32>;
@group(0) @binding(7) var<storage, read_write> index: array<u32>;
@group(0) @binding(8) var<storage, read_write> scores: array<f32>;
@group(0) @binding(9) var<storage, read_write> mask: array<u32>;
@group(0) @binding(10) var<storage, read_write> supp: array<u32>;
@group(0) @binding(11) var<storage, read_write> supp_scores: array<f32>;
@group(0) @binding(12) var<storage, read_write> mean: array<f32>;
@group(0) @binding(13) var<storage, read_write> sorted: array<u32>;
@group(0) @binding(14) var<storage, read_write> kpts: array<vec2<f32>>;
@group(0) @binding(15) var<storage, read_write> kpts_norm: array<vec2<f32>>;
@group(0) @binding(16) var<storage, read_write> kscores: array<f32>;

fn heat_at(x: u32, y: u32) -> f32 {
    return heat[p.offset + y * p.stride + x];
}

#import shared/scan
#import shared/topk

// The window around (x, y), clipped to the map (max_pool2d pads with −inf).
fn window(x: u32, y: u32) -> vec4<u32> {
    let r = p.radius;
    return vec4<u32>(select(0u, x - r, x >= r), select(0u, y - r, y >= r),
                     min(x + r, p.w - 1u), min(y + r, p.h - 1u));
}

@compute @workgroup_size(8, 8, 1)
fn peaks(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let v = heat_at(x, y);
    let r = window(x, y);
    var m = v;
    for (var yy = r.y; yy <= r.w; yy++) {
        for (var xx = r.x; xx <= r.z; xx++) {
            m = max(m, heat_at(xx, yy));
        }
    }
    mask[y * p.w + x] = u32(v == m);
}

@compute @workgroup_size(8, 8, 1)
fn suppress(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let r = window(x, y);
    var any = 0u;
    for (var yy = r.y; yy <= r.w; yy++) {
        for (var xx = r.x; xx <= r.z; xx++) {
            any |= mask[yy * p.w + xx];
        }
    }
    supp[y * p.w + x] = any;
    supp_scores[y * p.w + x] = select(heat_at(x, y), 0.0, any != 0u);
}

@compute @workgroup_size(8, 8, 1)
fn grow(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    let i = y * p.w + x;
    if (supp[i] != 0u) {
        return;
    }
    let v = supp_scores[i];
    let r = window(x, y);
    var m = v;
    for (var yy = r.y; yy <= r.w; yy++) {
        for (var xx = r.x; xx <= r.z; xx++) {
            m = max(m, supp_scores[yy * p.w + xx]);
        }
    }
    if (v == m) {
        mask[i] = 1u;
    }
}

// The score map's mean (one workgroup), for the fallback threshold, and whether the
// fallback runs: mean[1] = 1 when the first candidates pass found none. candidates reads
// that flag, not state[0], which its own fallback pass increments (a later workgroup would
// see the first fallback candidates and stop).
var<workgroup> partial: array<f32, 256>;

@compute @workgroup_size(256, 1, 1)
fn mean_score(@builtin(local_invocation_id) lid: vec3<u32>) {
    let n = p.w * p.h;
    var s = 0.0;
    for (var i = lid.x; i < n; i += 256u) {
        s += heat_at(i % p.w, i / p.w);
    }
    partial[lid.x] = s;
    workgroupBarrier();
    for (var off = 128u; off > 0u; off /= 2u) {
        if (lid.x < off) {
            partial[lid.x] += partial[lid.x + off];
        }
        workgroupBarrier();
    }
    if (lid.x == 0u) {
        mean[0] = partial[0] / f32(n);
        mean[1] = select(0.0, 1.0, atomicLoad(&state[0]) == 0u);
    }
}

@compute @workgroup_size(8, 8, 1)
fn candidates(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    if (p.fallback == 1u && mean[1] == 0.0) {
        return;
    }
    let th = select(p.threshold, mean[0], p.fallback == 1u);
    let r = p.border;
    let inside = x >= r && y >= r && x + r < p.w && y + r < p.h;
    let v = select(0.0, heat_at(x, y), inside && mask[y * p.w + x] != 0u);
    var key = 0u;
    if (v > th) {
        key = add_candidate(v);
    }
    keys[y * p.w + x] = key;
}

// Rank of kept keypoint i by score, highest first (ties in raster order), when the official
// code sorts; else its raster position.
@compute @workgroup_size(64, 1, 1)
fn order(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let k = atomicLoad(&state[3]);
    if (i >= k) {
        return;
    }
    if (min(atomicLoad(&state[0]), p.cand_cap) <= p.max_k) {
        sorted[i] = index[i];
        return;
    }
    let s = scores[i];
    var rank = 0u;
    for (var j = 0u; j < k; j++) {
        let t = scores[j];
        rank += u32(t > s || (t == s && j < i));
    }
    sorted[rank] = index[i];
}

// grid_sample(bilinear, zeros, align_corners=True) of the score map at pixel (ix, iy).
fn sample_score(ix: f32, iy: f32) -> f32 {
    let x0 = floor(ix);
    let y0 = floor(iy);
    let fx = ix - x0;
    let fy = iy - y0;
    var v = 0.0;
    let corners = array<vec2<f32>, 4>(vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 1.0));
    for (var c = 0u; c < 4u; c++) {
        let cx = x0 + corners[c].x;
        let cy = y0 + corners[c].y;
        let wx = select(1.0 - fx, fx, corners[c].x > 0.5);
        let wy = select(1.0 - fy, fy, corners[c].y > 0.5);
        if (cx >= 0.0 && cy >= 0.0 && cx < f32(p.w) && cy < f32(p.h)) {
            v += heat_at(u32(cx), u32(cy)) * (wx * wy);
        }
    }
    return v;
}

@compute @workgroup_size(64, 1, 1)
fn refine(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= atomicLoad(&state[3])) {
        return;
    }
    let idx = sorted[i];
    let x = idx % p.w;
    let y = idx / p.w;
    let r = i32(p.radius);
    let side = 2 * r + 1;
    var m = -1e30;
    for (var k = 0; k < side * side; k++) {
        m = max(m, window_score(x, y, k % side - r, k / side - r));
    }
    var sum = 0.0;
    var acc = vec2<f32>(0.0);
    for (var k = 0; k < side * side; k++) {
        let dx = k % side - r;
        let dy = k / side - r;
        let e = exp((window_score(x, y, dx, dy) - m) / 0.1);
        acc += e * vec2<f32>(f32(dx), f32(dy));
        sum += e;
    }
    let xy = vec2<f32>(f32(x), f32(y)) + acc / sum;
    let wh = vec2<f32>(f32(p.w - 1u), f32(p.h - 1u));
    let kn = xy / wh * 2.0 - 1.0;
    kpts_norm[i] = kn;
    let g = (kn + 1.0) / 2.0 * wh;
    kscores[i] = sample_score(g.x, g.y);
    let k = wh * (kn + 1.0) / 2.0;
    kpts[i] = vec2<f32>((k.x + 0.5) / p.sx - 0.5, (k.y + 0.5) / p.sy - 0.5);
}

// The score at (x + dx, y + dy), 0 outside the map (nn.Unfold's zero padding).
fn window_score(x: u32, y: u32, dx: i32, dy: i32) -> f32 {
    let xx = i32(x) + dx;
    let yy = i32(y) + dy;
    if (xx < 0 || yy < 0 || xx >= i32(p.w) || yy >= i32(p.h)) {
        return 0.0;
    }
    return heat_at(u32(xx), u32(yy));
}
