// Counts kept on the GPU (src/gpu/counts.rs): slot s of `counts` holds a few u32 counts (the
// model keeps each image's live points there), and for each registered grid rule the
// indirect dispatch size that follows from them. Work that depends on a count the GPU has
// just computed can so be recorded and submitted before the host has read it.
//
// One invocation: it writes the slot's counts, then every rule's arguments, so nothing
// needs a barrier. Entry i of the new slot is, by `how[i]`:
//   0: entry i of slot `source` (unchanged)
//   1: value[i] (given by the host)
//   2: src[src_offset + i · src_stride] (a counter another kernel computed)
// and the first `clear` words of src are then zeroed, so that the next counting starts from
// zero without a clear command between dispatches.

struct Params {
    slot: u32,
    source: u32,
    rules: u32,
    clear: u32,
    src_stride: u32,
    src_offset: u32,
    _pad0: u32,
    _pad1: u32,
    how: vec4<u32>,
    value: vec4<u32>,
}

// A rule: groups (x, y, z) with groups[axis] = ceil(count / per_group), where count is entry
// `entry` of the slot, or the largest entry when `entry` is 0xffffffff. Mirrored by `GridRule`.
struct Rule {
    x: u32,
    y: u32,
    z: u32,
    axis: u32,
    per_group: u32,
    entry: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> rules: array<Rule>;
@group(0) @binding(2) var<storage, read_write> counts: array<vec4<u32>>;  // [slots]
@group(0) @binding(3) var<storage, read_write> src: array<u32>;
@group(0) @binding(4) var<storage, read_write> args: array<u32>;         // [slots, rules, 3]

const ENTRIES: u32 = 2u;

@compute @workgroup_size(1)
fn update() {
    var c = counts[p.source];
    for (var i = 0u; i < ENTRIES; i++) {
        if (p.how[i] == 1u) {
            c[i] = p.value[i];
        } else if (p.how[i] == 2u) {
            c[i] = src[p.src_offset + i * p.src_stride];
        }
    }
    counts[p.slot] = c;
    for (var i = 0u; i < p.clear; i++) {
        src[i] = 0u;
    }
    let largest = max(c.x, c.y);
    for (var k = 0u; k < p.rules; k++) {
        let r = rules[k];
        var count = largest;
        if (r.entry < ENTRIES) {
            count = c[r.entry];
        }
        var g = vec3<u32>(r.x, r.y, r.z);
        g[r.axis] = (count + r.per_group - 1u) / r.per_group;
        let at = (p.slot * p.rules + k) * 3u;
        args[at] = g.x;
        args[at + 1u] = g.y;
        args[at + 2u] = g.z;
    }
}
