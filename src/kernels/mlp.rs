//! `shaders/mlp.wgsl`: LayerNorm + GELU between the update MLP's two linear layers.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{kernels, read, write, GpuContext, Recorder};
use crate::model::Precision;
use crate::shader;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    eps: f32,
    n1: u32,
    image4: u32,
}

kernels! {
    /// The LayerNorm + GELU kernel.
    pub struct LayerNormGelu from "mlp" with Params {
        kernel: "layernorm_gelu",
        rows: "layernorm_gelu_rows",
    }
}

impl LayerNormGelu {
    /// [`Self::new`] with the rows of [`Self::record_images`] stored at `precision` (the
    /// tiled kernels' hidden layer); [`Self::record`] stays f32.
    pub fn with_precision(gpu: &GpuContext, precision: Precision) -> Result<Self> {
        crate::kernels::tiled::check_precision(gpu, precision)?;
        let src = shader!("mlp");
        let c = crate::kernels::tiled::precision_consts(precision);
        Ok(Self {
            kernel: gpu.pipelines().get::<Params>(&src, "layernorm_gelu", &[])?,
            rows: gpu
                .pipelines()
                .get::<Params>(&src, "layernorm_gelu_rows", c)?,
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
            n1: 0,
            image4: 0,
        };
        rec.dispatch(
            &self.kernel,
            &params,
            &[read("gamma", gamma), read("beta", beta), write("h", h)],
            self.kernel.groups([n, 1, 1]),
        );
    }

    /// [`Self::record`] for both images' rows of one buffer, image 1's `image` elements after
    /// image 0's, with a workgroup per row (the tiled kernels' layout and a GPU's access
    /// pattern).
    pub fn record_images(
        &self,
        rec: &mut Recorder,
        gamma: &wgpu::Buffer,
        beta: &wgpu::Buffer,
        (h, image): (&wgpu::Buffer, u32),
        n: [u32; 2],
    ) {
        assert!(
            image.is_multiple_of(4),
            "{}: vec4 alignment",
            self.rows.name
        );
        let params = Params {
            n: n[0],
            eps: 1e-5,
            n1: n[1],
            image4: image / 4,
        };
        rec.dispatch(
            &self.rows,
            &params,
            &[read("gamma", gamma), read("beta", beta), write("h", h)],
            [n[0].max(n[1]), 2, 1],
        );
    }
}
