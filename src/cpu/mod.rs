//! CPU references of the kernels, written to follow the math of the official PyTorch code.
//!
//! For tests and debugging, not a fallback, and behind the cargo feature `cpu-reference`
//! (the tests enable it through the crate's dev-dependency on itself): each module is the
//! oracle of the shader of the same name (`shaders/<name>.wgsl`, host side in
//! [`crate::matcher::kernels`]), with one function per entry point that follows the shader's buffer
//! layout, and computes in f64 where it stands as the oracle of the shader's f32.
//! Nothing outside this module may depend on it.

pub mod aliked;
pub mod assignment;
pub mod compact;
pub mod confidence;
pub mod cross_attention;
pub mod disk;
pub mod filter;
pub mod linear;
pub mod mlp;
pub mod rotary;
pub mod self_attention;
