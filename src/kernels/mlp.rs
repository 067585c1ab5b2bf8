//! `shaders/mlp.wgsl`: LayerNorm + GELU between the update MLP's two linear layers.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{read, write, GpuContext, Kernel, Recorder};
use crate::shader;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    eps: f32,
    _pad: [u32; 2],
}

/// The LayerNorm + GELU kernel.
pub struct LayerNormGelu {
    kernel: Arc<Kernel>,
}

impl LayerNormGelu {
    /// Compiles (or fetches) the kernel.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Ok(Self {
            kernel: gpu
                .pipelines()
                .get::<Params>(&shader!("mlp"), "layernorm_gelu", &[])?,
        })
    }

    /// `h = GELU(LayerNorm(h) · γ + β)` in place over `n` rows of 512.
    pub fn record(
        &self,
        rec: &mut Recorder,
        gamma: &wgpu::Buffer,
        beta: &wgpu::Buffer,
        h: &wgpu::Buffer,
        n: u32,
    ) {
        let params = Params {
            n,
            eps: 1e-5,
            _pad: [0; 2],
        };
        rec.dispatch(
            &self.kernel,
            &params,
            &[read("gamma", gamma), read("beta", beta), write("h", h)],
            self.kernel.groups([n, 1, 1]),
        );
    }
}
