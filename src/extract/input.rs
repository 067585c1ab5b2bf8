//! What both extractors do before their networks: the image checked and its resized size,
//! the RGB bytes uploaded, and kornia's antialiased resize (`disk/preprocess.rs`'s kernels)
//! into the network's input planes.

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Recorder};

use super::disk::act::Act;
use super::disk::preprocess::{resized_size, Preprocess, Resampling};

/// The size (w, h) a `width × height` image of `rgb` bytes is resized to (`resize`: the long
/// side, kornia's rule), or why it cannot be: an empty image, a byte count that is not RGB,
/// a resize of 0, a result under `min_side` (`what` names the extractor in the message).
pub fn resized(
    rgb: &[u8],
    width: u32,
    height: u32,
    resize: Option<u32>,
    min_side: u32,
    what: &str,
) -> Result<(u32, u32)> {
    if width == 0 || height == 0 {
        return Err(Error::InvalidInput(format!("image is {width}×{height}")));
    }
    if rgb.len() as u64 != width as u64 * height as u64 * 3 {
        return Err(Error::InvalidInput(format!(
            "{width}×{height} RGB needs {} bytes, got {}",
            width as u64 * height as u64 * 3,
            rgb.len()
        )));
    }
    let dst = match resize {
        Some(0) => return Err(Error::InvalidInput("resize must be positive".into())),
        Some(side) => resized_size(width, height, side),
        None => (width, height),
    };
    if dst.0 < min_side || dst.1 < min_side {
        return Err(Error::InvalidInput(format!(
            "the image is {}×{} after resizing ({width}×{height} before); {what} needs at least {min_side}×{min_side}",
            dst.0, dst.1
        )));
    }
    Ok(dst)
}

/// The input buffers of one image size: the RGB bytes, two scratch planes of the source
/// size for the blur, and the resampling's taps.
pub struct Input {
    rgb: wgpu::Buffer,
    planes: [wgpu::Buffer; 2],
    taps: wgpu::Buffer,
    /// How the image is resampled.
    pub resampling: Resampling,
}

impl Input {
    /// Buffers for `src` resized to `dst`.
    pub fn new(gpu: &GpuContext, label: &str, src: (u32, u32), dst: (u32, u32)) -> Result<Self> {
        let resampling = Resampling::new(src, dst);
        let plane = match resampling.is_identity() {
            true => 4,
            false => src.0 as u64 * src.1 as u64 * 4,
        };
        let rgb_bytes = (src.0 as u64 * src.1 as u64 * 3).next_multiple_of(4);
        Ok(Self {
            rgb: gpu.storage(&format!("{label}.rgb"), rgb_bytes)?,
            planes: [
                gpu.storage(&format!("{label}.plane0"), plane)?,
                gpu.storage(&format!("{label}.plane1"), plane)?,
            ],
            taps: gpu.upload(&format!("{label}.taps"), &resampling.taps())?,
            resampling,
        })
    }

    /// Uploads the image's RGB bytes (queue-ordered before the next submission).
    pub fn upload(&self, gpu: &GpuContext, rgb: &[u8]) {
        let mut bytes = rgb.to_vec();
        bytes.resize(rgb.len().next_multiple_of(4), 0);
        gpu.write(&self.rgb, 0, &bytes);
    }

    /// Records the resized image into `image` (3 planes).
    pub fn record(&self, rec: &mut Recorder, preprocess: &Preprocess, image: &Act) {
        preprocess.record(
            rec,
            &self.resampling,
            &self.rgb,
            &self.planes,
            &self.taps,
            image,
        );
    }

    /// Bytes of GPU memory held.
    pub fn bytes(&self) -> u64 {
        self.rgb.size() + self.planes.iter().map(|p| p.size()).sum::<u64>() + self.taps.size()
    }
}
