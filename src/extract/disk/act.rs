//! Activations on the GPU: channel planes with a zero border, split over buffers.

use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// Zero border around each plane: the 5×5 convolutions' "same" padding.
pub const BORDER: u32 = 2;
/// Columns are rounded up to a multiple of this (the widest convolution tile).
pub const TILE_X_MAX: u32 = 16;
/// Rows are rounded up to a multiple of this (the tallest convolution tile).
pub const TILE_Y_MAX: u32 = 8;

/// Layout of one channel plane: pixel (x, y) is at `(y + 2)·stride + x + 2`; everything
/// outside the `w × h` interior is zero, so a convolution tile reads without bounds checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Geometry {
    /// Interior width.
    pub w: u32,
    /// Interior height.
    pub h: u32,
    /// Row stride in floats (a multiple of 4, so rows are vec4-aligned).
    pub stride: u32,
    /// Rows per plane.
    pub rows: u32,
}

impl Geometry {
    /// The layout of a `w × h` plane.
    pub fn new(w: u32, h: u32) -> Self {
        Self {
            w,
            h,
            stride: w.next_multiple_of(TILE_X_MAX) + 2 * BORDER,
            rows: h.next_multiple_of(TILE_Y_MAX) + 2 * BORDER,
        }
    }

    /// Floats per plane (a multiple of 4).
    pub fn plane(&self) -> u32 {
        self.stride * self.rows
    }

    /// Offset of interior pixel (x, y) in its plane.
    pub fn index(&self, x: u32, y: u32) -> usize {
        ((y + BORDER) * self.stride + x + BORDER) as usize
    }

    /// The layout of the half-resolution level (avg-pool 2×2).
    pub fn half(&self) -> Self {
        Self::new(self.w / 2, self.h / 2)
    }
}

/// Channels `c0 .. c0 + n` of an activation in one buffer.
#[derive(Debug)]
pub struct ChannelBlock {
    /// `n` planes of the activation's geometry.
    pub buffer: wgpu::Buffer,
    /// First channel.
    pub c0: u32,
    /// Number of channels.
    pub n: u32,
}

/// A `channels × h × w` activation, as consecutive chunks of planes.
#[derive(Debug)]
pub struct Act {
    /// Plane layout.
    pub geom: Geometry,
    /// Channels in all.
    pub channels: u32,
    /// Chunks in channel order.
    pub chunks: Vec<ChannelBlock>,
}

impl Act {
    /// Zeroed planes for `channels` channels, as few buffers as the device's storage-binding
    /// limit allows (chunks hold a multiple of 4 channels, except the last, unless fewer
    /// than 4 planes fit a binding).
    pub fn new(gpu: &GpuContext, label: &str, geom: Geometry, channels: u32) -> Result<Self> {
        let limits = gpu.limits();
        let max = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let plane_bytes = geom.plane() as u64 * 4;
        let fit = (max / plane_bytes).min(u32::MAX as u64) as u32;
        let per = if fit >= channels {
            channels
        } else if fit >= 4 {
            fit / 4 * 4
        } else {
            fit
        };
        if per == 0 && channels > 0 {
            return Err(Error::TooLarge(format!(
                "{label}: a {}×{} channel plane ({plane_bytes} bytes) does not fit a storage binding of {max} bytes \
                 (resize the image)",
                geom.w, geom.h
            )));
        }
        Self::with_chunks(gpu, label, geom, channels, per)
    }

    /// Zeroed planes in chunks of `per` channels (tests use small chunks).
    pub fn with_chunks(
        gpu: &GpuContext,
        label: &str,
        geom: Geometry,
        channels: u32,
        per: u32,
    ) -> Result<Self> {
        let plane_bytes = geom.plane() as u64 * 4;
        let mut chunks = Vec::new();
        let mut c0 = 0;
        while c0 < channels {
            let n = per.min(channels - c0);
            let buffer = gpu.storage(
                &format!("{label}[{c0}..{}]", c0 + n),
                n as u64 * plane_bytes,
            )?;
            chunks.push(ChannelBlock { buffer, c0, n });
            c0 += n;
        }
        Ok(Self {
            geom,
            channels,
            chunks,
        })
    }

    /// Bytes of GPU memory held.
    pub fn bytes(&self) -> u64 {
        self.chunks.iter().map(|c| c.buffer.size()).sum()
    }

    /// Uploads `[channels][h][w]` values into the interior (the border stays as it is).
    pub fn upload(&self, gpu: &GpuContext, data: &[f32]) {
        let g = self.geom;
        let (w, h) = (g.w as usize, g.h as usize);
        assert_eq!(data.len(), self.channels as usize * w * h, "upload size");
        for chunk in &self.chunks {
            let mut planes = vec![0f32; (chunk.n * g.plane()) as usize];
            for c in 0..chunk.n as usize {
                let src = &data[(chunk.c0 as usize + c) * w * h..][..w * h];
                let dst = &mut planes[c * g.plane() as usize..][..g.plane() as usize];
                for y in 0..h {
                    let o = g.index(0, y as u32);
                    dst[o..o + w].copy_from_slice(&src[y * w..(y + 1) * w]);
                }
            }
            gpu.write(&chunk.buffer, 0, &planes);
        }
    }

    /// Reads the padded planes back, `[channels][rows][stride]` (tests and debugging).
    pub fn download_padded(&self, gpu: &GpuContext) -> Result<Vec<f32>> {
        let mut out = Vec::new();
        for chunk in &self.chunks {
            out.extend(gpu.read::<f32>(
                &chunk.buffer,
                0,
                (chunk.n * self.geom.plane()) as usize,
            )?);
        }
        Ok(out)
    }

    /// Reads the interior back, `[channels][h][w]` (tests and debugging).
    pub fn download(&self, gpu: &GpuContext) -> Result<Vec<f32>> {
        let g = self.geom;
        let (w, h) = (g.w as usize, g.h as usize);
        let padded = self.download_padded(gpu)?;
        let mut out = Vec::with_capacity(self.channels as usize * w * h);
        for plane in padded.chunks_exact(g.plane() as usize) {
            for y in 0..h {
                let o = g.index(0, y as u32);
                out.extend_from_slice(&plane[o..o + w]);
            }
        }
        Ok(out)
    }
}
