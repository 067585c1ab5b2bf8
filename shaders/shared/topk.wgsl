// The top k of a map's candidates, in raster order, without reading the map back (DISK's
// keypoint selection, kornia's heatmap_to_keypoints, and ALIKED's DKD share it):
// - the importer's detection pass gives each candidate pixel an order-preserving u32 key
//   (key_of; 0 elsewhere) in `keys`, appends it to `cand`, counts it in state[0] and
//   the histogram of the keys' top byte in `hist`;
// - select_byte, hist_byte: a radix select of the k-th largest key, one byte per pass (4
//   passes): select finds the byte where the running count from the top reaches k, hist
//   counts the next byte among the keys sharing the prefix found so far;
// - count, scan, emit: the kept pixels in raster order: every key above the k-th, then the
//   keys equal to it in raster order until k are kept. The map is cut into row segments;
//   count counts each segment's kept and tied keys, scan turns the counts into offsets, emit
//   writes each segment's pixels (`index`) and values (`scores`).
//
// The importer declares `p` with the fields w, shift, max_k, segs_x, n_segs, cand_cap; the
// bindings keys, cand, hist (array<atomic<u32>, 256>), state (array<atomic<u32>, 8>), seg,
// index, scores; `heat_at(x, y)`; and imports shared/scan first.
// state: [0] candidates, [1] key prefix (the k-th key once done), [2] keys equal to it still
// to keep, [3] kept, [4] 1 once the threshold is final, [5] k.

const SEG: u32 = 64u;

// Order-preserving key of a float; never 0 for a number that passes the threshold test.
fn key_of(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(~b, b | 0x80000000u, (b & 0x80000000u) == 0u);
}

// Makes a pixel of value v a candidate: its key (returned, for `keys`), appended to the
// list and counted in the histogram.
fn add_candidate(v: f32) -> u32 {
    let key = key_of(v);
    let slot = atomicAdd(&state[0], 1u);
    if (slot < p.cand_cap) {
        cand[slot] = key;
    }
    atomicAdd(&hist[key >> 24u], 1u);
    return key;
}

@compute @workgroup_size(1, 1, 1)
fn select_byte() {
    if (atomicLoad(&state[4]) == 1u) {
        return;
    }
    var krem = atomicLoad(&state[2]);
    if (p.shift == 24u) {
        let n = min(atomicLoad(&state[0]), p.cand_cap);
        let k = min(p.max_k, n);
        atomicStore(&state[5], k);
        if (k == n) {
            // Every maximum is kept: every key is above 0.
            atomicStore(&state[1], 0u);
            atomicStore(&state[2], 0u);
            atomicStore(&state[4], 1u);
            for (var b = 0u; b < 256u; b++) {
                atomicStore(&hist[b], 0u);
            }
            return;
        }
        krem = k;
    }
    var cum = 0u;
    var digit = 0u;
    for (var b = 0u; b < 256u; b++) {
        let bin = 255u - b;
        let c = atomicLoad(&hist[bin]);
        if (cum + c >= krem) {
            digit = bin;
            break;
        }
        cum += c;
    }
    atomicStore(&state[1], (atomicLoad(&state[1]) << 8u) | digit);
    atomicStore(&state[2], krem - cum);
    if (p.shift == 0u) {
        atomicStore(&state[4], 1u);
    }
    for (var b = 0u; b < 256u; b++) {
        atomicStore(&hist[b], 0u);
    }
}

@compute @workgroup_size(64, 1, 1)
fn hist_byte(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= min(atomicLoad(&state[0]), p.cand_cap) || atomicLoad(&state[4]) == 1u) {
        return;
    }
    let key = cand[i];
    if ((key >> (p.shift + 8u)) == atomicLoad(&state[1])) {
        atomicAdd(&hist[(key >> p.shift) & 255u], 1u);
    }
}

fn segment(s: u32) -> vec3<u32> {
    let y = s / p.segs_x;
    let x0 = (s % p.segs_x) * SEG;
    return vec3<u32>(x0, min(x0 + SEG, p.w), y);
}

@compute @workgroup_size(64, 1, 1)
fn count(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = gid.x;
    if (s >= p.n_segs) {
        return;
    }
    let r = segment(s);
    let t = atomicLoad(&state[1]);
    var above = 0u;
    var tied = 0u;
    for (var x = r.x; x < r.y; x++) {
        let k = keys[r.z * p.w + x];
        above += u32(k > t);
        tied += u32(k == t && k != 0u);
    }
    seg[2u * s] = above;
    seg[2u * s + 1u] = tied;
}

// Exclusive scan of the segments' (kept, tied) counts, one workgroup.
@compute @workgroup_size(256, 1, 1)
fn scan(@builtin(local_invocation_id) lid: vec3<u32>) {
    let segs = scan_run(lid.x, p.n_segs);
    var own = vec2<u32>(0u);
    for (var s = segs.x; s < segs.y; s++) {
        own += vec2<u32>(seg[2u * s], seg[2u * s + 1u]);
    }
    var run = workgroup_scan(lid.x, own);
    for (var s = segs.x; s < segs.y; s++) {
        let c = vec2<u32>(seg[2u * s], seg[2u * s + 1u]);
        seg[2u * s] = run.x;
        seg[2u * s + 1u] = run.y;
        run += c;
    }
    if (lid.x == SCAN_WG - 1u) {
        let total = scan_part[SCAN_WG - 1u];
        atomicStore(&state[3], total.x + min(total.y, atomicLoad(&state[2])));
    }
}

@compute @workgroup_size(64, 1, 1)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = gid.x;
    if (s >= p.n_segs) {
        return;
    }
    let r = segment(s);
    let t = atomicLoad(&state[1]);
    let krem = atomicLoad(&state[2]);
    var above = seg[2u * s];
    var tied = seg[2u * s + 1u];
    for (var x = r.x; x < r.y; x++) {
        let k = keys[r.z * p.w + x];
        var slot = 0xffffffffu;
        if (k > t) {
            slot = above + min(tied, krem);
            above += 1u;
        } else if (k == t && k != 0u) {
            if (tied < krem) {
                slot = above + tied;
            }
            tied += 1u;
        }
        if (slot != 0xffffffffu) {
            index[slot] = r.z * p.w + x;
            scores[slot] = heat_at(x, r.z);
        }
    }
}
