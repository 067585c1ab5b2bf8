// The frame and its tracks, drawn from the matcher's buffers where they are (vertex
// pulling): one instance per match of a `GpuMatches` list, its endpoints read from the two
// frames' keypoint buffers.

struct Style {
    size: vec2<f32>,        // frame pixels
    half_width: f32,        // of a track segment, pixels
    head: f32,              // half the side of the square at the newest end; 0: none
    colour: vec4<f32>,
    head_colour: vec4<f32>,
}

@group(0) @binding(0) var<uniform> style: Style;
@group(0) @binding(1) var<storage, read> pairs: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> from_points: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read> to_points: array<vec2<f32>>;

struct Out {
    @builtin(position) position: vec4<f32>,
    @location(0) colour: vec4<f32>,
}

// Keypoints have pixel centres at integers (OpenCV's convention).
fn clip(p: vec2<f32>) -> vec4<f32> {
    let q = (p + 0.5) / style.size * 2.0 - 1.0;
    return vec4<f32>(q.x, -q.y, 0.0, 1.0);
}

// Two triangles over (along, across) in [0, 1] × [-1, 1].
const QUAD = array<vec2<f32>, 6>(
    vec2<f32>(0.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
    vec2<f32>(0.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(0.0, 1.0),
);

// Vertices 0-5: the segment from the older frame's keypoint to the newer's; 6-11: a square
// on the newer one.
@vertex
fn track(@builtin(vertex_index) v: u32, @builtin(instance_index) k: u32) -> Out {
    let m = pairs[k];
    let a = from_points[m.x];
    let b = to_points[m.y];
    let c = QUAD[v % 6u];
    var out: Out;
    if (v < 6u) {
        let d = b - a;
        let len = length(d);
        let along = select(vec2<f32>(1.0, 0.0), d / len, len > 1e-3);
        let across = vec2<f32>(-along.y, along.x);
        out.position = clip(mix(a, b, c.x) + across * c.y * style.half_width);
        out.colour = style.colour;
    } else {
        out.position = clip(b + vec2<f32>(2.0 * c.x - 1.0, c.y) * style.head);
        out.colour = style.head_colour;
    }
    return out;
}

@fragment
fn paint(in: Out) -> @location(0) vec4<f32> {
    return in.colour;
}
