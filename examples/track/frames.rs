//! Where the frames come from: a folder of images, or a camera gliding over one image (a
//! moving homography), synthesised on the CPU.

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};

/// One frame: row-major RGB bytes.
pub struct Frame {
    pub rgb: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

/// A sequence of frames.
#[derive(Clone)]
pub enum Source {
    /// Image files in name order, each resized to `size`.
    Folder {
        paths: Vec<PathBuf>,
        size: (u32, u32),
    },
    /// Views of `image` through [`Source::homography`], `size` pixels, without end.
    Synth {
        image: image::RgbImage,
        size: (u32, u32),
    },
}

/// Frames of the synthetic camera path per period (about 8 px of motion per frame at 640 ×
/// 480: what a hand-held camera does at 30 FPS).
const PERIOD: f32 = 120.0;

impl Source {
    /// The images of `dir` (`jpg`, `jpeg`, `png`), in name order; `size` or the first one's.
    pub fn folder(dir: &Path, size: Option<(u32, u32)>) -> Result<Self, String> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| format!("{}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
                ["jpg", "jpeg", "png"].contains(&ext.to_ascii_lowercase().as_str())
            })
            .collect();
        paths.sort();
        let Some(first) = paths.first() else {
            return Err(format!("{}: no jpg or png images", dir.display()));
        };
        let size = match size {
            Some(s) => s,
            None => {
                image::image_dimensions(first).map_err(|e| format!("{}: {e}", first.display()))?
            }
        };
        Ok(Self::Folder { paths, size })
    }

    /// A camera path over `path` seen at `size`.
    pub fn synth(path: &Path, size: (u32, u32)) -> Result<Self, String> {
        let image = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
        // The view covers about 1/1.6 of the image's width: scale it so that a frame pixel is
        // about one image pixel (no aliasing, a fast warp).
        let w = (size.0 as f32 * 1.6).round() as u32;
        let h = (w as f32 * image.height() as f32 / image.width() as f32).round() as u32;
        let h = h.max((size.1 as f32 * 1.6) as u32);
        let image = image
            .resize_exact(w, h, image::imageops::FilterType::Triangle)
            .to_rgb8();
        Ok(Self::Synth { image, size })
    }

    /// Frames in the sequence (`None`: without end).
    pub fn len(&self) -> Option<usize> {
        match self {
            Self::Folder { paths, .. } => Some(paths.len()),
            Self::Synth { .. } => None,
        }
    }

    /// The frames' size.
    pub fn size(&self) -> (u32, u32) {
        match self {
            Self::Folder { size, .. } | Self::Synth { size, .. } => *size,
        }
    }

    /// Frame `t`.
    pub fn frame(&self, t: usize) -> Result<Frame, String> {
        match self {
            Self::Folder { paths, size } => {
                let p = &paths[t];
                let im = image::open(p).map_err(|e| format!("{}: {e}", p.display()))?;
                let im = if (im.width(), im.height()) == *size {
                    im.to_rgb8()
                } else {
                    im.resize_exact(size.0, size.1, image::imageops::FilterType::Triangle)
                        .to_rgb8()
                };
                Ok(Frame {
                    width: im.width(),
                    height: im.height(),
                    rgb: im.into_raw(),
                })
            }
            Self::Synth { image, size } => {
                Ok(warp(image, *size, Self::homography(image, *size, t)))
            }
        }
    }

    /// Frame `t`'s pixels → the image's pixels: a slow orbit with a little roll, zoom and
    /// tilt (a plane seen by a moving camera).
    pub fn homography(image: &image::RgbImage, size: (u32, u32), t: usize) -> Mat3 {
        let phase = std::f32::consts::TAU * t as f32 / PERIOD;
        let (iw, ih) = (image.width() as f32, image.height() as f32);
        let (fw, fh) = (size.0 as f32, size.1 as f32);
        let centre = Vec3::new(
            iw / 2.0 + 0.12 * iw * phase.sin(),
            ih / 2.0 + 0.10 * ih * (0.7 * phase).sin(),
            1.0,
        );
        let roll = 0.08 * (0.45 * phase).sin();
        let zoom = 1.0 + 0.08 * (0.9 * phase).cos();
        let tilt = 0.15 / fw * (0.6 * phase).sin();
        let to_centre = Mat3::from_translation(glam::Vec2::new(-fw / 2.0, -fh / 2.0));
        let perspective = Mat3::from_cols(
            Vec3::new(1.0, 0.0, tilt),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        );
        let rotate = Mat3::from_angle(roll) * Mat3::from_scale(glam::Vec2::splat(1.0 / zoom));
        let place = Mat3::from_translation(centre.truncate());
        place * rotate * perspective * to_centre
    }
}

/// `image` seen through `h` (frame → image pixels, pixel centres at integers), bilinear,
/// edges clamped.
fn warp(image: &image::RgbImage, size: (u32, u32), h: Mat3) -> Frame {
    let (iw, ih) = (image.width() as i64, image.height() as i64);
    let src = image.as_raw();
    let mut rgb = Vec::with_capacity((size.0 * size.1 * 3) as usize);
    for y in 0..size.1 {
        for x in 0..size.0 {
            let p = h * Vec3::new(x as f32, y as f32, 1.0);
            let (sx, sy) = (p.x / p.z, p.y / p.z);
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let at = |dx: i64, dy: i64, c: usize| {
                let xi = (x0 as i64 + dx).clamp(0, iw - 1);
                let yi = (y0 as i64 + dy).clamp(0, ih - 1);
                src[((yi * iw + xi) * 3) as usize + c] as f32
            };
            for c in 0..3 {
                let top = at(0, 0, c) * (1.0 - fx) + at(1, 0, c) * fx;
                let bottom = at(0, 1, c) * (1.0 - fx) + at(1, 1, c) * fx;
                rgb.push((top * (1.0 - fy) + bottom * fy).round() as u8);
            }
        }
    }
    Frame {
        rgb,
        width: size.0,
        height: size.1,
    }
}
