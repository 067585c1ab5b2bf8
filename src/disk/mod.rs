//! DISK ("DISK: Learning local features with policy gradient", Tyszkiewicz, Fua and Trulls,
//! NeurIPS 2020) as LightGlue's DISK wrapper runs it, on the GPU.

pub mod act;
pub mod conv;
