//! `shaders/mlp.wgsl`: LayerNorm + GELU between the update MLP's two linear layers.

use bytemuck::{Pod, Zeroable};

use crate::gpu::{kernels, read, write, Recorder};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    eps: f32,
    _pad: [u32; 2],
}

kernels! {
    /// The LayerNorm + GELU kernel.
    pub struct LayerNormGelu from "mlp" with Params {
        kernel: "layernorm_gelu",
    }
}

impl LayerNormGelu {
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
