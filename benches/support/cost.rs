//! A model of the work of one layer and of the assignment head: FLOPs and global-memory bytes
//! per dispatch, from the shapes alone, for both kernel variants. It is a model (each operand
//! read once and each result written once per dispatch, caches ignored; softmax, norms and
//! element-wise work at a few FLOPs per element), used by `benches/matcher.rs` for its
//! roofline estimate and by `docs/BENCHMARKS.md` (checked by `tests/cost.rs`).

/// One dispatch (or a group of identical ones) of the model.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelCost {
    /// The kernel and what it computes.
    pub name: &'static str,
    /// Floating-point operations.
    pub flops: f64,
    /// Bytes read and written in global memory.
    pub bytes: f64,
    /// What bounds it on a GPU: `"product"` (FMA throughput of a tiled product),
    /// `"attention"`, or `"memory"`.
    pub class: &'static str,
}

const D: f64 = 256.0;
const F32: f64 = 4.0;

fn product(name: &'static str, rows: f64, k: f64, out: f64, extra_bytes: f64) -> KernelCost {
    KernelCost {
        name,
        flops: 2.0 * rows * k * out,
        bytes: F32 * (rows * k + k * out + out + rows * out) + extra_bytes,
        class: "product",
    }
}

fn elementwise(name: &'static str, elements: f64, flops_each: f64, bytes: f64) -> KernelCost {
    KernelCost {
        name,
        flops: elements * flops_each,
        bytes,
        class: "memory",
    }
}

/// The kernels of one full layer (self- then cross-attention, both with their update MLP)
/// over `m` and `n` live points, with the tiled (`gpu`) or layered (`cpu`) kernels.
pub fn layer(tiled: bool, m: f64, n: f64) -> Vec<KernelCost> {
    let p = m + n;
    // Softmax work per score: max, exp, sum and the rescaling, ~5 FLOPs.
    let attention = |name, pairs: f64, rows: f64| KernelCost {
        name,
        flops: 4.0 * pairs * D + 5.0 * pairs * 4.0,
        bytes: F32 * rows * 4.0 * D,
        class: "attention",
    };
    let mut v = Vec::new();
    let ffn = |v: &mut Vec<KernelCost>| {
        if tiled {
            v.push(product(
                "ffn: fc0 over [x | m] (K = 512)",
                p,
                2.0 * D,
                2.0 * D,
                0.0,
            ));
        } else {
            v.push(product("ffn: fc0, x half", p, D, 2.0 * D, 0.0));
            // Accumulates into the hidden layer: it is read back.
            v.push(product(
                "ffn: fc0, message half",
                p,
                D,
                2.0 * D,
                F32 * p * 2.0 * D,
            ));
        }
        v.push(elementwise(
            "ffn: LayerNorm + GELU",
            p * 2.0 * D,
            20.0,
            F32 * 2.0 * p * 2.0 * D,
        ));
        v.push(product("ffn: fc1 + residual", p, 2.0 * D, D, F32 * p * D));
    };
    // Self-attention.
    if tiled {
        v.push(product(
            "self: Wqkv + rotary",
            p,
            D,
            3.0 * D,
            F32 * p * 64.0,
        ));
    } else {
        v.push(product("self: Wqkv", p, D, 3.0 * D, 0.0));
        v.push(elementwise(
            "self: rotary split",
            p * 3.0 * D,
            1.0,
            F32 * (6.0 * p * D + p * 64.0),
        ));
    }
    v.push(attention("self: attention", m * m + n * n, p));
    v.push(product("self: out_proj", p, D, D, 0.0));
    ffn(&mut v);
    // Cross-attention.
    v.push(product("cross: to_qk + to_v", p, D, 2.0 * D, 0.0));
    if tiled {
        // Both directions recompute S: the scores twice, the values twice.
        v.push(attention(
            "cross: attention, both directions",
            2.0 * m * n,
            p,
        ));
    } else {
        let sim = F32 * 4.0 * m * n;
        v.push(KernelCost {
            name: "cross: similarity (written)",
            flops: 2.0 * m * n * D,
            bytes: F32 * p * D + sim,
            class: "product",
        });
        // rows and cols each read S twice (the max, then the sums and values).
        v.push(KernelCost {
            name: "cross: softmax rows + cols (S read 4×)",
            flops: 2.0 * 2.0 * m * n * D + 10.0 * 4.0 * m * n,
            bytes: 4.0 * sim + F32 * 2.0 * p * D,
            class: "memory",
        });
    }
    v.push(product("cross: to_out", p, D, D, 0.0));
    ffn(&mut v);
    v
}

/// The assignment head at the exit layer, over `m × n` points.
pub fn assignment(tiled: bool, m: f64, n: f64) -> Vec<KernelCost> {
    let p = m + n;
    let mut v = vec![
        product("final_proj", p, D, D, 0.0),
        product("matchability", p, D, 1.0, 0.0),
    ];
    let blocks = (m / 64.0).ceil() * n + (n / 64.0).ceil() * m;
    if tiled {
        // S recomputed by both passes; per-block partials of 8 bytes each.
        for name in ["S → log-sum-exp partials", "S → P max/argmax partials"] {
            v.push(KernelCost {
                name,
                flops: 2.0 * m * n * D + 10.0 * m * n,
                bytes: F32 * p * D + 8.0 * blocks,
                class: "product",
            });
        }
        v.push(elementwise(
            "partials → rows, columns (×2)",
            2.0 * blocks,
            5.0,
            2.0 * 8.0 * blocks,
        ));
    } else {
        let sim = F32 * m * n;
        v.push(KernelCost {
            name: "S (written, twice with several chunks)",
            flops: 2.0 * m * n * D,
            bytes: F32 * p * D + sim,
            class: "product",
        });
        v.push(elementwise(
            "log-sum-exp and max passes (S read 6×)",
            m * n,
            30.0,
            6.0 * sim,
        ));
    }
    v
}

/// ALIKED's channel widths `[c1, c2, c3, c4]`, descriptor width C and sampling positions M
/// (the official `cfgs` row).
#[derive(Clone, Copy, Debug)]
pub struct AlikedWidths {
    /// Blocks 1–4.
    pub c: [f64; 4],
    /// C.
    pub dim: f64,
    /// M.
    pub m: f64,
}

/// ALIKED on a `w × h` padded image with `k` keypoints, as the crate's kernels do it: the
/// convolutions as products over their input taps (3×3 and 1×1 direct convolutions, register
/// tiles without workgroup tiles, so the per-point efficiency), the deformable blocks'
/// sampling, pooling, the levels' aggregation and the detection as memory passes, and SDDH's
/// four products at the keypoints. Planes are read once and written once per dispatch.
pub fn aliked(a: AlikedWidths, w: f64, h: f64, k: f64) -> Vec<KernelCost> {
    let mut v = Vec::new();
    let cin = [3.0, a.c[0], a.c[1], a.c[2]];
    let scale = [1.0, 2.0, 8.0, 32.0];
    let q = a.dim / 4.0;
    let conv = |v: &mut Vec<KernelCost>, name, px: f64, taps: f64, ci: f64, co: f64| {
        v.push(product(name, px, taps * ci, co, 0.0));
    };
    for i in 0..4 {
        let px = w * h / (scale[i] * scale[i]);
        if i > 0 {
            let from = w * h / (scale[i - 1] * scale[i - 1]);
            v.push(elementwise(
                "avg pool",
                px * cin[i],
                1.0,
                F32 * (from + px) * cin[i],
            ));
            conv(&mut v, "downsample 1×1", px, 1.0, cin[i], a.c[i]);
        }
        for (ci, name) in [(cin[i], "block conv1"), (a.c[i], "block conv2")] {
            if i >= 2 {
                // Offsets (3×3 to 18), columns (9 bilinear reads each), the 1×1 over them.
                conv(&mut v, "offset conv 3×3", px, 9.0, ci, 18.0);
                v.push(elementwise(
                    "deformable sampling",
                    px * ci * 9.0,
                    12.0,
                    F32 * px * (18.0 + ci * 9.0 * 5.0),
                ));
                conv(
                    &mut v,
                    "deformable conv over columns",
                    px,
                    1.0,
                    9.0 * ci,
                    a.c[i],
                );
            } else {
                conv(&mut v, name, px, 9.0, ci, a.c[i]);
            }
        }
        conv(&mut v, "aggregation 1×1", px, 1.0, a.c[i], q);
        conv(&mut v, "score head 1×1 share", px, 1.0, q, 8.0);
    }
    let full = w * h;
    v.push(elementwise(
        "levels upsampled and added",
        full * 8.0,
        12.0,
        F32 * full * 8.0 * 5.0,
    ));
    conv(&mut v, "score head 3×3 8→4", full, 9.0, 8.0, 4.0);
    conv(&mut v, "score head 3×3 4→4", full, 9.0, 4.0, 4.0);
    conv(&mut v, "score head 3×3 4→1", full, 9.0, 4.0, 1.0);
    v.push(elementwise(
        "DKD: NMS (5 passes), candidates, mean",
        full * 7.0,
        25.0,
        F32 * full * 14.0,
    ));
    let patch = 9.0 * a.dim;
    v.push(product(
        "SDDH offsets (K×K conv, 1×1)",
        k,
        patch,
        2.0 * a.m,
        0.0,
    ));
    v.push(elementwise(
        "SDDH samples (4 corners × C, normalised)",
        k * a.m * 4.0 * a.dim,
        6.0,
        F32 * k * a.m * (4.0 * a.dim * 2.0 + a.dim),
    ));
    v.push(product("SDDH sf_conv", k * a.m, a.dim, a.dim, 0.0));
    v.push(product("SDDH aggregation", k, a.m * a.dim, a.dim, 0.0));
    v
}

/// DISK on a `w × h` image with `k` keypoints, as the crate's kernels do it: kornia's U-Net
/// (5×5 convolutions, 3 → 16 → 32 → 64 → 64 → 64 down, 128 → 64, 128 → 64, 96 → 64 up at
/// halving resolutions) as products over their taps (register tiles without workgroup tiles,
/// so the per-point efficiency), instance norms and pooling as memory passes, the last
/// block's heatmap channel everywhere and its 128 descriptor channels at the keypoints only,
/// then the NMS and the top-k selection as memory passes.
pub fn disk(w: f64, h: f64, k: f64) -> Vec<KernelCost> {
    let mut v = Vec::new();
    let down = [3.0, 16.0, 32.0, 64.0, 64.0, 64.0];
    for i in 0..5 {
        let px = w * h / 4f64.powi(i as i32);
        if i > 0 {
            v.push(elementwise(
                "avg pool, norm, PReLU",
                px * down[i],
                8.0,
                F32 * px * down[i] * 6.0,
            ));
        }
        v.push(product(
            "down conv 5×5",
            px,
            25.0 * down[i],
            down[i + 1],
            0.0,
        ));
    }
    for (j, (cin, cout)) in [(128.0, 64.0), (128.0, 64.0), (96.0, 64.0), (80.0, 1.0)]
        .into_iter()
        .enumerate()
    {
        let px = w * h / 4f64.powi(3 - j as i32);
        v.push(elementwise(
            "upsample, norm, PReLU",
            px * cin,
            8.0,
            F32 * px * cin * 6.0,
        ));
        v.push(product("up conv 5×5", px, 25.0 * cin, cout, 0.0));
    }
    v.push(product(
        "descriptors at the keypoints (5×5, 80 → 128)",
        k,
        25.0 * 80.0,
        128.0,
        0.0,
    ));
    v.push(elementwise(
        "NMS, candidates, top-k",
        w * h * 4.0,
        10.0,
        F32 * w * h * 8.0,
    ));
    v
}

/// A GPU for the roofline estimate.
#[derive(Clone, Copy, Debug)]
pub struct Gpu {
    /// Its name.
    pub name: &'static str,
    /// fp32 FMA peak (non-tensor), FLOP/s.
    pub flops: f64,
    /// DRAM bandwidth, bytes/s.
    pub bandwidth: f64,
    /// Streaming multiprocessors: with [`rows_to_fill`], how many points a dispatch needs
    /// before the device is busy.
    pub sms: f64,
}

/// Rows (points of both images) a layer's dispatches need to occupy every SM: the attention
/// kernel, the longest, runs 32 queries of one head per 256-invocation workgroup, 4 heads,
/// so `rows / 8` workgroups, and an SM holds about four: `32 · SMs` rows fill the device.
/// Below that a dispatch takes about as long as at that size (each workgroup's work is the
/// same): a model, not a measurement.
pub fn rows_to_fill(gpu: &Gpu) -> f64 {
    32.0 * gpu.sms
}

/// The two classes of GPU the issues compare against.
pub const GPUS: [Gpu; 2] = [
    Gpu {
        name: "RTX 3080 class (29.8 TFLOP/s, 760 GB/s)",
        flops: 29.8e12,
        bandwidth: 760e9,
        sms: 68.0,
    },
    Gpu {
        name: "H100 SXM class (67 TFLOP/s, 3.35 TB/s)",
        flops: 67e12,
        bandwidth: 3.35e12,
        sms: 132.0,
    },
];

/// Fraction of peak a kernel of `class` reaches in the variant (assumptions, stated in
/// docs/BENCHMARKS.md): WGSL workgroup-tiled sgemm with 4×4 outputs per invocation about half
/// of fp32 peak, the flash attention a third; the layered kernels, without workgroup tiles
/// and with one query per invocation, a sixth and a tenth; bandwidth at 70 %.
pub fn efficiency(tiled: bool, class: &str) -> f64 {
    match (tiled, class) {
        (true, "product") => 0.5,
        (true, "attention") => 0.33,
        (false, "product") => 0.17,
        (false, "attention") => 0.1,
        _ => 0.7,
    }
}

/// Estimated seconds of `k` on `gpu`: the slower of its FLOPs and its bytes at the assumed
/// efficiencies, plus `launch` seconds per dispatch (a dependent dispatch drains the GPU).
pub fn seconds(tiled: bool, k: &KernelCost, gpu: &Gpu, launch: f64) -> f64 {
    let compute = k.flops / (gpu.flops * efficiency(tiled, k.class));
    let memory = k.bytes / (gpu.bandwidth * efficiency(tiled, "memory"));
    compute.max(memory) + launch
}
