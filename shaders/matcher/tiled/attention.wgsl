// Multi-head attention, FlashAttention-2 style (shared/flash.wgsl), with the row reductions
// in workgroup memory: it runs on any device, whatever its subgroups.

#import shared/constants
#import shared/pairs
#import shared/flash

// Each invocation's partial max or sum, read by the 8 invocations of its query.
var<workgroup> part: array<f32, QUERIES * LANES>;

fn row_max(me: u32, v: f32) -> f32 {
    part[me] = v;
    workgroupBarrier();
    let row = me - me % LANES;
    var m = part[row];
    for (var t = 1u; t < LANES; t++) {
        m = max(m, part[row + t]);
    }
    return m;
}

fn row_sum(me: u32, v: f32) -> f32 {
    part[me] = v;
    workgroupBarrier();
    let row = me - me % LANES;
    var s = 0.0;
    for (var t = 0u; t < LANES; t++) {
        s += part[row + t];
    }
    return s;
}

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    attend(lid, wg, lid);
}
