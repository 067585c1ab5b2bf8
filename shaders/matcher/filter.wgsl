// Match extraction (paper 3.2 "Correspondences"; lightglue.py filter_matches): mutual argmax
// of P, kept when exp(P) > threshold; results scattered back to the original point indices
// through the index maps of pruning.
//
//   matches0[i] = j when arg0[i] = j, arg1[j] = i and exp(max0[i]) > th, else -1;
//   scores0[i]  = exp(max0[i]) when mutual (even below th, as official), else 0;
//   image 1 likewise through arg1, with the score of its partner row.
// Workgroup z is a pair of `pairs` (shared/pairs.wgsl); the argmaxes are rows of the other
// side, so the mutual check needs no pair.

struct Params {
    _pad0: u32,
    n_orig: u32,    // original points of this image (init)
    threshold: f32,
    side: u32,      // 0: image 0's points, 1: image 1's
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> arg_self: array<u32>;
@group(0) @binding(2) var<storage, read> arg_other: array<u32>;
@group(0) @binding(3) var<storage, read> max0: array<f32>;
@group(0) @binding(4) var<storage, read> ind_self: array<u32>;
@group(0) @binding(5) var<storage, read> ind_other: array<u32>;
@group(0) @binding(6) var<storage, read_write> matches: array<i32>;
@group(0) @binding(7) var<storage, read_write> mscores: array<f32>;
@group(0) @binding(8) var<storage, read> pairs: array<Pair>;

#import shared/pairs

@compute @workgroup_size(64)
fn init(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i < p.n_orig) {
        matches[i] = -1;
        mscores[i] = 0.0;
    }
}

// Image `side`'s point k: its partner is arg_self[k]; the score is image 0's row max at the
// pair's image-0 point (k itself for side 0, the partner for side 1), as official.
@compute @workgroup_size(64)
fn filter_side(@builtin(global_invocation_id) gid: vec3<u32>) {
    let pair = pairs[gid.z];
    if (gid.x >= pair.n[p.side]) {
        return;
    }
    let k = pair.start[p.side] + gid.x;
    let other = arg_self[k];
    let mutual = arg_other[other] == k;
    var s = 0.0;
    if (mutual) {
        s = exp(max0[select(other, k, p.side == 0u)]);
    }
    let o = ind_self[k];
    mscores[o] = s;
    matches[o] = select(-1, i32(ind_other[other]), mutual && s > p.threshold);
}
