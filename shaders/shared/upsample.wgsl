// nn.Upsample(mode="bilinear", align_corners=True) at one output pixel, as torch's CPU kernel
// computes it: source = scale · index with scale = (in − 1)/(out − 1) (f32, given by the
// host), the lower corner by truncation, the upper one clamped to the last row or column.

// Where output pixel (x, y) reads a `w × h` level: corners and weights.
struct Taps {
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    lx: f32,
    ly: f32,
}

fn upsample_taps(w: u32, h: u32, scale: vec2<f32>, x: u32, y: u32) -> Taps {
    let sx = scale.x * f32(x);
    let sy = scale.y * f32(y);
    let x0 = u32(sx);
    let y0 = u32(sy);
    return Taps(x0, select(x0, x0 + 1u, x0 + 1u < w), y0, select(y0, y0 + 1u, y0 + 1u < h),
                sx - f32(x0), sy - f32(y0));
}

// One ALIKED level upsampled to the full (padded) resolution: its data starts at float
// `base` of the buffer holding it, `size` is its (w, h), `scale` its align_corners scale.
struct Level {
    base: u32,
    plane: u32, // floats per plane
    size: vec2<u32>,
    scale: vec2<f32>,
    _pad: vec2<u32>,
}
