// Bidirectional cross-attention messages (paper eq. 5; lightglue.py CrossBlock): one
// similarity S[h, i, j] = qk0_i·qk1_j / 8 per head gives both messages, with a softmax along
// rows for image 0 <- 1 and along columns for image 1 <- 0.
//
// The similarity itself is a product computed by linear.wgsl, one chunk of rows of image 0 at
// a time (a chunk is [4, R, N], sized to fit the device's binding limit). Per chunk:
//   rows: m0_i = Σ_j softmax_j(S_ij) v1_j for the chunk's rows (complete: all j are present);
//   cols: online softmax over i for every column j: the running max, sum and Σ_i p_ij v0_i
//         are carried in col_state between chunks; the last chunk writes m1_j.
//
// v0, v1, m0, m1: [n, 256] (head h at columns h·64..). S: [4, R, N].

struct Params {
    rows: u32,     // R: rows of image 0 in this chunk
    n: u32,        // N: points of image 1
    i0: u32,       // first row of the chunk
    first: u32,    // 1 on the first chunk (cols: start the running state)
    last: u32,     // 1 on the last chunk (cols: write m1)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> sim: array<f32>;
@group(0) @binding(2) var<storage, read> v_src: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> msg: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> col_stats: array<vec2<f32>>;  // [4, N] (max, sum)
@group(0) @binding(5) var<storage, read_write> col_acc: array<vec4<f32>>;    // [4, N, 16]

const TQ: u32 = 4u;
#import shared/constants

// Image 0 <- 1: v_src = v1, msg = m0. Invocation: TQ rows of the chunk, one head.
@compute @workgroup_size(64)
fn rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r0 = gid.x * TQ;
    let h = gid.y;
    if (r0 >= p.rows) {
        return;
    }
    var base: array<u32, TQ>;
    var m: array<f32, TQ>;
    for (var t = 0u; t < TQ; t++) {
        base[t] = (h * p.rows + min(r0 + t, p.rows - 1u)) * p.n;
        m[t] = NEG;
    }
    for (var j = 0u; j < p.n; j++) {
        for (var t = 0u; t < TQ; t++) {
            m[t] = max(m[t], sim[base[t] + j]);
        }
    }
    var acc: array<array<vec4<f32>, D4>, TQ>;
    var l: array<f32, TQ>;
    for (var j = 0u; j < p.n; j++) {
        var e: array<f32, TQ>;
        for (var t = 0u; t < TQ; t++) {
            e[t] = exp(sim[base[t] + j] - m[t]);
            l[t] += e[t];
        }
        for (var d = 0u; d < D4; d++) {
            let vv = v_src[j * ROW4 + h * D4 + d];
            for (var t = 0u; t < TQ; t++) {
                acc[t][d] += e[t] * vv;
            }
        }
    }
    for (var t = 0u; t < TQ; t++) {
        let r = r0 + t;
        if (r >= p.rows) {
            break;
        }
        let inv = 1.0 / l[t];
        for (var d = 0u; d < D4; d++) {
            msg[(p.i0 + r) * ROW4 + h * D4 + d] = acc[t][d] * inv;
        }
    }
}

// Image 1 <- 0: v_src = v0, msg = m1. Invocation: TQ columns, one head.
@compute @workgroup_size(64)
fn cols(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j0 = gid.x * TQ;
    let h = gid.y;
    if (j0 >= p.n) {
        return;
    }
    var j: array<u32, TQ>;
    var m: array<f32, TQ>;
    var l: array<f32, TQ>;
    var acc: array<array<vec4<f32>, D4>, TQ>;
    for (var t = 0u; t < TQ; t++) {
        j[t] = min(j0 + t, p.n - 1u);
        if (p.first != 0u) {
            m[t] = NEG;
        } else {
            let st = col_stats[h * p.n + j[t]];
            m[t] = st.x;
            l[t] = st.y;
            for (var d = 0u; d < D4; d++) {
                acc[t][d] = col_acc[(h * p.n + j[t]) * D4 + d];
            }
        }
    }
    // Rescale the carried state once per chunk to the chunk's new maximum.
    var mb: array<f32, TQ>;
    for (var t = 0u; t < TQ; t++) {
        mb[t] = m[t];
    }
    for (var r = 0u; r < p.rows; r++) {
        for (var t = 0u; t < TQ; t++) {
            mb[t] = max(mb[t], sim[(h * p.rows + r) * p.n + j[t]]);
        }
    }
    for (var t = 0u; t < TQ; t++) {
        let corr = exp(m[t] - mb[t]);
        l[t] *= corr;
        for (var d = 0u; d < D4; d++) {
            acc[t][d] *= corr;
        }
    }
    for (var r = 0u; r < p.rows; r++) {
        var e: array<f32, TQ>;
        for (var t = 0u; t < TQ; t++) {
            e[t] = exp(sim[(h * p.rows + r) * p.n + j[t]] - mb[t]);
            l[t] += e[t];
        }
        for (var d = 0u; d < D4; d++) {
            let vv = v_src[(p.i0 + r) * ROW4 + h * D4 + d];
            for (var t = 0u; t < TQ; t++) {
                acc[t][d] += e[t] * vv;
            }
        }
    }
    for (var t = 0u; t < TQ; t++) {
        if (j0 + t >= p.n) {
            break;
        }
        if (p.last != 0u) {
            let inv = 1.0 / l[t];
            for (var d = 0u; d < D4; d++) {
                msg[j[t] * ROW4 + h * D4 + d] = acc[t][d] * inv;
            }
        } else {
            col_stats[h * p.n + j[t]] = vec2<f32>(mb[t], l[t]);
            for (var d = 0u; d < D4; d++) {
                col_acc[(h * p.n + j[t]) * D4 + d] = acc[t][d];
            }
        }
    }
}
