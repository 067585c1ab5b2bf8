// Linear layer y = s·(x Wᵀ) + b, as torch.nn.Linear (lightglue.py: every projection), and the
// same product between two point sets: the cross-attention similarity (paper eq. 5) and the
// assignment scores (eq. 6) are "linear layers" whose weight is the other image's features.
//
// x: [rows, k] read from a column window of a wider row-major buffer; W: [out, k] likewise
// (PyTorch's layout for weights); y: [rows, out] written into a column window of its buffer,
// optionally added to what is there (the residual x += ...). The z workgroup index selects a
// head: it shifts the x, W and y windows by x_head4, w_head4 and y_head.
//
// Each invocation owns a TM×TN register tile and walks k in vec4 steps. Software Vulkan
// (lavapipe) turns every non-uniform buffer load into a per-lane loop, so speed there follows
// FMAs per load: big register tiles, no workgroup memory. The host picks TM/TN per adapter.

struct Params {
    rows: u32,
    k4: u32,          // k / 4
    out: u32,
    x_stride4: u32,   // row stride of x, in vec4
    x_offset4: u32,   // first column of x, in vec4
    w_stride4: u32,
    w_offset4: u32,
    y_stride: u32,    // row stride of y, in floats
    y_offset: u32,    // first column of y, in floats
    x_head4: u32,     // per-head shifts
    w_head4: u32,
    y_head: u32,
    accumulate: u32,  // 1: y += result
    has_bias: u32,
    scale: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

const TM: u32 = 4u;
const TN: u32 = 4u;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let col0 = gid.x * TN;
    let row0 = gid.y * TM;
    let head = gid.z;
    if (col0 >= p.out || row0 >= p.rows) {
        return;
    }
    // Out-of-range rows/columns read a valid neighbour and are not written back, which keeps
    // the inner loop free of branches.
    var xb: array<u32, TM>;
    for (var r = 0u; r < TM; r++) {
        xb[r] = min(row0 + r, p.rows - 1u) * p.x_stride4 + p.x_offset4 + head * p.x_head4;
    }
    var wb: array<u32, TN>;
    for (var c = 0u; c < TN; c++) {
        wb[c] = min(col0 + c, p.out - 1u) * p.w_stride4 + p.w_offset4 + head * p.w_head4;
    }
    var acc: array<array<f32, TN>, TM>;
    for (var kk = 0u; kk < p.k4; kk++) {
        var xv: array<vec4<f32>, TM>;
        for (var r = 0u; r < TM; r++) {
            xv[r] = x[xb[r] + kk];
        }
        for (var c = 0u; c < TN; c++) {
            let wv = w[wb[c] + kk];
            for (var r = 0u; r < TM; r++) {
                acc[r][c] += dot(xv[r], wv);
            }
        }
    }
    for (var r = 0u; r < TM; r++) {
        let row = row0 + r;
        if (row >= p.rows) {
            break;
        }
        for (var c = 0u; c < TN; c++) {
            let col = col0 + c;
            if (col >= p.out) {
                break;
            }
            let i = row * p.y_stride + p.y_offset + head * p.y_head + col;
            var v = acc[r][c] * p.scale;
            if (p.has_bias != 0u) {
                v += b[col];
            }
            if (p.accumulate != 0u) {
                v += y[i];
            }
            y[i] = v;
        }
    }
}
