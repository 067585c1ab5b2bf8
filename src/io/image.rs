//! Reading images as the official pipeline does: JPEG or PNG, turned upright by their EXIF
//! orientation by default (OpenCV's `cv2.imread`, which the official loader calls, applies it),
//! damaged JPEGs refused rather than decoded as noise.
//!
//! ```no_run
//! use lightglue_wgpu::io::image::{load, LoadOptions};
//!
//! let img = load("photo.jpg", &LoadOptions::default())?;
//! println!("{}×{} (stored as {:?})", img.rgb.width(), img.rgb.height(), img.stored_size);
//! # Ok::<(), lightglue_wgpu::Error>(())
//! ```

use std::io::Cursor;
use std::path::Path;

use image::{ImageDecoder, ImageFormat, ImageReader, RgbImage};

use crate::error::{Error, Result};

/// How [`load`] reads an image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoadOptions {
    /// Turn the image upright by its EXIF orientation (default, as `cv2.imread` does);
    /// `false` uses the pixels as stored (`cv2.IMREAD_IGNORE_ORIENTATION`).
    pub apply_exif_orientation: bool,
    /// Smallest width and height accepted (default 16, the least DISK takes).
    pub min_side: u32,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self {
            apply_exif_orientation: true,
            min_side: 16,
        }
    }
}

impl LoadOptions {
    /// The defaults with the EXIF orientation ignored (a CLI's `--ignore-exif`).
    pub fn ignore_exif() -> Self {
        Self {
            apply_exif_orientation: false,
            ..Self::default()
        }
    }
}

/// What [`read_header`] finds without decoding the pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageHeader {
    /// Width and height as [`load`] returns the image (after the orientation, when applied).
    pub size: [u32; 2],
    /// Width and height as stored in the file.
    pub stored_size: [u32; 2],
    /// The EXIF orientation tag's value (1 to 8; 1 when there is none).
    pub orientation: u8,
    /// Whether the orientation was applied (it swaps width and height for 5 to 8).
    pub oriented: bool,
    /// The raw EXIF block (TIFF layout, without the `Exif\0\0` prefix), when the file has one.
    pub exif: Option<Vec<u8>>,
}

/// A decoded image.
#[derive(Clone, Debug)]
pub struct LoadedImage {
    /// The pixels, upright when the orientation was applied.
    pub rgb: RgbImage,
    /// Width and height as stored in the file.
    pub stored_size: [u32; 2],
    /// The EXIF orientation tag's value (1 to 8; 1 when there is none).
    pub orientation: u8,
    /// The raw EXIF block (TIFF layout), when the file has one.
    pub exif: Option<Vec<u8>>,
}

fn invalid(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::InvalidInput(format!("{}: {what}", path.display()))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn format_of(path: &Path, bytes: &[u8]) -> Result<ImageFormat> {
    let format =
        image::guess_format(bytes).map_err(|_| invalid(path, "not a JPEG or PNG image"))?;
    if !matches!(format, ImageFormat::Jpeg | ImageFormat::Png) {
        return Err(invalid(
            path,
            format!("{format:?} images are not supported (JPEG or PNG)"),
        ));
    }
    Ok(format)
}

fn orientation_code(o: image::metadata::Orientation) -> u8 {
    o.to_exif()
}

fn strip_exif_prefix(mut exif: Vec<u8>) -> Vec<u8> {
    if exif.starts_with(b"Exif\0\0") {
        exif.drain(..6);
    }
    exif
}

struct Opened<'b> {
    decoder: Box<dyn ImageDecoder + 'b>,
    orientation: image::metadata::Orientation,
    exif: Option<Vec<u8>>,
}

fn open_decoder<'b>(path: &Path, bytes: &'b [u8], format: ImageFormat) -> Result<Opened<'b>> {
    let reader = ImageReader::with_format(Cursor::new(bytes), format);
    let mut decoder = reader.into_decoder().map_err(|e| invalid(path, e))?;
    let exif = decoder
        .exif_metadata()
        .ok()
        .flatten()
        .map(strip_exif_prefix);
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    Ok(Opened {
        decoder: Box::new(decoder),
        orientation,
        exif,
    })
}

fn oriented_size(stored: [u32; 2], code: u8, apply: bool) -> [u32; 2] {
    if apply && code >= 5 {
        [stored[1], stored[0]]
    } else {
        stored
    }
}

/// Reads an image's size, orientation and EXIF block without decoding its pixels (a JPEG's
/// structure is checked all the same, so that a damaged file fails here).
pub fn read_header(path: impl AsRef<Path>, options: &LoadOptions) -> Result<ImageHeader> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    let format = format_of(path, &bytes)?;
    if format == ImageFormat::Jpeg {
        check_jpeg(&bytes).map_err(|e| invalid(path, e))?;
    }
    let opened = open_decoder(path, &bytes, format)?;
    let (w, h) = opened.decoder.dimensions();
    let code = orientation_code(opened.orientation);
    let size = oriented_size([w, h], code, options.apply_exif_orientation);
    check_size(path, size, options)?;
    Ok(ImageHeader {
        size,
        stored_size: [w, h],
        orientation: code,
        oriented: options.apply_exif_orientation && code != 1,
        exif: opened.exif,
    })
}

fn check_size(path: &Path, [w, h]: [u32; 2], options: &LoadOptions) -> Result<()> {
    let m = options.min_side;
    if w < m || h < m {
        return Err(invalid(
            path,
            format!("{w}×{h} pixels; DISK needs at least {m}×{m}"),
        ));
    }
    Ok(())
}

/// Reads a JPEG or PNG as RGB, upright by its EXIF orientation unless
/// [`LoadOptions::apply_exif_orientation`] is off. Grey images are expanded, alpha dropped.
pub fn load(path: impl AsRef<Path>, options: &LoadOptions) -> Result<LoadedImage> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    load_from_memory(path, &bytes, options)
}

/// [`load`] from bytes in memory; `path` names the image in messages.
pub fn load_from_memory(
    path: impl AsRef<Path>,
    bytes: &[u8],
    options: &LoadOptions,
) -> Result<LoadedImage> {
    let path = path.as_ref();
    let format = format_of(path, bytes)?;
    // The JPEG decoder conceals damage (a truncated scan becomes grey, garbage decodes as
    // noise); the file's structure is checked first so that such files are refused.
    if format == ImageFormat::Jpeg {
        check_jpeg(bytes).map_err(|e| invalid(path, e))?;
    }
    let opened = open_decoder(path, bytes, format)?;
    let (w, h) = opened.decoder.dimensions();
    let code = orientation_code(opened.orientation);
    check_size(
        path,
        oriented_size([w, h], code, options.apply_exif_orientation),
        options,
    )?;
    let mut img =
        image::DynamicImage::from_decoder(opened.decoder).map_err(|e| invalid(path, e))?;
    if options.apply_exif_orientation {
        img.apply_orientation(opened.orientation);
    }
    Ok(LoadedImage {
        rgb: img.to_rgb8(),
        stored_size: [w, h],
        orientation: code,
        exif: opened.exif,
    })
}

/// Walks a JPEG's markers: segments must fit the file, the entropy-coded data between them
/// may only hold stuffed bytes (FF 00) and restart markers, every marker must be one JPEG
/// defines, and the end-of-image marker must be reached. The error says what is wrong.
pub fn check_jpeg(b: &[u8]) -> std::result::Result<(), String> {
    let truncated = || "truncated JPEG (no end-of-image marker)".to_string();
    let mut i = 2;
    loop {
        // A marker, after optional fill bytes.
        if i >= b.len() {
            return Err(truncated());
        }
        if b[i] != 0xff {
            return Err(format!("corrupt JPEG (no marker at byte {i})"));
        }
        while i < b.len() && b[i] == 0xff {
            i += 1;
        }
        let Some(&m) = b.get(i) else {
            return Err(truncated());
        };
        i += 1;
        match m {
            0xd9 => return Ok(()),
            0x01 | 0xd0..=0xd7 => continue,
            0xc0..=0xcf | 0xda..=0xfe => {}
            _ => return Err(format!("corrupt JPEG (marker FF{m:02X} at byte {})", i - 2)),
        }
        let Some(len) = b
            .get(i..i + 2)
            .map(|l| u16::from_be_bytes([l[0], l[1]]) as usize)
        else {
            return Err(truncated());
        };
        if len < 2 {
            return Err(format!("corrupt JPEG (segment length {len} at byte {i})"));
        }
        i += len;
        if m == 0xda {
            // Entropy-coded data up to the next marker that is not a restart.
            loop {
                let Some(&v) = b.get(i) else {
                    return Err(truncated());
                };
                if v == 0xff {
                    match b.get(i + 1) {
                        None => return Err(truncated()),
                        Some(0x00) | Some(0xd0..=0xd7) => i += 2,
                        Some(_) => break,
                    }
                } else {
                    i += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A JPEG with an APP1 EXIF block holding only the orientation tag.
    fn jpeg_with_orientation(w: u32, h: u32, code: u16) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 5) as u8, 90]));
        let mut plain = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut plain, 95)
            .encode_image(&img)
            .unwrap();
        // TIFF, little endian: one IFD with one entry (0x0112 SHORT 1 = code).
        let mut tiff = b"II*\0\x08\0\0\0".to_vec();
        tiff.extend_from_slice(&1u16.to_le_bytes());
        tiff.extend_from_slice(&0x0112u16.to_le_bytes());
        tiff.extend_from_slice(&3u16.to_le_bytes());
        tiff.extend_from_slice(&1u32.to_le_bytes());
        tiff.extend_from_slice(&code.to_le_bytes());
        tiff.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
        let mut app1 = b"Exif\0\0".to_vec();
        app1.extend_from_slice(&tiff);
        let mut out = plain[..2].to_vec();
        out.extend_from_slice(&[0xff, 0xe1]);
        out.extend_from_slice(&((app1.len() + 2) as u16).to_be_bytes());
        out.extend_from_slice(&app1);
        out.extend_from_slice(&plain[2..]);
        out
    }

    #[test]
    fn exif_orientation_is_applied_by_default() {
        let bytes = jpeg_with_orientation(40, 24, 6);
        let img = load_from_memory("r.jpg", &bytes, &LoadOptions::default()).unwrap();
        assert_eq!(img.orientation, 6);
        assert_eq!((img.rgb.width(), img.rgb.height()), (24, 40));
        assert_eq!(img.stored_size, [40, 24]);
        assert!(img.exif.as_ref().unwrap().starts_with(b"II*\0"));
        let raw = load_from_memory("r.jpg", &bytes, &LoadOptions::ignore_exif()).unwrap();
        assert_eq!((raw.rgb.width(), raw.rgb.height()), (40, 24));
        // Rotate 90° clockwise: the stored top-left pixel ends at the top right.
        let (a, b) = (raw.rgb.get_pixel(0, 0), img.rgb.get_pixel(23, 0));
        for k in 0..3 {
            assert!((a[k] as i32 - b[k] as i32).abs() <= 12, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn header_matches_the_decoded_size() {
        let bytes = jpeg_with_orientation(40, 24, 8);
        let dir = std::env::temp_dir().join(format!("lg-imageio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("h.jpg");
        std::fs::write(&p, &bytes).unwrap();
        let h = read_header(&p, &LoadOptions::default()).unwrap();
        assert_eq!(
            (h.size, h.stored_size, h.orientation, h.oriented),
            ([24, 40], [40, 24], 8, true)
        );
        let h = read_header(&p, &LoadOptions::ignore_exif()).unwrap();
        assert_eq!(h.size, [40, 24]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_files_are_refused() {
        let e = load_from_memory("t.jpg", b"not an image", &LoadOptions::default()).unwrap_err();
        assert!(e.to_string().contains("not a JPEG or PNG"), "{e}");
        let bytes = jpeg_with_orientation(40, 24, 1);
        let e = load_from_memory("t.jpg", &bytes[..bytes.len() / 2], &LoadOptions::default())
            .unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
        let small = jpeg_with_orientation(12, 40, 1);
        let e = load_from_memory("s.jpg", &small, &LoadOptions::default()).unwrap_err();
        assert!(e.to_string().contains("16×16"), "{e}");
    }
}
