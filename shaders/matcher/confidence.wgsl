// Confidence classifier and the counts behind the exit and pruning decisions (paper eq. 9-10,
// 13 and C.1; lightglue.py TokenConfidence, check_if_stop, get_pruning_mask).
//
//   c_i = σ(w_c·x_i + b_c)       token confidence of layer ℓ
//   s_i = σ(w_m·x_i + b_m)       matchability of layer ℓ's assignment head
//   unconfident: c_i < λ_ℓ       (counted for the exit test)
//   keep:        s_i > 1 - width_confidence, or c_i <= λ_ℓ when confidences are used
//
// Only the two counts travel back to the host; keep feeds compact.wgsl on the GPU.

struct Params {
    n: u32,
    use_confidence: u32,
    lambda: f32,          // λ_ℓ
    keep_above: f32,      // 1 - width_confidence
    image: u32,           // this image's entry of counts
    slot: u32,            // main_live: the points are live[slot][image]
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;        // [n, 256]
// [w_c (256) | w_m (256) | b_c, b_m, 0, 0]: one buffer, so that main_live stays within
// WebGPU's default of 8 storage buffers.
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> conf: array<f32>;     // [n]
@group(0) @binding(6) var<storage, read_write> matchability: array<f32>; // [n]
@group(0) @binding(7) var<storage, read_write> keep: array<u32>;     // [n]
// What the host reads back each layer: per pair and image (entry 2 · pair + image), its
// unconfident and kept points. Mirrored by `ImageCounts` in src/matcher/kernels/confidence.rs.
struct ImageCounts {
    unconfident: atomic<u32>,
    kept: atomic<u32>,
}

@group(0) @binding(8) var<storage, read_write> counts: array<ImageCounts>;
@group(0) @binding(9) var<storage, read> live: array<vec4<u32>>;   // main_live
@group(0) @binding(10) var<storage, read> pairs: array<Pair>;      // main_live

#import shared/math
#import shared/pairs

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x < p.n) {
        classify(gid.x, p.image);
    }
}

// The tiled kernels' variant: the live points are counted on the GPU (src/gpu/counts.rs), so
// a layer is recorded before the host knows how many the pruning kept. Workgroup z is the
// pair of a batch, whose counts are entry 2 · pair + image.
@compute @workgroup_size(64)
fn main_live(@builtin(global_invocation_id) gid: vec3<u32>) {
    let pair = pairs[gid.z];
    if (gid.x < pair_points(pair, p.image, live[p.slot][p.image])) {
        classify(pair.start[p.image] + gid.x, 2u * gid.z + p.image);
    }
}

fn classify(i: u32, entry: u32) {
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    for (var d = 0u; d < 64u; d++) {
        let xv = x[i * 64u + d];
        a += xv * weights[d];
        b += xv * weights[64u + d];
    }
    let biases = weights[128];
    let c = sigmoid(a.x + a.y + a.z + a.w + biases.x);
    let s = sigmoid(b.x + b.y + b.z + b.w + biases.y);
    conf[i] = c;
    matchability[i] = s;
    var k = s > p.keep_above;
    if (p.use_confidence != 0u) {
        k = k || c <= p.lambda;
    }
    keep[i] = u32(k);
    if (c < p.lambda) {
        atomicAdd(&counts[entry].unconfident, 1u);
    }
    if (k) {
        atomicAdd(&counts[entry].kept, 1u);
    }
}
