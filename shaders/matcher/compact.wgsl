// Point pruning (paper 3.3 and eq. 13; lightglue.py _forward, index_select on desc,
// encoding and ind): survivors are packed to the front, in order, by an exclusive prefix sum
// over the keep mask followed by a gather of their states, positional encodings and original
// indices. Every survivor's prune counter (official prune0/prune1) goes up by one.

struct Params {
    n: u32,
    start: u32,   // init: initial prune counter
    carry: u32,   // gather: 1 moves every point, in place of the survivors (no pruning)
    _pad1: u32,
}

// pos[i]: survivors before point i, or DROPPED when the point is pruned, so that the gather
// needs no keep mask (and stays within WebGPU's default of 8 storage buffers).
const DROPPED: u32 = 0xffffffffu;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> keep: array<u32>;            // [n]
@group(0) @binding(2) var<storage, read_write> pos: array<u32>;       // [n]
@group(0) @binding(3) var<storage, read> x_in: array<vec4<f32>>;      // [n, 256]
@group(0) @binding(4) var<storage, read> enc_in: array<vec4<f32>>;    // [n, 64]
@group(0) @binding(5) var<storage, read> ind_in: array<u32>;          // [n]
@group(0) @binding(6) var<storage, read> pos_in: array<u32>;          // [n]
@group(0) @binding(7) var<storage, read_write> x_out: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> enc_out: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> ind_out: array<u32>;
@group(0) @binding(10) var<storage, read_write> prune: array<u32>;    // [original n]

#import shared/scan

// One workgroup: each invocation sums a contiguous run, the runs are scanned in workgroup
// memory, then each run writes its exclusive offsets.
@compute @workgroup_size(256)
fn scan(@builtin(local_invocation_index) lid: u32) {
    let run = (p.n + SCAN_WG - 1u) / SCAN_WG;
    let start = lid * run;
    let end = min(start + run, p.n);
    var total = 0u;
    for (var i = start; i < end; i++) {
        total += keep[i];
    }
    var acc = workgroup_scan(lid, vec2<u32>(total, 0u)).x;
    for (var i = start; i < end; i++) {
        pos[i] = select(DROPPED, acc, keep[i] != 0u);
        acc += keep[i];
    }
}

// 16 points per workgroup, 16 invocations per point on neighbouring vec4s of its row. With
// `carry`, every point moves to the same row of the other buffers: the speculative layer
// (src/model/matcher.rs) never writes the states of the layer before it.
@compute @workgroup_size(16, 16)
fn gather(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    let i = wg.x * 16u + lid.y;
    if (i >= p.n) {
        return;
    }
    var d = i;
    if (p.carry == 0u) {
        d = pos_in[i];
        if (d == DROPPED) {
            return;
        }
    }
    for (var c = lid.x; c < 64u; c += 16u) {
        x_out[d * 64u + c] = x_in[i * 64u + c];
    }
    enc_out[d * 16u + lid.x] = enc_in[i * 16u + lid.x];
    if (lid.x == 0u) {
        let o = ind_in[i];
        ind_out[d] = o;
        if (p.carry == 0u) {
            prune[o] += 1u;
        }
    }
}


// Start of a forward pass: the index map is the identity and every prune counter starts at
// `start` (1, as the official counters start at one).
@compute @workgroup_size(64)
fn init(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i < p.n) {
        ind_out[i] = i;
        prune[i] = p.start;
    }
}
