// 5×5 "same" convolution with bias (torch.nn.Conv2d(cin, cout, 5, padding="same")), the
// convolution of every DISK U-Net block.
//
// Activations are planar channel planes with a zero border of 2 pixels (the conv's padding)
// and rows/columns rounded up to whole tiles, so the hot loop reads without bounds checks:
// pixel (x, y) of channel c is at c·plane + (y + 2)·stride + x + 2. A buffer holds a chunk of
// the channels (one storage binding cannot hold 80 full-resolution planes); a dispatch reads
// one input chunk and adds to (or, the first, overwrites with bias) its output chunk.
//
// Weights are [cin_total][25][cout4] vec4 (output channels innermost, padded to 4).
//
// Each invocation owns TY rows × TX columns × TO output channels in registers and walks the
// input channel by channel, each input row loaded once (vec4) and used by the up-to-5 output
// rows it touches. lavapipe turns each non-constant buffer load into a per-lane loop, so
// speed follows FMAs per load: big register tiles, no workgroup memory.

struct Params {
    w: u32,          // output width (interior)
    h: u32,          // output height
    tiles_x: u32,    // ceil(w / TX)
    tiles: u32,      // tiles_x · ceil(h / TY)
    stride: u32,     // row stride of input and output planes, floats (multiple of 4)
    plane: u32,      // plane size, floats (multiple of 4)
    cin: u32,        // input channels in this chunk
    w_c0: u32,       // weight row of the chunk's first channel
    cout4: u32,      // weight row width, vec4
    co0: u32,        // first output channel of workgroup row 0 (multiple of 4)
    co_end: u32,     // output channels >= co_end are not written
    out_c0: u32,     // first channel held by the output buffer
    accumulate: u32, // 1: add to the output, 0: overwrite with bias + result
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> inp: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

const TO: u32 = 8u;
const TY: u32 = 4u;
const TX: u32 = 8u;
const TO4: u32 = TO / 4u;
const RX: u32 = TX + 4u;
const RX4: u32 = RX / 4u;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    // No early return: lanes past the end compute the last tile and do not store.
    let t = min(gid.x, p.tiles - 1u);
    let x0 = (t % p.tiles_x) * TX;
    let y0 = (t / p.tiles_x) * TY;
    let co = p.co0 + wg.y * TO;
    let stride4 = p.stride / 4u;
    var acc: array<array<vec4<f32>, TO4>, TY * TX>;
    for (var c = 0u; c < p.cin; c++) {
        var wr: array<array<vec4<f32>, TO4>, 25>;
        let wbase = (p.w_c0 + c) * 25u * p.cout4 + co / 4u;
        for (var k = 0u; k < 25u; k++) {
            for (var o = 0u; o < TO4; o++) {
                wr[k][o] = wts[wbase + k * p.cout4 + o];
            }
        }
        let ibase = (c * p.plane + y0 * p.stride + x0) / 4u;
        for (var iy = 0u; iy < TY + 4u; iy++) {
            var row: array<f32, RX>;
            for (var j = 0u; j < RX4; j++) {
                let v = inp[ibase + iy * stride4 + j];
                row[4u * j] = v.x;
                row[4u * j + 1u] = v.y;
                row[4u * j + 2u] = v.z;
                row[4u * j + 3u] = v.w;
            }
            for (var ky = 0u; ky < 5u; ky++) {
                if (iy >= ky && iy - ky < TY) {
                    let r = iy - ky;
                    for (var kx = 0u; kx < 5u; kx++) {
                        for (var o = 0u; o < TO4; o++) {
                            let wv = wr[ky * 5u + kx][o];
                            for (var px = 0u; px < TX; px++) {
                                acc[r * TX + px][o] = fma(vec4<f32>(row[px + kx]), wv, acc[r * TX + px][o]);
                            }
                        }
                    }
                }
            }
        }
    }
    if (gid.x >= p.tiles) {
        return;
    }
    for (var o = 0u; o < TO4; o++) {
        for (var i = 0u; i < 4u; i++) {
            let ch = co + 4u * o + i;
            if (ch >= p.co_end) {
                break;
            }
            let b = bias[ch];
            let obase = (ch - p.out_c0) * p.plane + 2u * p.stride + 2u;
            for (var r = 0u; r < TY; r++) {
                let y = y0 + r;
                if (y >= p.h) {
                    break;
                }
                for (var px = 0u; px < TX; px++) {
                    let x = x0 + px;
                    if (x >= p.w) {
                        break;
                    }
                    let idx = obase + y * p.stride + x;
                    var v = acc[r * TX + px][o][i];
                    if (p.accumulate != 0u) {
                        v += out[idx];
                    } else {
                        v += b;
                    }
                    out[idx] = v;
                }
            }
        }
    }
}
