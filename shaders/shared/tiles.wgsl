// The workgroup-tiled product shared by the GPU kernels (shaders/matcher/tiled/): a workgroup of
// 16 × 16 invocations computes a 64 × 64 block of Y = A Wᵀ, each invocation a 4 × 4 tile, with
// 16-wide slices of A and W staged in workgroup memory so that every global load feeds 64 FMAs
// and neighbouring lanes read neighbouring vec4s.
//
// The including shader defines where the operands live, so one loop serves every layout:
//   fn load_a(img: u32, row: u32, k4: u32) -> vec4<f32>   // A[row, 4·k4 .. 4·k4 + 4] of image img
//   fn load_w(col: u32, k4: u32) -> vec4<f32>             // W[col, 4·k4 .. 4·k4 + 4]

const TILE: u32 = 64u;     // rows and columns of a workgroup's block
const SLICE4: u32 = 4u;    // k per staged slice, in vec4 (16 floats)

// slice_a[k · 16 + r] holds rows 4r .. 4r + 3 of the block at column k of the slice: the
// inner loop reads one vec4 of A and one of W per k.
var<workgroup> slice_a: array<vec4<f32>, 256>;
var<workgroup> slice_w: array<vec4<f32>, 256>;

// acc[r][c] = Σ_k A[row0 + 4·ty + r, k] W[col0 + 4·tx + c, k] for the invocation (tx, ty) =
// (lid % 16, lid / 16). Rows at or past `rows` and columns at or past `cols` read a valid
// neighbour (their results are not stored), so the loop has no branches. Call from uniform
// control flow: it synchronises the workgroup.
fn tile_product(lid: u32, img: u32, row0: u32, col0: u32, rows: u32, cols: u32, k4: u32) -> array<vec4<f32>, 4> {
    let tx = lid % 16u;
    let ty = lid / 16u;
    // Each invocation stages one vec4 of A and one of W per slice: row lid / 4, quad lid % 4.
    let lr = lid / 4u;
    let lq = lid % 4u;
    let a_row = min(row0 + lr, rows - 1u);
    let w_row = min(col0 + lr, cols - 1u);
    var acc: array<vec4<f32>, 4>;
    for (var s = 0u; s < k4; s += SLICE4) {
        let av = load_a(img, a_row, s + lq);
        let wv = load_w(w_row, s + lq);
        for (var c = 0u; c < 4u; c++) {
            let at = (lq * 4u + c) * 16u + lr / 4u;
            slice_a[at][lr % 4u] = av[c];
            slice_w[at][lr % 4u] = wv[c];
        }
        workgroupBarrier();
        for (var k = 0u; k < 16u; k++) {
            let a = slice_a[k * 16u + ty];
            let w = slice_w[k * 16u + tx];
            acc[0] += a.x * w;
            acc[1] += a.y * w;
            acc[2] += a.z * w;
            acc[3] += a.w * w;
        }
        workgroupBarrier();
    }
    return acc;
}
