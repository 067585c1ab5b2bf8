// Exclusive prefix sum over one workgroup of SCAN_WG invocations (Hillis-Steele in workgroup
// memory), of two counters at once. Call it from uniform control flow: it has barriers.
// Afterwards scan_part[SCAN_WG - 1] holds the workgroup's total.

const SCAN_WG: u32 = 256u;
var<workgroup> scan_part: array<vec2<u32>, SCAN_WG>;

fn workgroup_scan(lid: u32, own: vec2<u32>) -> vec2<u32> {
    scan_part[lid] = own;
    workgroupBarrier();
    for (var off = 1u; off < SCAN_WG; off *= 2u) {
        var v = vec2<u32>(0u);
        if (lid >= off) {
            v = scan_part[lid - off];
        }
        workgroupBarrier();
        scan_part[lid] += v;
        workgroupBarrier();
    }
    return scan_part[lid] - own;
}

// The contiguous run of `n` items that invocation `lid` sums and writes: [x, y), empty past
// the end.
fn scan_run(lid: u32, n: u32) -> vec2<u32> {
    let per = (n + SCAN_WG - 1u) / SCAN_WG;
    let start = min(lid * per, n);
    return vec2<u32>(start, min(start + per, n));
}
