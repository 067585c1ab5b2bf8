// Reading register tiles at a dynamic index, for shaders that keep their accumulators in
// arrays indexed by constants only (an array indexed dynamically anywhere lives in memory,
// which lavapipe reads lane by lane).
//
// Why at all: such a tile is usually stored by an unrolled loop, one store per element, and
// on lavapipe every non-uniform load or store is a per-lane loop of its own in the compiled
// code; a few dozen of them multiply the shader's compile time (DISK's 5×5 convolution took
// 112 s cold for its 128 stores). A store loop the driver cannot unroll, reading the tile by
// selects, compiles one store instead, and runs once per invocation.
//
// Mesa unrolls loops with a constant trip count, so such a loop is bounded by
// `min(N, arrayLength(&buffer))`: the same N whenever the buffer holds the rows written (a
// store past its end would be dropped anyway), but known only at dispatch.

// The (j % 4)-th of four vec4s; sel8 and sel16 take a tile by value (free once
// inlined).
fn sel4(a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, d: vec4<f32>, j: u32) -> vec4<f32> {
    let odd = (j & 1u) != 0u;
    return select(select(a, b, odd), select(c, d, odd), (j & 2u) != 0u);
}

fn sel8(acc: array<vec4<f32>, 8>, j: u32) -> vec4<f32> {
    let lo = sel4(acc[0], acc[1], acc[2], acc[3], j);
    let hi = sel4(acc[4], acc[5], acc[6], acc[7], j);
    return select(lo, hi, (j & 4u) != 0u);
}

fn sel16(acc: array<vec4<f32>, 16>, j: u32) -> vec4<f32> {
    return sel4(
        sel4(acc[0], acc[1], acc[2], acc[3], j),
        sel4(acc[4], acc[5], acc[6], acc[7], j),
        sel4(acc[8], acc[9], acc[10], acc[11], j),
        sel4(acc[12], acc[13], acc[14], acc[15], j),
        j >> 2u,
    );
}
