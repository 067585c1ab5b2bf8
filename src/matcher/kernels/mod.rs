//! One module per WGSL kernel family: the host side of each shader in `shaders/matcher/`,
//! those of the per-point and the tiled set in `per_point/` and `tiled/`.
//!
//! Each module owns its parameter block (mirroring the shader's `Params`; keep them in sync),
//! picks the kernel's variant for the adapter, and records dispatches. The CPU reference of
//! each kernel lives under the same name in `crate::cpu` (feature `cpu-reference`).

pub mod compact;
pub mod confidence;
pub mod filter;
pub mod linear;
pub mod match_list;
pub mod mlp;
pub mod pairs;
pub mod per_point;
pub mod rotary;
pub mod tiled;

/// A row-major matrix window inside a buffer: `rows × cols` floats starting at column
/// `offset` of rows `stride` floats apart.
#[derive(Clone, Copy, Debug)]
pub struct MatView<'a> {
    /// The buffer holding the matrix.
    pub buffer: &'a wgpu::Buffer,
    /// Distance between rows, in floats.
    pub stride: u32,
    /// First column, in floats.
    pub offset: u32,
    /// Number of columns in the window.
    pub cols: u32,
}

impl<'a> MatView<'a> {
    /// The whole of a `[rows, cols]` matrix.
    pub fn full(buffer: &'a wgpu::Buffer, cols: u32) -> Self {
        Self {
            buffer,
            stride: cols,
            offset: 0,
            cols,
        }
    }

    /// Columns `offset..offset + cols` of a matrix whose rows are `stride` floats.
    pub fn window(buffer: &'a wgpu::Buffer, stride: u32, offset: u32, cols: u32) -> Self {
        Self {
            buffer,
            stride,
            offset,
            cols,
        }
    }
}
