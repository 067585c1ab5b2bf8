//! The per-point set's own kernels (`shaders/matcher/per_point/`): attention and the
//! assignment with an invocation per point and no workgroup memory, the similarity formed
//! in chunks of rows.

pub mod assignment;
pub mod cross_attention;
pub mod self_attention;
