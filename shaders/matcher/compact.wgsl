// Point pruning (paper 3.3 and eq. 13; lightglue.py _forward, index_select on desc,
// encoding and ind): survivors are packed to the front, in order, by an exclusive prefix sum
// over the keep mask followed by a gather of their states, positional encodings and original
// indices. Every survivor's prune counter (official prune0/prune1) goes up by one.
//
// In a batch (shared/pairs.wgsl) each pair's points are scanned on their own and land at the
// pair's row of the next layer: pruned, moved whole (a pair whose other image was pruned,
// or that moves because pairs before it stopped), or dropped (the pair stopped).

struct Params {
    n: u32,
    start: u32,   // init: initial prune counter
    carry: u32,   // gather: 1 moves every point, in place of the survivors (no pruning)
    image: u32,   // scan_pairs: which image of each pair
    first: u32,   // init: row of the first point
    orig: u32,    // init: original index (and prune counter) of the first point
    _pad0: u32,
    _pad1: u32,
}

// pos[i]: where point i goes, or DROPPED when it is pruned, so that the gather needs no keep
// mask (and stays within WebGPU's default of 8 storage buffers). UNCOUNTED marks a point that
// moves without being pruned, whose prune counter stays.
const DROPPED: u32 = 0xffffffffu;
const UNCOUNTED: u32 = 0x80000000u;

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

@group(0) @binding(11) var<storage, read> pairs: array<Pair>;         // scan_pairs

#import shared/scan
#import shared/pairs

// One workgroup: each invocation sums a contiguous run, the runs are scanned in workgroup
// memory, then each run writes its exclusive offsets.
@compute @workgroup_size(256)
fn scan(@builtin(local_invocation_index) lid: u32) {
    let run = scan_run(lid, p.n);
    var total = 0u;
    for (var i = run.x; i < run.y; i++) {
        total += keep[i];
    }
    var acc = workgroup_scan(lid, vec2<u32>(total, 0u)).x;
    for (var i = run.x; i < run.y; i++) {
        pos[i] = select(DROPPED, acc, keep[i] != 0u);
        acc += keep[i];
    }
}

// Workgroup z: pair z of a batch, its image `image`. Its rows run to the next multiple of 64
// (where the next pair starts): the rows past its points, like every point of a dropped pair,
// are DROPPED, so that the gather over all rows of the side moves exactly the live ones.
@compute @workgroup_size(256)
fn scan_pairs(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let pair = pairs[wg.z];
    let s = pair.start[p.image];
    let n = pair.n[p.image];
    let how = pair.how[p.image];
    let rows = (n + 63u) / 64u * 64u;
    let run = scan_run(lid, rows);
    var total = 0u;
    for (var i = run.x; i < run.y; i++) {
        total += moves(s + i, i < n, how);
    }
    var acc = workgroup_scan(lid, vec2<u32>(total, 0u)).x + pair.next[p.image];
    for (var i = run.x; i < run.y; i++) {
        let k = moves(s + i, i < n, how);
        var d = DROPPED;
        if (k != 0u) {
            d = select(acc, acc | UNCOUNTED, how == PAIR_CARRY);
        }
        pos[s + i] = d;
        acc += k;
    }
}

// 1 when the point at `row` goes on to the next layer.
fn moves(row: u32, live: bool, how: u32) -> u32 {
    if (!live || how == PAIR_DROP) {
        return 0u;
    }
    if (how == PAIR_CARRY) {
        return 1u;
    }
    return keep[row];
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
    var counted = p.carry == 0u;
    if (counted) {
        d = pos_in[i];
        if (d == DROPPED) {
            return;
        }
        counted = (d & UNCOUNTED) == 0u;
        d &= ~UNCOUNTED;
    }
    for (var c = lid.x; c < 64u; c += 16u) {
        x_out[d * 64u + c] = x_in[i * 64u + c];
    }
    enc_out[d * 16u + lid.x] = enc_in[i * 16u + lid.x];
    if (lid.x == 0u) {
        let o = ind_in[i];
        ind_out[d] = o;
        if (counted) {
            prune[o] += 1u;
        }
    }
}


// Start of a forward pass: the index map is the identity and every prune counter starts at
// `start` (1, as the official counters start at one). In a batch, a pair's points start at
// row `first` and their outputs at `orig`.
@compute @workgroup_size(64)
fn init(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i < p.n) {
        ind_out[p.first + i] = p.orig + i;
        prune[p.orig + i] = p.start;
    }
}
