//! Local-feature extractors on the GPU: an image in, keypoints and descriptors out. DISK
//! today (`shaders/extract/disk/`).

pub mod disk;
