//! CPU references of the kernels, written to follow the math of the official PyTorch code.
//!
//! For tests and debugging, not a fallback: each function is the oracle for the kernel of the
//! same name in [`crate::kernels`].

pub mod disk;
pub mod linear;
