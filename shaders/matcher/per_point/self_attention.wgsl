// Self-attention message, flash style (paper eq. 2-3; lightglue.py SelfBlock / Attention):
// out_i = Σ_j softmax_j(q_i·k_j / √64) v_j per head, with q and k already rotated by
// rotary.wgsl. Keys are visited in blocks of TK with an online softmax (running max and sum),
// so no n×n matrix is ever stored.
//
// q, k, v, out: [n, 256] (head h at columns h·64..h·64+63). Invocation: TQ queries of one head.

struct Params {
    n: u32,
    scale: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> k: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<vec4<f32>>;

const TQ: u32 = 4u;
const TK: u32 = 8u;
#import shared/constants

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q0 = gid.x * TQ;
    let h = gid.y;
    if (q0 >= p.n) {
        return;
    }
    var qr: array<array<vec4<f32>, D4>, TQ>;
    var acc: array<array<vec4<f32>, D4>, TQ>;
    var m: array<f32, TQ>;
    var l: array<f32, TQ>;
    for (var t = 0u; t < TQ; t++) {
        let base = min(q0 + t, p.n - 1u) * ROW4 + h * D4;
        for (var d = 0u; d < D4; d++) {
            qr[t][d] = q[base + d] * p.scale;
        }
        m[t] = NEG;
    }
    for (var kb = 0u; kb < p.n; kb += TK) {
        var s: array<array<f32, TK>, TQ>;
        for (var kk = 0u; kk < TK; kk++) {
            let j = kb + kk;
            if (j < p.n) {
                var kr: array<vec4<f32>, D4>;
                for (var d = 0u; d < D4; d++) {
                    kr[d] = k[j * ROW4 + h * D4 + d];
                }
                for (var t = 0u; t < TQ; t++) {
                    var dotv = vec4<f32>(0.0);
                    for (var d = 0u; d < D4; d++) {
                        dotv += qr[t][d] * kr[d];
                    }
                    s[t][kk] = dotv.x + dotv.y + dotv.z + dotv.w;
                }
            } else {
                for (var t = 0u; t < TQ; t++) {
                    s[t][kk] = NEG;
                }
            }
        }
        for (var t = 0u; t < TQ; t++) {
            var mb = m[t];
            for (var kk = 0u; kk < TK; kk++) {
                mb = max(mb, s[t][kk]);
            }
            let corr = exp(m[t] - mb);
            m[t] = mb;
            l[t] *= corr;
            for (var d = 0u; d < D4; d++) {
                acc[t][d] *= corr;
            }
            for (var kk = 0u; kk < TK; kk++) {
                s[t][kk] = exp(s[t][kk] - mb);
                l[t] += s[t][kk];
            }
        }
        for (var kk = 0u; kk < TK; kk++) {
            let j = kb + kk;
            if (j >= p.n) {
                break;
            }
            for (var d = 0u; d < D4; d++) {
                let vv = v[j * ROW4 + h * D4 + d];
                for (var t = 0u; t < TQ; t++) {
                    acc[t][d] += s[t][kk] * vv;
                }
            }
        }
    }
    for (var t = 0u; t < TQ; t++) {
        let i = q0 + t;
        if (i >= p.n) {
            break;
        }
        let inv = 1.0 / l[t];
        for (var d = 0u; d < D4; d++) {
            out[i * ROW4 + h * D4 + d] = acc[t][d] * inv;
        }
    }
}
