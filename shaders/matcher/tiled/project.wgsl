// Projections of the states, both images in one dispatch (GPU variant of linear.wgsl and
// rotary.wgsl's split): Y[img] = [x[img] | m[img]] Wᵀ + b, where x is an image's states and the
// optional m a second block of columns from scratch (the update MLP's first layer takes
// [x | message] as one K = 512 product, eq. 1). The first `rot_cols` columns of Y are turned
// by the rotary encoding (eq. 3-4): the host permutes Wqkv's rows at upload so that Y is
// [q | k | v] with head h of each at columns h·64.., and the pair (2j, 2j+1) of a head turns by
// the angle θ_j of the point, (a, b) -> (a cos - b sin, b cos + a sin).
//
// Workgroup (x, y, z) = (block of columns, block of rows, image). The images' live points are
// slot `slot` of `live` (src/gpu/counts.rs), which the pruning updates on the GPU.

// Scratch activations (m, y): f32, or f16 in the F16=1 variant (src/gpu/compose.rs), which
// halves their traffic; loads widen to f32, so the products and epilogues stay f32.
alias act4 = vec4<f32>;

struct Params {
    slot: u32,        // live[slot] = (points of image 0, of image 1)
    _pad2: u32,
    cols: u32,        // outputs (rows of W)
    k4: u32,          // inner dimension / 4 (64 for x alone, 128 for [x | m])
    y_stride: u32,    // row stride of Y, in floats
    y_image: u32,     // offset of image 1's rows in Y, in floats
    m_stride4: u32,   // row stride of m, in vec4
    m_image4: u32,    // offset of image 1's rows in m, in vec4
    rot_cols: u32,    // leading columns of Y that get the rotary encoding (0, or 512 for q, k)
    has_bias: u32,
    bias4: u32,       // vec4 index of the bias in w
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x0: array<vec4<f32>>;    // [n0, 256]
@group(0) @binding(2) var<storage, read> x1: array<vec4<f32>>;    // [n1, 256]
@group(0) @binding(3) var<storage, read> m: array<act4>;          // columns 256.. of A
// [cols, 4·k4], then the bias at vec4 `bias4` (src/kernels/linear.rs): one binding for both,
// so that the kernel stays within WebGPU's default of 8 storage buffers.
@group(0) @binding(4) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> enc0: array<vec4<f32>>;  // [n0, 32] (cos θ, sin θ)
@group(0) @binding(6) var<storage, read> enc1: array<vec4<f32>>;  // [n1, 32]
@group(0) @binding(7) var<storage, read_write> y: array<act4>;    // y_stride, y_image: vec4-aligned
@group(0) @binding(8) var<storage, read> live: array<vec4<u32>>;

#import shared/constants
#import shared/tiles

fn load_a(img: u32, row: u32, k4: u32) -> vec4<f32> {
    if (k4 >= ROW4) {
        return vec4<f32>(m[img * p.m_image4 + row * p.m_stride4 + k4 - ROW4]);
    }
    if (img == 0u) {
        return x0[row * ROW4 + k4];
    }
    return x1[row * ROW4 + k4];
}

fn load_w(col: u32, k4: u32) -> vec4<f32> {
    return w[col * p.k4 + k4];
}

// (cos θ, sin θ) of pairs j and j + 1 (j even) of a point.
fn angles(img: u32, row: u32, j: u32) -> vec4<f32> {
    if (img == 0u) {
        return enc0[row * 16u + j / 2u];
    }
    return enc1[row * 16u + j / 2u];
}

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let img = wg.z;
    let rows = live[p.slot][img];
    let row0 = wg.y * TILE;
    let col0 = wg.x * TILE;
    // Uniform per workgroup: the blocks past this image's points have nothing to do.
    if (row0 >= rows) {
        return;
    }
    let acc = tile_product(lid, img, row0, col0, rows, p.cols, p.k4);
    let c0 = col0 + 4u * (lid % 16u);
    if (c0 >= p.cols) {
        return;
    }
    var bias = vec4<f32>(0.0);
    if (p.has_bias != 0u) {
        bias = w[p.bias4 + c0 / 4u];
    }
    for (var r = 0u; r < 4u; r++) {
        let row = row0 + 4u * (lid / 16u) + r;
        if (row >= rows) {
            break;
        }
        var v = acc[r] + bias;
        if (c0 < p.rot_cols) {
            // Columns c0 .. c0 + 3 are two rotary pairs of one head: j = (c0 % 64) / 2.
            let j = (c0 % 64u) / 2u;
            let e = angles(img, row, j);
            let e0 = e.xy;
            let e1 = e.zw;
            v = vec4<f32>(
                v.x * e0.x - v.y * e0.y,
                v.y * e0.x + v.x * e0.y,
                v.z * e1.x - v.w * e1.y,
                v.w * e1.x + v.z * e1.y,
            );
        }
        let at = img * p.y_image + row * p.y_stride + c0;
        y[at / 4u] = act4(v);
    }
}
