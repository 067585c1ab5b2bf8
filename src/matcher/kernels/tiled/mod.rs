//! The GPU variant of the matcher's kernels (`shaders/matcher/tiled/`): workgroup-tiled products with
//! fused epilogues, one FlashAttention-style kernel for self- and cross-attention, and an
//! assignment head that keeps per-block partials instead of a similarity matrix. Every
//! dispatch covers both images (workgroup z), so a full layer is 12 dispatches.
//!
//! Chosen per adapter (`MatcherConfig::kernels`): GPUs want these; software Vulkan, where
//! workgroup memory and barriers cost more than they save, keeps the kernels beside this
//! module.

pub mod assignment;
pub mod attention;
pub mod product;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::matcher::Precision;

/// Rows and columns of a workgroup's block (`TILE` in `shaders/shared/tiles.wgsl`).
pub const TILE: u32 = 64;

/// The specialisation that stores activations at `precision` (`F16=1`, see
/// `src/gpu/compose.rs`), for kernels that take other constants too.
pub fn precision_consts(precision: Precision) -> &'static [(&'static str, u32)] {
    match precision {
        Precision::F32 => &[],
        Precision::F16 => &[(crate::gpu::F16, 1)],
    }
}

/// Whether the device can store activations at `precision`: f16 needs `SHADER_F16`, which
/// the context requests wherever the adapter has it.
pub fn check_precision(gpu: &GpuContext, precision: Precision) -> Result<()> {
    if precision == Precision::F16 && !gpu.features().contains(wgpu::Features::SHADER_F16) {
        return Err(Error::InvalidInput(format!(
            "precision f16 needs SHADER_F16, which {} does not have: use f32",
            gpu.adapter().name
        )));
    }
    Ok(())
}

/// Whether the device can run the tiled kernels: 256 invocations and 16 KiB of workgroup
/// memory per workgroup, 8 storage buffers per dispatch (WebGPU's defaults), and the
/// `max_storage_buffer_binding_size` check the matcher does anyway.
pub fn supported(gpu: &GpuContext) -> Result<(), String> {
    let l = gpu.limits();
    let need = [
        (
            "max_compute_invocations_per_workgroup",
            l.max_compute_invocations_per_workgroup,
            256,
        ),
        (
            "max_compute_workgroup_size_x",
            l.max_compute_workgroup_size_x,
            256,
        ),
        (
            "max_compute_workgroup_storage_size",
            l.max_compute_workgroup_storage_size,
            16384,
        ),
        (
            "max_storage_buffers_per_shader_stage",
            l.max_storage_buffers_per_shader_stage,
            8,
        ),
    ];
    for (name, have, want) in need {
        if have < want {
            return Err(format!("{name} is {have}, the tiled kernels need {want}"));
        }
    }
    Ok(())
}
