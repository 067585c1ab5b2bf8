//! What comes in and goes out besides the models: images, the match picture, the pair
//! report, COLMAP databases and hloc's h5 files.

#[cfg(feature = "colmap")]
pub mod colmap;
#[cfg(feature = "colmap")]
pub mod colmap_features;
#[cfg(feature = "hdf5")]
pub mod hloc;
pub mod image;
#[cfg(feature = "serde")]
pub mod report;
pub mod viz;
