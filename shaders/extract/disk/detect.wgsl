// Keypoint selection of kornia's DISK (feature/disk/detector.py, heatmap_to_keypoints) on
// the GPU, without reading the heatmap back:
// - nms:    strict maxima of the window (nms2d: greater than every other value of the
//           window, so plateaus give none, and never within the window's reach of the
//           border), scored above the threshold. Each maximum's score becomes an
//           order-preserving u32 key in `keys` (0 elsewhere) and joins the candidate list;
//           the histogram of the keys' top byte is gathered on the way.
// - then shared/topk.wgsl: the kept maxima in raster order (kornia lists them so), at most
//           k, ties at the cut in raster order.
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

fn heat_at(x: u32, y: u32) -> f32 {
    return heat[p.offset + y * p.stride + x];
}

#import shared/scan
#import shared/topk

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
            key = add_candidate(v);
        }
    }
    keys[y * p.w + x] = key;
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
