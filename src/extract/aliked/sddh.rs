//! `shaders/extract/aliked/sddh.wgsl`: ALIKED's descriptor head at the keypoints, in chunks
//! of keypoints whose scratch fits one storage binding.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{kernels, read, write, GpuContext, Recorder};

use super::layers::{Level, Size};
use super::weights::SddhWeights;

/// Mirrors `Params` in `sddh.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    wp: u32,
    hp: u32,
    pad_x: u32,
    pad_y: u32,
    w: u32,
    h: u32,
    dim: u32,
    quarter: u32,
    m: u32,
    k: u32,
    kp0: u32,
    chunk: u32,
    max_offset: f32,
    o_w0: u32,
    o_b0: u32,
    o_w1: u32,
    o_b1: u32,
    o_sf: u32,
    o_agg: u32,
    _pad: u32,
    levels: [Level; 3],
}

kernels! {
    /// The compiled kernels.
    pub struct SddhKernels from "extract/aliked/sddh" with Params {
        offsets: "offsets_conv",
        sample: "sample",
        transform: "transform",
        describe: "describe",
    }
}

/// SDDH's weights in one buffer, and their offsets.
pub struct Sddh {
    kernels: SddhKernels,
    wts: wgpu::Buffer,
    offsets: [u32; 6],
    /// C.
    pub dim: u32,
    /// M.
    pub m: u32,
    /// K.
    pub k: u32,
}

/// Where the dense network left what SDDH reads.
pub struct FeatureLevels<'a> {
    /// Level 1, `[C/4][hp][wp]`.
    pub x1: &'a wgpu::Buffer,
    /// Levels 2–4, packed.
    pub packed: &'a wgpu::Buffer,
    /// Their layout in `packed`.
    pub levels: [Level; 3],
    /// The padded size.
    pub padded: Size,
    /// InputPadder's columns and rows before the image.
    pub pad: (u32, u32),
    /// The image (the unpadded map).
    pub image: Size,
    /// Channels held by level 1 (C/4; C when `x1` holds the whole feature map, as the
    /// kernel tests give it).
    pub quarter: u32,
}

/// The keypoints SDDH describes and where it writes.
pub struct Keypoints<'a> {
    /// The detection state (`[3]`: the count).
    pub state: &'a wgpu::Buffer,
    /// `[cap, 2]` in [−1, 1].
    pub normalized: &'a wgpu::Buffer,
    /// Slots.
    pub cap: u32,
    /// Out: `[cap, C]` L2-normalised descriptors.
    pub descriptors: &'a wgpu::Buffer,
}

/// Per-keypoint scratch.
pub struct SddhBuffers {
    offsets: wgpu::Buffer,
    samples: wgpu::Buffer,
    /// Keypoints per chunk.
    chunk: u32,
}

impl SddhBuffers {
    /// `[cap][2M]` sampling offsets in pixels (x in `0..M`, y in `M..2M`), clamped (tests).
    pub fn offsets(&self) -> &wgpu::Buffer {
        &self.offsets
    }
}

impl Sddh {
    /// Uploads the weights and compiles the kernels.
    pub fn new(gpu: &GpuContext, w: &SddhWeights, m: u32) -> Result<Self> {
        let dim = w.sf.cout;
        let mut all = Vec::new();
        let mut offsets = [0u32; 6];
        let mut sf_t = vec![0f32; dim * dim];
        for o in 0..dim {
            for i in 0..dim {
                sf_t[i * dim + o] = w.sf.weight[o * dim + i];
            }
        }
        // offset_conv.0 as [2M][K·K][C]: a tap's channels contiguous, read as vec4.
        let (m2, taps) = (w.offset0.cout, w.offset0.taps);
        let mut w0 = vec![0f32; m2 * taps * dim];
        for j in 0..m2 {
            for c in 0..dim {
                for t in 0..taps {
                    w0[(j * taps + t) * dim + c] = w.offset0.weight[(j * dim + c) * taps + t];
                }
            }
        }
        let parts: [&[f32]; 6] = [
            &w0,
            &w.offset0.bias,
            &w.offset1.weight,
            &w.offset1.bias,
            &sf_t,
            &w.agg,
        ];
        for (i, part) in parts.iter().enumerate() {
            // Whole vec4s: the kernels read the weights as vec4.
            all.resize(all.len().next_multiple_of(4), 0.0);
            offsets[i] = all.len() as u32;
            all.extend_from_slice(part);
        }
        Ok(Self {
            kernels: SddhKernels::new(gpu)?,
            wts: gpu.upload("aliked.sddh", &all)?,
            offsets,
            dim: dim as u32,
            m,
            k: (w.offset0.taps as f64).sqrt() as u32,
        })
    }

    /// Scratch for `cap` keypoints, chunked to fit the device's binding limit.
    pub fn buffers(&self, gpu: &GpuContext, cap: u32) -> Result<SddhBuffers> {
        let limits = gpu.limits();
        let max = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        // Samples and their transforms: 2·M·C floats per keypoint.
        let per = 2 * self.m as u64 * self.dim as u64 * 4;
        // transform's grid: C/8 invocations per 8 samples, 64 per workgroup, 65,535
        // workgroups; describe takes 4 keypoints at a time.
        let grid = 65_535 * 64 * 64 / (self.m as u64 * self.dim as u64);
        let cap4 = cap.max(1).next_multiple_of(4) as u64;
        let chunk = ((max / per).min(grid) / 4 * 4).clamp(4, cap4) as u32;
        Ok(SddhBuffers {
            offsets: gpu.storage(
                "aliked.sddh.offsets",
                cap.max(1) as u64 * 2 * self.m as u64 * 4,
            )?,
            samples: gpu.storage("aliked.sddh.samples", chunk as u64 * per)?,
            chunk,
        })
    }

    /// Records the descriptors of `kp` from `f`.
    pub fn record(&self, rec: &mut Recorder, f: &FeatureLevels, kp: &Keypoints, b: &SddhBuffers) {
        let o = self.offsets;
        let base = Params {
            wp: f.padded.w,
            hp: f.padded.h,
            pad_x: f.pad.0,
            pad_y: f.pad.1,
            w: f.image.w,
            h: f.image.h,
            dim: self.dim,
            quarter: f.quarter,
            m: self.m,
            k: self.k,
            chunk: b.chunk,
            max_offset: f.image.w.max(f.image.h) as f32 / 4.0,
            o_w0: o[0],
            o_b0: o[1],
            o_w1: o[2],
            o_b1: o[3],
            o_sf: o[4],
            o_agg: o[5],
            levels: f.levels,
            ..Default::default()
        };
        let k = &self.kernels;
        // What the offsets and the sampling both read: the maps and the keypoints.
        let maps = [
            read("x1", f.x1),
            read("levels", f.packed),
            read("state", kp.state),
            read("kpts_norm", kp.normalized),
        ];
        let mut kp0 = 0;
        while kp0 < kp.cap {
            let n = b.chunk.min(kp.cap - kp0);
            let p = Params { kp0, ..base };
            rec.stage("aliked.sddh.offsets");
            let offsets = [
                read("wts", &self.wts),
                read("wts4", &self.wts),
                write("offsets", &b.offsets),
            ];
            rec.dispatch(&k.offsets, &p, &[&maps[..], &offsets].concat(), [n, 1, 1]);
            rec.stage("aliked.sddh.sample");
            let sample = [read("offsets", &b.offsets), write("samples", &b.samples)];
            rec.dispatch(&k.sample, &p, &[&maps[..], &sample].concat(), [n, 1, 1]);
            rec.stage("aliked.sddh.transform");
            rec.dispatch(
                &k.transform,
                &p,
                &[
                    read("state", kp.state),
                    read("wts4", &self.wts),
                    write("samples", &b.samples),
                ],
                // 8 rows × 8 channels per invocation.
                k.transform.groups([n * self.m * self.dim / 64, 1, 1]),
            );
            rec.stage("aliked.sddh.describe");
            rec.dispatch(
                &k.describe,
                &p,
                &[
                    read("state", kp.state),
                    read("wts4", &self.wts),
                    read("samples", &b.samples),
                    write("desc", kp.descriptors),
                ],
                [n.div_ceil(4), 1, 1],
            );
            kp0 += n;
        }
    }
}

impl Sddh {
    /// Loop iterations of the worst invocation: the offset conv's C·K² per output, or the
    /// aggregation's M·C.
    pub fn loop_iterations(&self) -> u64 {
        let patch = (self.dim * self.k * self.k) as u64;
        let agg = (self.m * self.dim) as u64;
        (patch + 2 * self.dim as u64 + 64).max(agg + 33)
    }
}
