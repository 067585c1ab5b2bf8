//! `shaders/self_attention.wgsl`: flash-style multi-head attention within one image.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{GpuContext, Kernel, Recorder};
use crate::shader;
use crate::weights::HEADS;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    scale: f32,
    _pad: [u32; 2],
}

/// The attention kernel, with its query tile chosen for the adapter.
pub struct SelfAttention {
    kernel: Arc<Kernel>,
    tq: u32,
}

impl SelfAttention {
    /// Compiles (or fetches) the variant for this adapter.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        // One query per invocation. Several (TQ > 1, reusing each key/value load) ran 1.5x
        // faster on lavapipe but gave wrong results there beyond about 2,100 keys (only the
        // first query row of each invocation came out right; see the note in
        // docs/BENCHMARKS.md), so TQ stays 1 until that is understood.
        let (tq, tk) = (1, 8);
        Self::with_tiles(gpu, tq, tk)
    }

    /// Specific tiles (queries per invocation, keys per online-softmax block), for tuning.
    pub fn with_tiles(gpu: &GpuContext, tq: u32, tk: u32) -> Result<Self> {
        Ok(Self {
            kernel: gpu.pipelines().get(
                &shader!("self_attention"),
                "main",
                &[("TQ", tq), ("TK", tk)],
            )?,
            tq,
        })
    }

    /// `out = softmax(q kᵀ / √64) v` per head; all `[n, 256]`.
    pub fn record(
        &self,
        rec: &mut Recorder,
        q: &wgpu::Buffer,
        k: &wgpu::Buffer,
        v: &wgpu::Buffer,
        out: &wgpu::Buffer,
        n: u32,
    ) {
        let params = Params {
            n,
            scale: 0.125,
            _pad: [0; 2],
        };
        let groups = [n.div_ceil(self.tq * 64), HEADS as u32, 1];
        rec.dispatch(&self.kernel, &params, &[q, k, v, out], groups);
    }
}
