// The matches as a list, for callers that keep them on the GPU (lightglue.py: `valid0 =
// matches0 > -1`, `matches = stack([where(valid0), matches0[valid0]])`, `mscores =
// mscores0[valid0]`): the pairs (i, matches0[i]) in the order of i, their scores, and the
// arguments of an indirect draw with one instance per match.
//
// One workgroup scans image 0's outputs over its original points (a prefix sum, not atomics,
// so the list has the read-back path's order).

struct Params {
    n: u32,          // points of image 0
    capacity: u32,   // entries the list holds
    vertices: u32,   // vertex_count of the draw arguments
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> matches0: array<i32>;
@group(0) @binding(2) var<storage, read> mscores0: array<f32>;
@group(0) @binding(3) var<storage, read_write> pairs: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> scores: array<f32>;
// [vertex_count, instance_count, first_vertex, first_instance, matches, 0, 0, 0]
@group(0) @binding(5) var<storage, read_write> draw: array<u32, 8>;

#import shared/scan

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    let run = scan_run(lid, p.n);
    var total = 0u;
    for (var i = run.x; i < run.y; i++) {
        total += u32(matches0[i] >= 0);
    }
    var at = workgroup_scan(lid, vec2<u32>(total, 0u)).x;
    for (var i = run.x; i < run.y; i++) {
        let j = matches0[i];
        if (j >= 0) {
            if (at < p.capacity) {
                pairs[at] = vec2<u32>(i, u32(j));
                scores[at] = mscores0[i];
            }
            at += 1u;
        }
    }
    if (lid == 0u) {
        let count = scan_part[SCAN_WG - 1u].x;
        draw[0] = p.vertices;
        draw[1] = min(count, p.capacity);
        draw[2] = 0u;
        draw[3] = 0u;
        draw[4] = count;
    }
}
