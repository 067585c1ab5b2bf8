// The body of the FlashAttention-2-style kernel (GPU variant of self_attention.wgsl and
// cross_attention.wgsl): out_i = Σ_j softmax_j(q_i·k_j / 8) v_j per 64-wide head, for
// self-attention (eq. 2: queries, keys and values of one image, q and k rotated) and for both
// directions of cross-attention (eq. 5: image z's qk against the other image's qk and v). The
// similarity S_ij = qk0_i·qk1_j / 8 is the same number in either direction (a dot product is
// symmetric), so the 1 <- 0 direction recomputes it rather than storing an M×N matrix.
//
// A workgroup owns 32 queries of one head of one image; 8 invocations share a query, each
// holding the whole query and 8 of the 64 output columns. Key and value tiles of BK rows are
// staged in workgroup memory. Per tile, an invocation scores BK / 8 keys, the row's running
// max (f32) comes from the 8 invocations' maxima, each takes exp of its own keys once and
// publishes them, and every invocation updates its 8 output columns with the row's
// probabilities. Each keeps its share of the running sum; the shares are added at the end.
//
// The including shader (tiled/attention.wgsl, tiled/attention_subgroups.wgsl) imports
// shared/constants and shared/pairs before this file, defines the entry point, which calls
// `attend`, and the two reductions over the 8 invocations of a query (me / 8):
//   fn row_max(me: u32, v: f32) -> f32   // called from uniform control flow, once per tile
//   fn row_sum(me: u32, v: f32) -> f32   // once, after the tiles
// Between two calls the body passes a workgroup barrier, so a workgroup-memory version
// needs none after its reads.
//
// proj: both images' projections, image 1 `image4` vec4 after image 0, rows `stride4` apart,
// q / k / v at vec4 columns q_col4 / k_col4 / v_col4 (+ 16·head). out: [2, ·, 256] likewise.
// Workgroup (x, y, z) = (block of 32 queries, head, 2 · pair + query image): the keys are those
// of the same pair (shared/pairs.wgsl), so one dispatch serves a whole batch. The images'
// points are slot `slot` of `live` (src/gpu/counts.rs), which the pruning updates on the GPU.

// Projections and output: f32, or f16 in the F16=1 variant (src/gpu/compose.rs). Staging
// widens K and V to f32, so scores, the online softmax and the sums stay f32.
alias act4 = vec4<f32>;

struct Params {
    slot: u32,       // live[slot] = (points of image 0, of image 1)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    cross: u32,      // 0: keys of the query's image; 1: of the other image
    stride4: u32,
    image4: u32,
    out_image4: u32,
    q_col4: u32,
    k_col4: u32,
    v_col4: u32,
    scale: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> proj: array<act4>;
@group(0) @binding(2) var<storage, read_write> out: array<act4>;
@group(0) @binding(3) var<storage, read> live: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read> pairs: array<Pair>;

fn load_proj(at: u32) -> vec4<f32> {
    return vec4<f32>(proj[at]);
}

const BK: u32 = 16u;          // keys per staged tile
const QUERIES: u32 = 32u;     // queries per workgroup
const LANES: u32 = 8u;        // invocations per query

var<workgroup> keys: array<vec4<f32>, BK * D4>;
var<workgroup> values: array<vec4<f32>, BK * D4>;
var<workgroup> prob: array<f32, QUERIES * BK>;

const OWN: u32 = BK / LANES;  // keys of a tile whose score and exp an invocation computes

// Invocation `me` (0..255) of the workgroup at `wg`: query me / 8 of the block, lane me % 8.
// `lid` only spreads the staging loads.
fn attend(lid: u32, wg: vec3<u32>, me: u32) {
    let img = wg.z % 2u;
    let pair = pairs[wg.z / 2u];
    let h = wg.y;
    let kimg = select(img, 1u - img, p.cross == 1u);
    let nq = pair_points(pair, img, live[p.slot][img]);
    let nk = pair_points(pair, kimg, live[p.slot][kimg]);
    let qs = pair.start[img];
    let ks = pair.start[kimg];
    let q0 = wg.x * QUERIES;
    // Uniform per workgroup: blocks past this image's queries have nothing to do.
    if (q0 >= nq) {
        return;
    }
    let qi = me / LANES;
    let lane = me % LANES;
    let qrow = min(q0 + qi, nq - 1u);
    var qr: array<vec4<f32>, D4>;
    let qbase = img * p.image4 + (qs + qrow) * p.stride4 + p.q_col4 + h * D4;
    for (var d = 0u; d < D4; d++) {
        qr[d] = load_proj(qbase + d) * p.scale;
    }
    let kbase = kimg * p.image4 + ks * p.stride4 + p.k_col4 + h * D4;
    let vbase = kimg * p.image4 + ks * p.stride4 + p.v_col4 + h * D4;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var m = NEG;
    // This invocation's share of the row sum: its own keys' exps, rescaled with the row.
    var l = 0.0;
    for (var kb = 0u; kb < nk; kb += BK) {
        for (var t = lid; t < BK * D4; t += 256u) {
            let j = min(kb + t / D4, nk - 1u);
            keys[t] = load_proj(kbase + j * p.stride4 + t % D4);
            values[t] = load_proj(vbase + j * p.stride4 + t % D4);
        }
        workgroupBarrier();
        var own: array<f32, OWN>;
        var mo = NEG;
        for (var c = 0u; c < OWN; c++) {
            let key = lane * OWN + c;
            var dotv = vec4<f32>(0.0);
            for (var d = 0u; d < D4; d++) {
                dotv += qr[d] * keys[key * D4 + d];
            }
            own[c] = dotv.x + dotv.y + dotv.z + dotv.w;
            if (kb + key >= nk) {
                own[c] = NEG;
            }
            mo = max(mo, own[c]);
        }
        let mb = max(m, row_max(me, mo));
        let corr = exp(m - mb);
        m = mb;
        l *= corr;
        acc0 *= corr;
        acc1 *= corr;
        // Each exp once: an invocation takes its own keys' and shares them with the row.
        for (var c = 0u; c < OWN; c++) {
            let e = exp(own[c] - mb);
            l += e;
            prob[qi * BK + lane * OWN + c] = e;
        }
        workgroupBarrier();
        for (var c = 0u; c < BK; c++) {
            let e = prob[qi * BK + c];
            acc0 += e * values[c * D4 + 2u * lane];
            acc1 += e * values[c * D4 + 2u * lane + 1u];
        }
        workgroupBarrier();
    }
    let total = row_sum(me, l);
    if (q0 + qi < nq) {
        let inv = 1.0 / total;
        let o = img * p.out_image4 + (qs + q0 + qi) * ROW4 + h * D4 + 2u * lane;
        out[o] = act4(acc0 * inv);
        out[o + 1u] = act4(acc1 * inv);
    }
}
