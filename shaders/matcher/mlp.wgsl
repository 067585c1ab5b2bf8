// The middle of the update MLP (paper eq. 1 and C.1; lightglue.py SelfBlock.ffn):
// Linear(512, 512) -> LayerNorm(512, eps 1e-5, affine) -> GELU (exact, erf) -> Linear(512, 256).
// The two linear layers run on linear.wgsl; this kernel is LayerNorm + GELU, in place.
//
// h: [n, 512]. `layernorm_gelu`: one invocation per row (the layered kernels: a CPU adapter
// wants long loops per lane). `layernorm_gelu_rows`: one workgroup per row, both images, with
// neighbouring lanes on neighbouring vec4s and the row statistics reduced in workgroup memory
// (the tiled kernels: a GPU wants coalesced loads).

// The rows h: f32, or f16 in the F16=1 variant (src/gpu/compose.rs) that the tiled kernels
// use at f16; loads widen to f32, so the statistics and GELU stay f32.
alias act4 = vec4<f32>;

struct Params {
    n: u32,        // rows (layernorm_gelu)
    eps: f32,
    slot: u32,     // layernorm_gelu_rows: rows of both images are live[slot]
    image4: u32,   // offset of image 1's rows in h, in vec4 (layernorm_gelu_rows)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> gamma: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> beta: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> h: array<act4>;
@group(0) @binding(4) var<storage, read> live: array<vec4<u32>>;   // layernorm_gelu_rows

fn load_h(at: u32) -> vec4<f32> {
    return vec4<f32>(h[at]);
}

const W4: u32 = 128u;  // 512 / 4

// erf with |error| < 1.5e-7 (Abramowitz & Stegun 7.1.26); WGSL has no erf.
fn erf4(x: vec4<f32>) -> vec4<f32> {
    let a = abs(x);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
    return sign(x) * (1.0 - poly * exp(-a * a));
}

@compute @workgroup_size(64)
fn layernorm_gelu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n) {
        return;
    }
    let base = i * W4;
    var s = vec4<f32>(0.0);
    for (var c = 0u; c < W4; c++) {
        s += load_h(base + c);
    }
    let mean = (s.x + s.y + s.z + s.w) / 512.0;
    var q = vec4<f32>(0.0);
    for (var c = 0u; c < W4; c++) {
        let d = load_h(base + c) - mean;
        q += d * d;
    }
    let inv = inverseSqrt((q.x + q.y + q.z + q.w) / 512.0 + p.eps);
    for (var c = 0u; c < W4; c++) {
        let y = (load_h(base + c) - mean) * inv * gamma[c] + beta[c];
        h[base + c] = act4(0.5 * y * (1.0 + erf4(y * 0.70710678118654752)));
    }
}

var<workgroup> partial: array<f32, W4>;

// The sum of `v` over the workgroup's W4 invocations, returned to each. Uniform control flow.
fn row_sum(lid: u32, v: f32) -> f32 {
    partial[lid] = v;
    workgroupBarrier();
    for (var s = W4 / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            partial[lid] += partial[lid + s];
        }
        workgroupBarrier();
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}

// Workgroup (row, image): invocation lid owns columns 4·lid .. 4·lid + 3 of the row.
@compute @workgroup_size(128)
fn layernorm_gelu_rows(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    // Uniform per workgroup: rows past this image's points have nothing to do.
    if (wg.x >= live[p.slot][wg.y]) {
        return;
    }
    let at = wg.y * p.image4 + wg.x * W4 + lid;
    let v = load_h(at);
    let mean = row_sum(lid, v.x + v.y + v.z + v.w) / 512.0;
    let d = v - mean;
    let inv = inverseSqrt(row_sum(lid, dot(d, d)) / 512.0 + p.eps);
    let y = d * inv * gamma[lid] + beta[lid];
    h[at] = act4(0.5 * y * (1.0 + erf4(y * 0.70710678118654752)));
}
