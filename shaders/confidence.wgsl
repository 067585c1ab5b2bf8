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
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;        // [n, 256]
@group(0) @binding(2) var<storage, read> w_conf: array<vec4<f32>>;   // [256]
@group(0) @binding(3) var<storage, read> w_match: array<vec4<f32>>;  // [256]
@group(0) @binding(4) var<storage, read> biases: array<f32>;         // (b_c, b_m)
@group(0) @binding(5) var<storage, read_write> conf: array<f32>;     // [n]
@group(0) @binding(6) var<storage, read_write> matchability: array<f32>; // [n]
@group(0) @binding(7) var<storage, read_write> keep: array<u32>;     // [n]
// What the host reads back each layer: per image, its unconfident and kept points. Mirrored
// by `LayerCounts` in src/kernels/confidence.rs.
struct ImageCounts {
    unconfident: atomic<u32>,
    kept: atomic<u32>,
}

@group(0) @binding(8) var<storage, read_write> counts: array<ImageCounts, 2>;

#import shared/math

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n) {
        return;
    }
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    for (var d = 0u; d < 64u; d++) {
        let xv = x[i * 64u + d];
        a += xv * w_conf[d];
        b += xv * w_match[d];
    }
    let c = sigmoid(a.x + a.y + a.z + a.w + biases[0]);
    let s = sigmoid(b.x + b.y + b.z + b.w + biases[1]);
    conf[i] = c;
    matchability[i] = s;
    var k = s > p.keep_above;
    if (p.use_confidence != 0u) {
        k = k || c <= p.lambda;
    }
    keep[i] = u32(k);
    if (c < p.lambda) {
        atomicAdd(&counts[p.image].unconfident, 1u);
    }
    if (k) {
        atomicAdd(&counts[p.image].kept, 1u);
    }
}
