// Assignment head (paper eq. 6-8; lightglue.py MatchAssignment, sigmoid_log_double_softmax):
//   P_ij = log_softmax_j(S)_ij + log_softmax_i(S)_ij + logσ(z0_i) + logσ(z1_j),
// with S = m0 m1ᵀ, m = final_proj(x) / 256^¼ (the scale is folded into the weights) and
// z = matchability(x). S is computed by linear.wgsl one chunk of rows at a time ([R, N]).
//
// The filter needs only, per row, the max and argmax of P, and per column its argmax: P is
// never stored (except by `scores`, on request, for debugging).
//   pass 1: row_lse (complete per chunk), col_lse (online over chunks);
//   pass 2: row_max (complete per chunk), col_max (running over chunks; ties keep the
//           lowest index, as torch's argmax on CPU).

struct Params {
    rows: u32,    // R: rows of this chunk
    n: u32,       // N: points of image 1
    i0: u32,      // first row of the chunk
    m: u32,       // M: points of image 0
    first: u32,
    last: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> sim: array<f32>;            // [R, N]
@group(0) @binding(2) var<storage, read> z0: array<f32>;             // [M] matchability logits
@group(0) @binding(3) var<storage, read> z1: array<f32>;             // [N]
@group(0) @binding(4) var<storage, read_write> row_lse: array<f32>;  // [M]
@group(0) @binding(5) var<storage, read_write> col_lse: array<f32>;  // [N] (pass 1: running max)
@group(0) @binding(6) var<storage, read_write> col_sum: array<f32>;  // [N] running sum
@group(0) @binding(7) var<storage, read_write> max0: array<f32>;     // [M]
@group(0) @binding(8) var<storage, read_write> arg0: array<u32>;     // [M]
@group(0) @binding(9) var<storage, read_write> max1: array<f32>;     // [N]
@group(0) @binding(10) var<storage, read_write> arg1: array<u32>;    // [N]
@group(0) @binding(11) var<storage, read_write> scores: array<f32>;  // [M+1, N+1]

#import shared/constants
#import shared/math

@compute @workgroup_size(64)
fn row_lse_pass(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x;
    if (r >= p.rows) {
        return;
    }
    let base = r * p.n;
    var mx = NEG;
    for (var j = 0u; j < p.n; j++) {
        mx = max(mx, sim[base + j]);
    }
    var s = 0.0;
    for (var j = 0u; j < p.n; j++) {
        s += exp(sim[base + j] - mx);
    }
    row_lse[p.i0 + r] = mx + log(s);
}

@compute @workgroup_size(64)
fn col_lse_pass(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= p.n) {
        return;
    }
    var mx = NEG;
    var s = 0.0;
    if (p.first == 0u) {
        mx = col_lse[j];
        s = col_sum[j];
    }
    var mb = mx;
    for (var r = 0u; r < p.rows; r++) {
        mb = max(mb, sim[r * p.n + j]);
    }
    s *= exp(mx - mb);
    for (var r = 0u; r < p.rows; r++) {
        s += exp(sim[r * p.n + j] - mb);
    }
    if (p.last != 0u) {
        col_lse[j] = mb + log(s);
    } else {
        col_lse[j] = mb;
        col_sum[j] = s;
    }
}

fn score(r: u32, j: u32) -> f32 {
    let s = sim[r * p.n + j];
    let i = p.i0 + r;
    // Summed in the official order: (log_softmax rows + log_softmax cols) + (logσ z0 + logσ z1).
    return ((s - row_lse[i]) + (s - col_lse[j])) + (log_sigmoid(z0[i]) + log_sigmoid(z1[j]));
}

@compute @workgroup_size(64)
fn row_max_pass(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x;
    if (r >= p.rows) {
        return;
    }
    var best = NEG;
    var arg = 0u;
    for (var j = 0u; j < p.n; j++) {
        let v = score(r, j);
        if (v > best) {
            best = v;
            arg = j;
        }
    }
    max0[p.i0 + r] = best;
    arg0[p.i0 + r] = arg;
}

@compute @workgroup_size(64)
fn col_max_pass(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= p.n) {
        return;
    }
    var best = NEG;
    var arg = 0u;
    if (p.first == 0u) {
        best = max1[j];
        arg = arg1[j];
    }
    for (var r = 0u; r < p.rows; r++) {
        let v = score(r, j);
        if (v > best) {
            best = v;
            arg = p.i0 + r;
        }
    }
    max1[j] = best;
    arg1[j] = arg;
}

// The full [M+1, N+1] log-assignment with dustbins, for debugging: row i, column N holds
// logσ(-z0_i); row M holds logσ(-z1_j); the corner is 0. Invocation: (column, chunk row); the
// last chunk also writes row M.
@compute @workgroup_size(64)
fn scores_pass(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    let r = gid.y;
    if (j > p.n) {
        return;
    }
    let w = p.n + 1u;
    if (r < p.rows) {
        let i = p.i0 + r;
        if (j < p.n) {
            scores[i * w + j] = score(r, j);
        } else {
            scores[i * w + j] = log_sigmoid(-z0[i]);
        }
    } else if (r == p.rows && p.last != 0u) {
        if (j < p.n) {
            scores[p.m * w + j] = log_sigmoid(-z1[j]);
        } else {
            scores[p.m * w + j] = 0.0;
        }
    }
}
