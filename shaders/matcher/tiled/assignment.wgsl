// Assignment head without a similarity matrix (GPU variant of assignment.wgsl; paper eq. 6-8,
// lightglue.py sigmoid_log_double_softmax):
//   P_ij = log_softmax_j(S)_ij + log_softmax_i(S)_ij + logσ(z0_i) + logσ(z1_j),  S = m0 m1ᵀ.
// The filter needs per row the max and argmax of P and per column the argmax, so S is
// recomputed block by block (shared/tiles.wgsl) and only per-block partials are kept:
//   lse_partials: per 64 × 64 block, (max, Σ exp(S - max)) of each row and each column;
//   lse_reduce:   row_lse, col_lse from a row's (column's) partials;
//   best_partials: per block, (max, argmax) of P for each row and each column;
//   best_reduce:  max0/arg0, max1/arg1 from the partials (ties keep the lowest index, as
//                 torch's argmax on CPU).
// mproj holds m of image 0 then, `image4` vec4 later, m of image 1: [·, 256] each.
// Workgroup z is a pair of `pairs` (shared/pairs.wgsl): its rows are image 0's points from
// start.x, its columns image 1's from start.y, and the argmaxes are rows of the other side.

struct Params {
    _pad0: u32,
    _pad1: u32,
    image4: u32,     // offset of image 1's rows in mproj, in vec4
    row_blocks: u32, // partials per column: ⌈m / 64⌉ of the batch's largest m
    col_blocks: u32, // partials per row: ⌈n / 64⌉ of the largest n
    _pad2: u32,
    _pad3: u32,
    _pad4: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> mproj: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> z0: array<f32>;
@group(0) @binding(3) var<storage, read> z1: array<f32>;
// Partials as bit patterns: (max, sum) of the log-sum-exp, or (max, argmax) of P.
@group(0) @binding(4) var<storage, read_write> row_part: array<vec2<u32>>;  // [m, col_blocks]
@group(0) @binding(5) var<storage, read_write> col_part: array<vec2<u32>>;  // [n, row_blocks]
@group(0) @binding(6) var<storage, read_write> row_lse: array<f32>;
@group(0) @binding(7) var<storage, read_write> col_lse: array<f32>;
@group(0) @binding(8) var<storage, read_write> max0: array<f32>;
@group(0) @binding(9) var<storage, read_write> arg0: array<u32>;
@group(0) @binding(10) var<storage, read_write> max1: array<f32>;
@group(0) @binding(11) var<storage, read_write> arg1: array<u32>;
@group(0) @binding(12) var<storage, read> pairs: array<Pair>;

#import shared/constants
#import shared/math
#import shared/pairs
#import shared/tiles

// The first row and column of this workgroup's pair.
var<private> row_base: u32;
var<private> col_base: u32;

fn load_a(img: u32, row: u32, k4: u32) -> vec4<f32> {
    return mproj[(row_base + row) * ROW4 + k4];
}

fn load_w(col: u32, k4: u32) -> vec4<f32> {
    return mproj[p.image4 + (col_base + col) * ROW4 + k4];
}

// This workgroup's pair, its bases set; false when the block at `wg` is past its points.
fn enter(wg: vec3<u32>) -> bool {
    let pair = pairs[wg.z];
    row_base = pair.start.x;
    col_base = pair.start.y;
    return wg.y * TILE < pair.n.x && wg.x * TILE < pair.n.y;
}

// One invocation's partial of each of its 4 rows or 4 columns of a block, gathered here
// ([64 lines, 16 invocations]) and combined by 64 invocations, one per line.
var<workgroup> part: array<vec2<u32>, 1024>;

fn lse_combine(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    let mx = max(a.x, b.x);
    return vec2<f32>(mx, a.y * exp(a.x - mx) + b.y * exp(b.x - mx));
}

// (value, index): the larger value, the lower index on ties.
fn best_combine(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let va = bitcast<f32>(a.x);
    let vb = bitcast<f32>(b.x);
    if (vb > va || (vb == va && b.y < a.y)) {
        return b;
    }
    return a;
}

fn to_bits(v: vec2<f32>) -> vec2<u32> {
    return vec2<u32>(bitcast<u32>(v.x), bitcast<u32>(v.y));
}

fn to_floats(v: vec2<u32>) -> vec2<f32> {
    return vec2<f32>(bitcast<f32>(v.x), bitcast<f32>(v.y));
}

const EMPTY_LSE: vec2<f32> = vec2<f32>(NEG, 0.0);

// (max, Σ exp(v - max)) over the valid values of a line's 4.
fn lse4(v: vec4<f32>, valid: vec4<bool>) -> vec2<u32> {
    var mx = NEG;
    for (var c = 0u; c < 4u; c++) {
        if (valid[c]) {
            mx = max(mx, v[c]);
        }
    }
    var sum = 0.0;
    for (var c = 0u; c < 4u; c++) {
        if (valid[c]) {
            sum += exp(v[c] - mx);
        }
    }
    return to_bits(vec2<f32>(mx, sum));
}

// (max, argmax) of a line's 4 values (NEG where invalid), `first` the index of v.x.
fn best4(v: vec4<f32>, first: u32) -> vec2<u32> {
    var best = NEG;
    var arg = 0u;
    for (var c = 0u; c < 4u; c++) {
        if (v[c] > best) {
            best = v[c];
            arg = first + c;
        }
    }
    return vec2<u32>(bitcast<u32>(best), arg);
}

fn column(s: array<vec4<f32>, 4>, c: u32) -> vec4<f32> {
    return vec4<f32>(s[0][c], s[1][c], s[2][c], s[3][c]);
}

// The 16 partials of line `line`, combined as log-sum-exps or as (max, argmax).
fn combine(line: u32, lse: bool) -> vec2<u32> {
    var acc = vec2<u32>(bitcast<u32>(NEG), 0u);
    for (var t = 0u; t < 16u; t++) {
        let v = part[line * 16u + t];
        if (lse) {
            acc = to_bits(lse_combine(to_floats(acc), to_floats(v)));
        } else {
            acc = best_combine(acc, v);
        }
    }
    return acc;
}

// Publishes this invocation's row partials, then its column partials, and stores each
// line's combination in row_part / col_part. `rows[r]`: its row 4·ty + r; `cols[c]`: its
// column 4·tx + c. Call from uniform control flow.
fn store_partials(lid: u32, wg: vec3<u32>, rows: array<vec2<u32>, 4>, cols: array<vec2<u32>, 4>, lse: bool) {
    let size = pairs[wg.z].n;
    let tx = lid % 16u;
    let ty = lid / 16u;
    let row0 = wg.y * TILE;
    let col0 = wg.x * TILE;
    for (var r = 0u; r < 4u; r++) {
        part[(4u * ty + r) * 16u + tx] = rows[r];
    }
    workgroupBarrier();
    if (lid < TILE && row0 + lid < size.x) {
        row_part[(row_base + row0 + lid) * p.col_blocks + wg.x] = combine(lid, lse);
    }
    workgroupBarrier();
    for (var c = 0u; c < 4u; c++) {
        part[(4u * tx + c) * 16u + ty] = cols[c];
    }
    workgroupBarrier();
    if (lid < TILE && col0 + lid < size.y) {
        col_part[(col_base + col0 + lid) * p.row_blocks + wg.y] = combine(lid, lse);
    }
}

@compute @workgroup_size(256)
fn lse_partials(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    // Uniform per workgroup: blocks past the pair's points have nothing to do.
    if (!enter(wg)) {
        return;
    }
    let size = pairs[wg.z].n;
    let row0 = wg.y * TILE + 4u * (lid / 16u);
    let col0 = wg.x * TILE + 4u * (lid % 16u);
    let s = tile_product(lid, 0u, wg.y * TILE, wg.x * TILE, size.x, size.y, ROW4);
    let cv = vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(size.y);
    let rv = vec4<u32>(row0) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(size.x);
    var rows: array<vec2<u32>, 4>;
    var cols: array<vec2<u32>, 4>;
    for (var k = 0u; k < 4u; k++) {
        rows[k] = lse4(s[k], cv);
        cols[k] = lse4(column(s, k), rv);
    }
    store_partials(lid, wg, rows, cols, true);
}

// The line a reduction's invocation (x, side, pair) combines: row x of the pair's image 0
// (side 0) or its column x (side 1), as (1 if it has one, its index on that side, the blocks
// of the other side that hold its partials).
fn reduced_line(gid: vec3<u32>) -> vec3<u32> {
    let pair = pairs[gid.z];
    let side = gid.y;
    if (gid.x >= pair.n[side]) {
        return vec3<u32>(0u);
    }
    let blocks = (pair.n[1u - side] + TILE - 1u) / TILE;
    return vec3<u32>(1u, pair.start[side] + gid.x, blocks);
}

@compute @workgroup_size(64)
fn lse_reduce(@builtin(global_invocation_id) gid: vec3<u32>) {
    let line = reduced_line(gid);
    if (line.x == 0u) {
        return;
    }
    let i = line.y;
    let blocks = line.z;
    var acc = EMPTY_LSE;
    if (gid.y == 0u) {
        for (var t = 0u; t < blocks; t++) {
            acc = lse_combine(acc, to_floats(row_part[i * p.col_blocks + t]));
        }
        row_lse[i] = acc.x + log(acc.y);
    } else {
        for (var t = 0u; t < blocks; t++) {
            acc = lse_combine(acc, to_floats(col_part[i * p.row_blocks + t]));
        }
        col_lse[i] = acc.x + log(acc.y);
    }
}

@compute @workgroup_size(256)
fn best_partials(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    if (!enter(wg)) {
        return;
    }
    let size = pairs[wg.z].n;
    let row0 = wg.y * TILE + 4u * (lid / 16u);
    let col0 = wg.x * TILE + 4u * (lid % 16u);
    let s = tile_product(lid, 0u, wg.y * TILE, wg.x * TILE, size.x, size.y, ROW4);
    // P of this invocation's 4 × 4, NEG outside the matrix; summed in the official order:
    // (log_softmax rows + log_softmax cols) + (logσ z0 + logσ z1).
    var sc: array<vec4<f32>, 4>;
    for (var r = 0u; r < 4u; r++) {
        let i = row_base + min(row0 + r, size.x - 1u);
        for (var c = 0u; c < 4u; c++) {
            let j = col_base + min(col0 + c, size.y - 1u);
            let v = s[r][c];
            sc[r][c] = ((v - row_lse[i]) + (v - col_lse[j])) + (log_sigmoid(z0[i]) + log_sigmoid(z1[j]));
            if (row0 + r >= size.x || col0 + c >= size.y) {
                sc[r][c] = NEG;
            }
        }
    }
    var rows: array<vec2<u32>, 4>;
    var cols: array<vec2<u32>, 4>;
    for (var k = 0u; k < 4u; k++) {
        rows[k] = best4(sc[k], col_base + col0);
        cols[k] = best4(column(sc, k), row_base + row0);
    }
    store_partials(lid, wg, rows, cols, false);
}

@compute @workgroup_size(64)
fn best_reduce(@builtin(global_invocation_id) gid: vec3<u32>) {
    let line = reduced_line(gid);
    if (line.x == 0u) {
        return;
    }
    let i = line.y;
    let blocks = line.z;
    var acc = vec2<u32>(bitcast<u32>(NEG), 0u);
    if (gid.y == 0u) {
        for (var t = 0u; t < blocks; t++) {
            acc = best_combine(acc, row_part[i * p.col_blocks + t]);
        }
        max0[i] = bitcast<f32>(acc.x);
        arg0[i] = acc.y;
    } else {
        for (var t = 0u; t < blocks; t++) {
            acc = best_combine(acc, col_part[i * p.row_blocks + t]);
        }
        max1[i] = bitcast<f32>(acc.x);
        arg1[i] = acc.y;
    }
}
