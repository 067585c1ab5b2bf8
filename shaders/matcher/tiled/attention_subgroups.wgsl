// Multi-head attention, FlashAttention-2 style (shared/flash.wgsl), with the row reductions
// as subgroup shuffles: no workgroup memory and no barrier for them. For devices with the
// SUBGROUP feature whose subgroups have at least 8 invocations (src/kernels/tiled/attention.rs
// checks, and probes that shuffles reach the invocations this numbering expects).
//
// Invocation `me` = subgroup_id · subgroup_size + subgroup_invocation_id: the 8 invocations of
// a query are then 8 aligned lanes of one subgroup whatever its size (8, 16, 32, 64, 128)
// and however the device lays subgroups over the workgroup, and XOR 1, 2 and 4 stay among them.

#import shared/constants
#import shared/pairs
#import shared/flash

fn row_max(me: u32, v: f32) -> f32 {
    var m = max(v, subgroupShuffleXor(v, 1u));
    m = max(m, subgroupShuffleXor(m, 2u));
    return max(m, subgroupShuffleXor(m, 4u));
}

fn row_sum(me: u32, v: f32) -> f32 {
    var s = v + subgroupShuffleXor(v, 1u);
    s += subgroupShuffleXor(s, 2u);
    return s + subgroupShuffleXor(s, 4u);
}

@compute @workgroup_size(256)
fn main(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(subgroup_size) size: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    attend(lid, wg, subgroup * size + lane);
}
