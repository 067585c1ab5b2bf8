// Probe of what a kernel assumes when it reduces over subgroup lanes: numbering the
// invocations subgroup_id · subgroup_size + subgroup_invocation_id covers the 256 of a
// workgroup once, every subgroup has at least `lanes` invocations, and shuffling with XOR
// masks below `lanes` reaches the invocation of that number XOR the mask.

struct Params {
    lanes: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> seen: array<atomic<u32>, 256>;
@group(0) @binding(2) var<storage, read_write> wrong: array<atomic<u32>, 4>;

@compute @workgroup_size(256)
fn main(
    @builtin(subgroup_id) subgroup: u32,
    @builtin(subgroup_size) size: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let me = subgroup * size + lane;
    if (me < 256u) {
        atomicAdd(&seen[me], 1u);
    } else {
        atomicAdd(&wrong[0], 1u);
    }
    if (size < p.lanes) {
        atomicAdd(&wrong[1], 1u);
    }
    for (var mask = 1u; mask < p.lanes; mask <<= 1u) {
        if (subgroupShuffleXor(me, mask) != (me ^ mask)) {
            atomicAdd(&wrong[2], 1u);
        }
    }
}
