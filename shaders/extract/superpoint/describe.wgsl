// SuperPoint's descriptors (the official forward and sample_descriptors, s = 8):
// - normalize: convDb's output L2-normalised per cell (F.normalize: / max(‖d‖, 1e-12));
// - sample: at each kept keypoint (integer pixel k of the score map), the dense map sampled
//   bilinearly at k − s/2 + 0.5 over (cw·s − s/2 − 0.5, ch·s − s/2 − 0.5), scaled to [−1, 1]
//   (grid_sample, align_corners=True, zeros outside, unnormalised as torch's CPU kernel
//   does: (g + 1)·((n − 1)/2)), then L2-normalised again. One workgroup per keypoint, one
//   invocation per channel.

struct Params {
    cw: u32,      // cells
    ch: u32,
    w: u32,       // score map width (8·cw): keypoint index = y·w + x
    dim: u32,     // channels (≤ 256)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> dense: array<f32>;
@group(0) @binding(2) var<storage, read> state: array<u32>;
@group(0) @binding(3) var<storage, read> sorted: array<u32>;
@group(0) @binding(4) var<storage, read_write> descriptors: array<f32>;

const S: f32 = 8.0;
const EPS: f32 = 1e-12;

@compute @workgroup_size(64, 1, 1)
fn normalize(@builtin(global_invocation_id) gid: vec3<u32>) {
    let plane = p.cw * p.ch;
    let at = gid.x;
    if (at >= plane) {
        return;
    }
    var ss = 0.0;
    for (var c = 0u; c < p.dim; c++) {
        let v = dense[c * plane + at];
        ss += v * v;
    }
    let n = max(sqrt(ss), EPS);
    for (var c = 0u; c < p.dim; c++) {
        dense[c * plane + at] /= n;
    }
}

var<workgroup> partial: array<f32, 256>;

// Channel c at cell (x, y), 0 outside the map.
fn cell(c: u32, x: f32, y: f32) -> f32 {
    if (x < 0.0 || y < 0.0 || x >= f32(p.cw) || y >= f32(p.ch)) {
        return 0.0;
    }
    return dense[(c * p.ch + u32(y)) * p.cw + u32(x)];
}

@compute @workgroup_size(256, 1, 1)
fn sample(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = wid.x;
    let c = lid.x;
    let live = i < state[3];
    var v = 0.0;
    if (live && c < p.dim) {
        let idx = sorted[i];
        let k = vec2<f32>(f32(idx % p.w), f32(idx / p.w));
        let size = vec2<f32>(f32(p.cw), f32(p.ch));
        let g = (k - S / 2.0 + 0.5) / (size * S - S / 2.0 - 0.5) * 2.0 - 1.0;
        let at = (g + 1.0) * ((size - 1.0) / 2.0);
        let x0 = floor(at.x);
        let y0 = floor(at.y);
        let fx = at.x - x0;
        let fy = at.y - y0;
        v = cell(c, x0, y0) * ((1.0 - fx) * (1.0 - fy)) + cell(c, x0 + 1.0, y0) * (fx * (1.0 - fy))
            + cell(c, x0, y0 + 1.0) * ((1.0 - fx) * fy) + cell(c, x0 + 1.0, y0 + 1.0) * (fx * fy);
    }
    partial[c] = v * v;
    workgroupBarrier();
    for (var off = 128u; off > 0u; off /= 2u) {
        if (c < off) {
            partial[c] += partial[c + off];
        }
        workgroupBarrier();
    }
    let n = max(sqrt(partial[0]), EPS);
    if (live && c < p.dim) {
        descriptors[i * p.dim + c] = v / n;
    }
}
