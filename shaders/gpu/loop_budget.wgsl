// Probe of a driver's loop budget. Mesa's lavapipe up to at least 22.3 stops every loop of an
// invocation, silently, once that invocation has taken 65,535 loop iterations in total (all
// loops together; loops the compiler unrolls do not count). Two loops bounded by a storage
// value, which no compiler can unroll, count how far each got.

struct Params {
    step: u32,   // 1: each iteration counts once (a uniform, so the sum cannot be folded)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> bound: array<u32>;        // [first, second]
@group(0) @binding(2) var<storage, read_write> count: array<u32>;  // iterations each took

@compute @workgroup_size(1)
fn main() {
    var first = 0u;
    for (var i = 0u; i < bound[0]; i++) {
        first += p.step;
    }
    var second = 0u;
    for (var i = 0u; i < bound[1]; i++) {
        second += p.step;
    }
    count[0] = first;
    count[1] = second;
}
