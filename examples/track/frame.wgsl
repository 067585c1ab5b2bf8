// The frame in grey, dimmed, so that no track colour occurs in it.
@group(0) @binding(0) var frame: texture_2d<f32>;
@group(0) @binding(1) var frame_sampler: sampler;

struct Background {
    @builtin(position) position: vec4<f32>,
    @location(0) uv: vec2<f32>,
}

@vertex
fn background(@builtin(vertex_index) v: u32) -> Background {
    let uv = vec2<f32>(f32((v << 1u) & 2u), f32(v & 2u));
    var out: Background;
    out.position = vec4<f32>(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 0.0, 1.0);
    out.uv = uv;
    return out;
}

@fragment
fn grey(in: Background) -> @location(0) vec4<f32> {
    let c = textureSample(frame, frame_sampler, in.uv).rgb;
    let g = 0.7 * dot(c, vec3<f32>(0.299, 0.587, 0.114));
    return vec4<f32>(g, g, g, 1.0);
}
