// Keypoint selection of kornia's DISK (feature/disk/detector.py, heatmap_to_keypoints) on
// the GPU, without reading the heatmap back:
// - nms:    strict maxima of the window (nms2d: greater than every other value of the
//           window, so plateaus give none, and never within the window's reach of the
//           border), scored above the threshold. Each maximum's score becomes an
//           order-preserving u32 key in `keys` (0 elsewhere) and joins the candidate list;
//           the histogram of the keys' top byte is gathered on the way.
// - select, hist: a radix select of the k-th largest key, one byte per pass (4 passes):
//           select finds the byte where the running count from the top reaches k, hist
//           counts the next byte among the keys sharing the prefix found so far.
// - count, scan, emit: the kept maxima in raster order (kornia lists them so): every key
//           above the k-th, then the keys equal to it in raster order until k are kept.
//           The map is cut into row segments; count counts each segment's kept and tied
//           keys, scan turns the counts into offsets, emit writes each segment's maxima.
// - finish: L2-normalises each descriptor (F.normalize, eps 1e-12) and maps its keypoint
//           back to the original image, (k + 0.5) / scale − 0.5 (LightGlue's Extractor).

struct Params {
    w: u32,          // heatmap size (the image, cropped from the padded U-Net output)
    h: u32,
    stride: u32,     // heatmap layout: pixel (x, y) at offset + y·stride + x
    offset: u32,
    before: u32,     // window: (k − 1) / 2 before the centre, k / 2 after
    after: u32,
    threshold: f32,  // scores must be strictly above
    max_k: u32,      // keypoints to keep at most
    shift: u32,      // radix pass: byte (key >> shift) & 255
    segs_x: u32,     // row segments per row
    n_segs: u32,
    cand_cap: u32,   // capacity of the candidate list
    sx: f32,         // resized / original width
    sy: f32,
    dim4: u32,       // descriptor width / 4
    _pad: u32,
}

// state: [0] candidates, [1] key prefix (the k-th key once done), [2] keys equal to it still
// to keep, [3] keypoints kept, [4] 1 once the threshold is final, [5] k.
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> heat: array<f32>;
@group(0) @binding(2) var<storage, read_write> keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> cand: array<u32>;
@group(0) @binding(4) var<storage, read_write> hist: array<atomic<u32>, 256>;
@group(0) @binding(5) var<storage, read_write> state: array<atomic<u32>, 8>;
@group(0) @binding(6) var<storage, read_write> seg: array<u32>;
@group(0) @binding(7) var<storage, read_write> index: array<u32>;
@group(0) @binding(8) var<storage, read_write> scores: array<f32>;
@group(0) @binding(9) var<storage, read_write> desc: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read_write> kpts: array<vec2<f32>>;

const SEG: u32 = 64u;

fn heat_at(x: u32, y: u32) -> f32 {
    return heat[p.offset + y * p.stride + x];
}

// Order-preserving key of a float; never 0 for a number that passes the threshold test.
fn key_of(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(~b, b | 0x80000000u, (b & 0x80000000u) == 0u);
}

@compute @workgroup_size(8, 8, 1)
fn nms(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.w || y >= p.h) {
        return;
    }
    var key = 0u;
    let v = heat_at(x, y);
    if (x >= p.before && y >= p.before && x + p.after < p.w && y + p.after < p.h && v > p.threshold) {
        var strict = true;
        for (var yy = y - p.before; yy <= y + p.after && strict; yy++) {
            for (var xx = x - p.before; xx <= x + p.after; xx++) {
                if ((xx != x || yy != y) && !(v > heat_at(xx, yy))) {
                    strict = false;
                    break;
                }
            }
        }
        if (strict) {
            key = key_of(v);
            let slot = atomicAdd(&state[0], 1u);
            if (slot < p.cand_cap) {
                cand[slot] = key;
            }
            atomicAdd(&hist[key >> 24u], 1u);
        }
    }
    keys[y * p.w + x] = key;
}

@compute @workgroup_size(1, 1, 1)
fn select_byte() {
    if (atomicLoad(&state[4]) == 1u) {
        return;
    }
    var krem = atomicLoad(&state[2]);
    if (p.shift == 24u) {
        let n = min(atomicLoad(&state[0]), p.cand_cap);
        let k = min(p.max_k, n);
        atomicStore(&state[5], k);
        if (k == n) {
            // Every maximum is kept: every key is above 0.
            atomicStore(&state[1], 0u);
            atomicStore(&state[2], 0u);
            atomicStore(&state[4], 1u);
            for (var b = 0u; b < 256u; b++) {
                atomicStore(&hist[b], 0u);
            }
            return;
        }
        krem = k;
    }
    var cum = 0u;
    var digit = 0u;
    for (var b = 0u; b < 256u; b++) {
        let bin = 255u - b;
        let c = atomicLoad(&hist[bin]);
        if (cum + c >= krem) {
            digit = bin;
            break;
        }
        cum += c;
    }
    atomicStore(&state[1], (atomicLoad(&state[1]) << 8u) | digit);
    atomicStore(&state[2], krem - cum);
    if (p.shift == 0u) {
        atomicStore(&state[4], 1u);
    }
    for (var b = 0u; b < 256u; b++) {
        atomicStore(&hist[b], 0u);
    }
}

@compute @workgroup_size(64, 1, 1)
fn hist_byte(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= min(atomicLoad(&state[0]), p.cand_cap) || atomicLoad(&state[4]) == 1u) {
        return;
    }
    let key = cand[i];
    if ((key >> (p.shift + 8u)) == atomicLoad(&state[1])) {
        atomicAdd(&hist[(key >> p.shift) & 255u], 1u);
    }
}

fn segment(s: u32) -> vec3<u32> {
    let y = s / p.segs_x;
    let x0 = (s % p.segs_x) * SEG;
    return vec3<u32>(x0, min(x0 + SEG, p.w), y);
}

@compute @workgroup_size(64, 1, 1)
fn count(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = gid.x;
    if (s >= p.n_segs) {
        return;
    }
    let r = segment(s);
    let t = atomicLoad(&state[1]);
    var above = 0u;
    var tied = 0u;
    for (var x = r.x; x < r.y; x++) {
        let k = keys[r.z * p.w + x];
        above += u32(k > t);
        tied += u32(k == t && k != 0u);
    }
    seg[2u * s] = above;
    seg[2u * s + 1u] = tied;
}

#import shared/scan

// Exclusive scan of the segments' (kept, tied) counts, one workgroup.
@compute @workgroup_size(256, 1, 1)
fn scan(@builtin(local_invocation_id) lid: vec3<u32>) {
    let per = (p.n_segs + SCAN_WG - 1u) / SCAN_WG;
    let s0 = min(lid.x * per, p.n_segs);
    let s1 = min(s0 + per, p.n_segs);
    var own = vec2<u32>(0u);
    for (var s = s0; s < s1; s++) {
        own += vec2<u32>(seg[2u * s], seg[2u * s + 1u]);
    }
    var run = workgroup_scan(lid.x, own);
    for (var s = s0; s < s1; s++) {
        let c = vec2<u32>(seg[2u * s], seg[2u * s + 1u]);
        seg[2u * s] = run.x;
        seg[2u * s + 1u] = run.y;
        run += c;
    }
    if (lid.x == SCAN_WG - 1u) {
        let total = scan_part[SCAN_WG - 1u];
        atomicStore(&state[3], total.x + min(total.y, atomicLoad(&state[2])));
    }
}

@compute @workgroup_size(64, 1, 1)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = gid.x;
    if (s >= p.n_segs) {
        return;
    }
    let r = segment(s);
    let t = atomicLoad(&state[1]);
    let krem = atomicLoad(&state[2]);
    var above = seg[2u * s];
    var tied = seg[2u * s + 1u];
    for (var x = r.x; x < r.y; x++) {
        let k = keys[r.z * p.w + x];
        var slot = 0xffffffffu;
        if (k > t) {
            slot = above + min(tied, krem);
            above += 1u;
        } else if (k == t && k != 0u) {
            if (tied < krem) {
                slot = above + tied;
            }
            tied += 1u;
        }
        if (slot != 0xffffffffu) {
            index[slot] = r.z * p.w + x;
            scores[slot] = heat_at(x, r.z);
        }
    }
}

@compute @workgroup_size(64, 1, 1)
fn finish(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= atomicLoad(&state[3])) {
        return;
    }
    let idx = index[i];
    let x = f32(idx % p.w);
    let y = f32(idx / p.w);
    kpts[i] = vec2<f32>((x + 0.5) / p.sx - 0.5, (y + 0.5) / p.sy - 0.5);
    var ss = 0.0;
    for (var j = 0u; j < p.dim4; j++) {
        let v = desc[i * p.dim4 + j];
        ss += dot(v, v);
    }
    let denom = max(sqrt(ss), 1e-12);
    for (var j = 0u; j < p.dim4; j++) {
        desc[i * p.dim4 + j] = desc[i * p.dim4 + j] / denom;
    }
}
