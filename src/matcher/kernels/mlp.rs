//! `shaders/matcher/mlp.wgsl`: LayerNorm + GELU between the update MLP's two linear layers.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{kernels, read, write, Counts, GpuContext, GridRule, Recorder};
use crate::matcher::Precision;
use crate::shader;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    eps: f32,
    slot: u32,
    image4: u32,
}

kernels! {
    /// The LayerNorm + GELU kernel over one image's rows, f32 (the per-point set).
    pub struct LayerNormGelu from "matcher/mlp" with Params {
        kernel: "layernorm_gelu",
    }
}

kernels! {
    /// The LayerNorm + GELU kernel over both images' live rows, a workgroup per row (the
    /// tiled set).
    pub struct LayerNormGeluRows from "matcher/mlp" with Params {
        rows: "layernorm_gelu_rows",
    }
}

impl LayerNormGeluRows {
    /// [`Self::new`] with the rows stored at `precision` (the tiled kernels' hidden layer).
    pub fn with_precision(gpu: &GpuContext, precision: Precision) -> Result<Self> {
        crate::matcher::kernels::tiled::check_precision(gpu, precision)?;
        let src = shader!("matcher/mlp");
        let c = crate::matcher::kernels::tiled::precision_consts(precision);
        Ok(Self {
            rows: gpu
                .pipelines()
                .get::<Params>(&src, "layernorm_gelu_rows", c)?,
        })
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
            slot: 0,
            image4: 0,
        };
        rec.dispatch(
            &self.kernel,
            &params,
            &[read("gamma", gamma), read("beta", beta), write("h", h)],
            self.kernel.groups([n, 1, 1]),
        );
    }
}

impl LayerNormGeluRows {
    /// The grid of [`Self::record_images`]: a workgroup per row of either image.
    pub const GRID: GridRule = GridRule::largest([0, 2, 1], 0, 1);

    /// [`LayerNormGelu::record`] for the live rows of both images (`live`) in one buffer, image 1's
    /// `image` elements after image 0's, with a workgroup per row (the tiled kernels' layout
    /// and a GPU's access pattern).
    pub fn record_images(
        &self,
        rec: &mut Recorder,
        gamma: &wgpu::Buffer,
        beta: &wgpu::Buffer,
        (h, image): (&wgpu::Buffer, u32),
        live: &Counts,
    ) {
        assert!(
            image.is_multiple_of(4),
            "{}: vec4 alignment",
            self.rows.name
        );
        let params = Params {
            n: 0,
            eps: 1e-5,
            slot: live.slot,
            image4: image / 4,
        };
        let binds = [
            read("gamma", gamma),
            read("beta", beta),
            write("h", h),
            read("live", live.buffer),
        ];
        rec.dispatch_on(&self.rows, &params, &binds, live.grid(Self::GRID));
    }
}
