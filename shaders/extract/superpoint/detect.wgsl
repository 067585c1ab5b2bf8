// SuperPoint's dense scores and keypoints (the official forward):
// - cells: per 8×8 cell, the softmax of convPb's 65 logits (max subtracted, as torch's
//   softmax), the dustbin dropped, and the 64 probabilities laid out as the cell's pixels
//   (the official permute/reshape: channel 8·i + j is pixel (8x + j, 8y + i));
// - keypoints: after the shared selection (aliked/dkd.wgsl: simple_nms, border,
//   threshold, top-k, order), each kept pixel as an (x, y) keypoint in the original image's
//   pixels, (k + 0.5) / scale − 0.5 (LightGlue's Extractor), with its score.

struct Params {
    cw: u32,      // cells
    ch: u32,
    w: u32,       // score map: 8·cw × 8·ch
    sx: f32,      // resized / original width
    sy: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> logits: array<f32>;
@group(0) @binding(2) var<storage, read_write> heat: array<f32>;
@group(0) @binding(3) var<storage, read> state: array<u32>;
@group(0) @binding(4) var<storage, read> sorted: array<u32>;
@group(0) @binding(5) var<storage, read_write> kpts: array<vec2<f32>>;
@group(0) @binding(6) var<storage, read_write> kscores: array<f32>;

const LOGITS: u32 = 65u;

@compute @workgroup_size(8, 8, 1)
fn cells(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if (x >= p.cw || y >= p.ch) {
        return;
    }
    let plane = p.cw * p.ch;
    let at = y * p.cw + x;
    var m = logits[at];
    for (var c = 1u; c < LOGITS; c++) {
        m = max(m, logits[c * plane + at]);
    }
    var sum = 0.0;
    for (var c = 0u; c < LOGITS; c++) {
        sum += exp(logits[c * plane + at] - m);
    }
    for (var c = 0u; c < LOGITS - 1u; c++) {
        let px = (8u * y + c / 8u) * p.w + 8u * x + c % 8u;
        heat[px] = exp(logits[c * plane + at] - m) / sum;
    }
}

@compute @workgroup_size(64, 1, 1)
fn keypoints(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= state[3]) {
        return;
    }
    let idx = sorted[i];
    let x = f32(idx % p.w);
    let y = f32(idx / p.w);
    kscores[i] = heat[idx];
    kpts[i] = vec2<f32>((x + 0.5) / p.sx - 0.5, (y + 0.5) / p.sy - 0.5);
}
