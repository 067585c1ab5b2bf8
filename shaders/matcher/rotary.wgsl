// Rotary positional encoding (paper eq. 3-4 and C.1; lightglue.py
// LearnableFourierPositionalEncoding, normalize_keypoints, apply_cached_rotary_emb).
//
// encode: k' = (k - size/2) / (max(W, H)/2) (aspect kept, long side in [-1, 1]); θ = Wr k';
//         enc[i, j] = (cos θ_j, sin θ_j) for the 32 frequencies. Computed once per call and
//         shared by all layers.
// split:  the self-attention projection Wqkv is interleaved per head (feature h·192 + d·3 + t,
//         t = 0 q, 1 k, 2 v). split de-interleaves it into q, k, v of [n, 256] (head h at
//         columns h·64..) and rotates q and k: the pair (2j, 2j+1) of every head turns by θ_j,
//         (a, b) -> (a cos - b sin, b cos + a sin). v is not rotated.

struct Params {
    n: u32,
    pos_dims: u32,   // 2 (x, y) or 4 (x, y, scale, orientation)
    width: f32,
    height: f32,
    first: u32,      // encode: row of the first point (a pair of a batch)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> kpts: array<f32>;        // [n, pos_dims]
@group(0) @binding(2) var<storage, read> wr: array<f32>;          // [32, pos_dims]
@group(0) @binding(3) var<storage, read_write> enc: array<vec2<f32>>; // [n, 32]
@group(0) @binding(4) var<storage, read> qkv: array<f32>;         // [n, 768]
@group(0) @binding(5) var<storage, read> enc_in: array<vec2<f32>>;    // [n, 32]
@group(0) @binding(6) var<storage, read_write> q: array<f32>;     // [n, 256]
@group(0) @binding(7) var<storage, read_write> k: array<f32>;     // [n, 256]
@group(0) @binding(8) var<storage, read_write> v: array<f32>;     // [n, 256]

const FREQS: u32 = 32u;
const HEADS: u32 = 4u;
const HEAD_DIM: u32 = 64u;

@compute @workgroup_size(64)
fn encode(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= p.n) {
        return;
    }
    let i = p.first + gid.x;
    let scale = max(p.width, p.height) / 2.0;
    var kp: array<f32, 4>;
    for (var c = 0u; c < p.pos_dims; c++) {
        kp[c] = kpts[i * p.pos_dims + c];
    }
    kp[0] = (kp[0] - p.width / 2.0) / scale;
    kp[1] = (kp[1] - p.height / 2.0) / scale;
    for (var j = 0u; j < FREQS; j++) {
        var theta = 0.0;
        for (var c = 0u; c < p.pos_dims; c++) {
            theta += wr[j * p.pos_dims + c] * kp[c];
        }
        enc[i * FREQS + j] = vec2<f32>(cos(theta), sin(theta));
    }
}

@compute @workgroup_size(64)
fn split(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let h = gid.y;
    if (i >= p.n) {
        return;
    }
    let src = i * 768u + h * HEAD_DIM * 3u;
    let dst = i * 256u + h * HEAD_DIM;
    for (var j = 0u; j < HEAD_DIM / 2u; j++) {
        let cs = enc_in[i * FREQS + j];
        let a = 2u * j;
        let b = a + 1u;
        let qa = qkv[src + a * 3u];
        let qb = qkv[src + b * 3u];
        let ka = qkv[src + a * 3u + 1u];
        let kb = qkv[src + b * 3u + 1u];
        q[dst + a] = qa * cs.x - qb * cs.y;
        q[dst + b] = qb * cs.x + qa * cs.y;
        k[dst + a] = ka * cs.x - kb * cs.y;
        k[dst + b] = kb * cs.x + ka * cs.y;
        v[dst + a] = qkv[src + a * 3u + 2u];
        v[dst + b] = qkv[src + b * 3u + 2u];
    }
}
