// nn.Upsample(mode="bilinear", align_corners=True) at one output pixel, as torch's CPU kernel
// computes it: source = scale · index with scale = (in − 1)/(out − 1) (f32, given by the
// host), the lower corner by truncation, the upper one clamped to the last row or column.
// Reads plane `base` (w × h floats) of the importer's `levels` buffer.

fn upsample_at(base: u32, w: u32, h: u32, scale: vec2<f32>, x: u32, y: u32) -> f32 {
    let sx = scale.x * f32(x);
    let sy = scale.y * f32(y);
    let x0 = u32(sx);
    let y0 = u32(sy);
    let x1 = select(x0, x0 + 1u, x0 + 1u < w);
    let y1 = select(y0, y0 + 1u, y0 + 1u < h);
    let lx = sx - f32(x0);
    let ly = sy - f32(y0);
    let top = (1.0 - lx) * levels[base + y0 * w + x0] + lx * levels[base + y0 * w + x1];
    let bottom = (1.0 - lx) * levels[base + y1 * w + x0] + lx * levels[base + y1 * w + x1];
    return (1.0 - ly) * top + ly * bottom;
}

// One ALIKED level upsampled to the full (padded) resolution: its planes start at `base`,
// `size` is its (w, h), `scale` its align_corners scale.
struct Level {
    base: u32,
    plane: u32, // floats per plane
    size: vec2<u32>,
    scale: vec2<f32>,
    _pad: vec2<u32>,
}

fn level_at(l: Level, c: u32, x: u32, y: u32) -> f32 {
    return upsample_at(l.base + c * l.plane, l.size.x, l.size.y, l.scale, x, y);
}
