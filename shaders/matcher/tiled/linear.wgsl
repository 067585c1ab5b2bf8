// Products over scratch rows, both images in one dispatch (GPU variant of linear.wgsl):
// Y[img] = A[img] Wᵀ + b with A an image's block of a scratch buffer. `to_scratch` writes
// Y to scratch (the attention's output projection, the message of eq. 2); `to_states` adds it
// to the images' states (the update MLP's last layer, the residual x += MLP([x | m]) of eq. 1).
//
// Workgroup (x, y, z) = (block of columns, block of rows, image); the images' live points are
// slot `slot` of `live` (src/gpu/counts.rs).

// Scratch activations (a, y): f32, or f16 in the F16=1 variant (src/gpu/compose.rs), which
// halves their traffic; loads widen to f32, so the products and epilogues stay f32.
alias act4 = vec4<f32>;

struct Params {
    slot: u32,
    _pad0: u32,
    cols: u32,
    k4: u32,          // inner dimension / 4
    a_stride4: u32,   // row stride of A, in vec4
    a_image4: u32,    // offset of image 1's rows in A, in vec4
    y_stride: u32,    // row stride of Y, in floats (to_scratch)
    y_image: u32,     // offset of image 1's rows in Y, in floats (to_scratch)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<act4>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;    // [cols, 4·k4]
@group(0) @binding(3) var<storage, read> b: array<f32>;          // [cols]
@group(0) @binding(4) var<storage, read_write> y: array<act4>;   // to_scratch, vec4-aligned
@group(0) @binding(5) var<storage, read_write> x0: array<f32>;   // to_states: [n0, 256]
@group(0) @binding(6) var<storage, read_write> x1: array<f32>;   // to_states: [n1, 256]
@group(0) @binding(7) var<storage, read> live: array<vec4<u32>>;

#import shared/tiles

fn load_a(img: u32, row: u32, k4: u32) -> vec4<f32> {
    return vec4<f32>(a[img * p.a_image4 + row * p.a_stride4 + k4]);
}

fn load_w(col: u32, k4: u32) -> vec4<f32> {
    return w[col * p.k4 + k4];
}

// The block's product plus bias: (first column, rows, values) of this invocation, or
// zero rows when it has nothing to store.
struct Tile {
    c0: u32,
    row: u32,
    rows: u32,
    v: array<vec4<f32>, 4>,
}

fn block(lid: u32, wg: vec3<u32>) -> Tile {
    var t: Tile;
    let rows = live[p.slot][wg.z];
    let row0 = wg.y * TILE;
    // Uniform per workgroup: the blocks past this image's points have nothing to do.
    if (row0 >= rows) {
        return t;
    }
    t.v = tile_product(lid, wg.z, row0, wg.x * TILE, rows, p.cols, p.k4);
    t.c0 = wg.x * TILE + 4u * (lid % 16u);
    t.row = row0 + 4u * (lid / 16u);
    if (t.c0 >= p.cols || t.row >= rows) {
        return t;
    }
    t.rows = min(4u, rows - t.row);
    let bias = vec4<f32>(b[t.c0], b[t.c0 + 1u], b[t.c0 + 2u], b[t.c0 + 3u]);
    for (var r = 0u; r < 4u; r++) {
        t.v[r] += bias;
    }
    return t;
}

@compute @workgroup_size(256)
fn to_scratch(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let t = block(lid, wg);
    for (var r = 0u; r < t.rows; r++) {
        let at = wg.z * p.y_image + (t.row + r) * p.y_stride + t.c0;
        y[at / 4u] = act4(t.v[r]);
    }
}

@compute @workgroup_size(256)
fn to_states(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let t = block(lid, wg);
    for (var r = 0u; r < t.rows; r++) {
        let at = (t.row + r) * 256u + t.c0;
        for (var c = 0u; c < 4u; c++) {
            if (wg.z == 0u) {
                x0[at + c] += t.v[r][c];
            } else {
                x1[at + c] += t.v[r][c];
            }
        }
    }
}
