//! Extractors by name: images (RGB8 or grey pixels with a row stride, or a file) to
//! features.

use std::borrow::Cow;
use std::ffi::{c_char, CString};
use std::path::PathBuf;

use lightglue_wgpu::io::image::{self as image_io, LoadOptions};
use lightglue_wgpu::pipeline::PipelineConfig;
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{extract, ExtractOptions, Extractor, ExtractorKind};

use crate::args;
use crate::context::LgContext;
use crate::features::LgFeatures;
use crate::handles::{self, Handle};
use crate::status::{guard, Failure, LgStatus, Outcome};

/// A feature extractor on a context's GPU (opaque): DISK, an ALIKED model or SuperPoint, with its
/// options fixed when it is made. Made by `lg_extractor_new`, freed by `lg_extractor_free`.
/// May be shared between threads (their extractions run one at a time).
pub struct LgExtractor {
    inner: Box<dyn Extractor>,
    options: ExtractOptions,
    name: CString,
}

impl Handle for LgExtractor {
    const KIND: &'static str = "LgExtractor";
}

/// How an extractor extracts (`lg_extract_options_default()`: the `lightglue match`
/// command's defaults). Start from the defaults and change fields: later versions may add
/// some.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct LgExtractOptions {
    /// Keypoints kept at most, the strongest (default 2048); 0 keeps all the extractor finds.
    pub max_keypoints: u32,
    /// Long side of the image as the extractor sees it (default 1024; an antialiased
    /// resize); 0 keeps the image's size. Keypoints are in the original image's pixels.
    pub resize: u32,
    /// Keypoints need a score strictly above this when `use_detection_threshold` is set;
    /// else the extractor's default (0 for DISK's logits, 0.2 for ALIKED's scores).
    pub detection_threshold: f32,
    /// Whether `detection_threshold` is used (default false).
    pub use_detection_threshold: bool,
}

/// The defaults: 2048 keypoints, 1024 px long side, the extractor's threshold.
#[no_mangle]
pub extern "C" fn lg_extract_options_default() -> LgExtractOptions {
    let d = ExtractOptions::default();
    LgExtractOptions {
        max_keypoints: d.max_keypoints.unwrap_or(0) as u32,
        resize: d.resize.unwrap_or(0),
        detection_threshold: 0.0,
        use_detection_threshold: false,
    }
}

impl LgExtractOptions {
    fn options(&self) -> ExtractOptions {
        ExtractOptions {
            max_keypoints: (self.max_keypoints > 0).then_some(self.max_keypoints as usize),
            resize: (self.resize > 0).then_some(self.resize),
            detection_threshold: self
                .use_detection_threshold
                .then_some(self.detection_threshold),
        }
    }
}

/// The extractor named `name` (`what` in messages) and the pipeline settings it runs with
/// (checked as the command checks them: `aliked-t16` is refused, its 64-D descriptors fit no
/// released matcher).
pub(crate) fn settings(name: &str, extract: ExtractOptions) -> Outcome<PipelineConfig> {
    let kind: ExtractorKind = name.parse().map_err(Failure::from)?;
    let config = PipelineConfig {
        extractor: kind,
        extract,
        ..PipelineConfig::default()
    };
    config.check()?;
    Ok(config)
}

/// The weights file `p`: in `dir` when given, else from the weights cache (fetched first
/// when missing there), as the command's `--weights-dir` does.
pub(crate) fn weights_file(dir: Option<&str>, p: Pretrained) -> Outcome<PathBuf> {
    match dir {
        Some(d) => Ok(PathBuf::from(d).join(p.cache_name())),
        None => p.path().map_err(Failure::loading),
    }
}

/// Makes the extractor `name` (`"disk"`, `"aliked-n16"`, `"aliked-n16rot"`, `"aliked-n32"`,
/// `"superpoint"`; `"aliked-t16"` is refused: no released matcher takes its 64-D descriptors) on `context`
/// with `options` (NULL: `lg_extract_options_default()`), its weights from `weights_dir`
/// (`disk_depth.safetensors`, `aliked_n16.safetensors`, `superpoint.safetensors`, ...; NULL
/// or "": the weights cache,
/// `~/.cache/lightglue-wgpu`, fetched on first use). Compiles its GPU kernels (seconds on
/// lavapipe the first time).
///
/// On success `*out` is a new extractor the caller owns (free it with `lg_extractor_free`);
/// on failure NULL. `LG_INVALID_INPUT` for an unknown name or a bad option,
/// `LG_WEIGHTS_UNAVAILABLE` when the weights cannot be read or fetched.
///
/// # Safety
/// `name` and `weights_dir` are NULL or NUL-terminated; `options` is NULL or valid for a
/// read; `out` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_extractor_new(
    context: *const LgContext,
    name: *const c_char,
    weights_dir: *const c_char,
    options: *const LgExtractOptions,
    out: *mut *mut LgExtractor,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let context = handles::get(context, "context")?;
        let name = args::string(name, "name")?;
        let dir = args::optional_string(weights_dir, "weights_dir")?;
        let options = options
            .as_ref()
            .copied()
            .unwrap_or_else(|| lg_extract_options_default());
        let config = settings(name, options.options())?;
        let file = weights_file(dir, config.extractor.weights())?;
        let inner =
            extract::from_file(&context.gpu, config.extractor, file).map_err(Failure::loading)?;
        *out = handles::publish(LgExtractor {
            inner,
            options: config.extract,
            name: CString::new(config.extractor.name()).unwrap_or_default(),
        });
        Ok(())
    })
}

/// The extractor's name (`"disk"`, `"aliked-n16"`, ...), owned by the extractor (valid
/// until it is freed); NULL for a handle that is not a live extractor.
#[no_mangle]
pub extern "C" fn lg_extractor_name(extractor: *const LgExtractor) -> *const c_char {
    match handles::get(extractor, "extractor") {
        Ok(e) => e.name.as_ptr(),
        Err(_) => std::ptr::null(),
    }
}

/// `height` rows of `row_bytes` bytes, `stride` bytes apart (0: `row_bytes`), at `pixels`:
/// borrowed when the rows are contiguous, else copied together.
unsafe fn rows<'a>(
    pixels: *const u8,
    width: u32,
    height: u32,
    channels: usize,
    stride: usize,
) -> Outcome<Cow<'a, [u8]>> {
    if width == 0 || height == 0 {
        return Err(Failure::invalid(format!(
            "image of {width} × {height} pixels"
        )));
    }
    let row = args::product(width as usize, channels, "row bytes")?;
    let stride = if stride == 0 { row } else { stride };
    if stride < row {
        return Err(Failure::invalid(format!(
            "stride {stride} is less than a row's {row} bytes ({width} pixels × {channels})"
        )));
    }
    let total = args::product(stride, height as usize - 1, "image bytes")?
        .checked_add(row)
        .ok_or_else(|| Failure::invalid("image bytes overflow"))?;
    let all = args::slice(pixels, total, "pixels")?;
    if stride == row {
        return Ok(Cow::Borrowed(all));
    }
    Ok(Cow::Owned(
        all.chunks(stride)
            .flat_map(|r| &r[..row])
            .copied()
            .collect(),
    ))
}

impl LgExtractor {
    fn extract(&self, rgb: &[u8], width: u32, height: u32) -> Outcome<*mut LgFeatures> {
        let f = self.inner.extract_rgb8(rgb, width, height, &self.options)?;
        Ok(handles::publish(LgFeatures::from(f)))
    }
}

/// Extracts the features of an RGB image: `height` rows of `width` pixels of 3 bytes (R, G,
/// B), each row `stride` bytes after the one before (0: `3 × width`, packed rows). Read
/// without a copy when packed. Keypoints come back in these pixels (OpenCV's convention:
/// pixel centres at integers).
///
/// On success `*out` is a new feature set the caller owns (free it with
/// `lg_features_free`); on failure NULL. `LG_INVALID_INPUT` for NULL pixels, a zero size, a
/// stride below a row, an image too small for the extractor.
///
/// # Safety
/// `pixels` is NULL or valid for reads of `stride × (height − 1) + 3 × width` bytes; `out`
/// is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_extract_rgb8(
    extractor: *const LgExtractor,
    pixels: *const u8,
    width: u32,
    height: u32,
    stride: usize,
    out: *mut *mut LgFeatures,
) -> LgStatus {
    extract_rows(extractor, pixels, width, height, stride, 3, out)
}

/// [`lg_extract_rgb8`] of a grey image: one byte per pixel, rows `stride` bytes apart (0:
/// `width`), expanded to RGB (a copy) as the extractors take it.
///
/// # Safety
/// `pixels` is NULL or valid for reads of `stride × (height − 1) + width` bytes; `out` is
/// NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_extract_gray8(
    extractor: *const LgExtractor,
    pixels: *const u8,
    width: u32,
    height: u32,
    stride: usize,
    out: *mut *mut LgFeatures,
) -> LgStatus {
    extract_rows(extractor, pixels, width, height, stride, 1, out)
}

/// [`lg_extract_rgb8`] and [`lg_extract_gray8`]: `channels` bytes a pixel (grey expanded).
///
/// # Safety
/// As theirs.
unsafe fn extract_rows(
    extractor: *const LgExtractor,
    pixels: *const u8,
    width: u32,
    height: u32,
    stride: usize,
    channels: usize,
    out: *mut *mut LgFeatures,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let e = handles::get(extractor, "extractor")?;
        let mut px = rows(pixels, width, height, channels, stride)?;
        if channels == 1 {
            px = Cow::Owned(px.iter().flat_map(|&v| [v, v, v]).collect());
        }
        *out = e.extract(&px, width, height)?;
        Ok(())
    })
}

/// Reads a JPEG or PNG file, turned upright by its EXIF orientation (as the `lightglue`
/// command and OpenCV's `imread` do), and extracts its features (keypoints in the upright
/// image's pixels).
///
/// On success `*out` is a new feature set the caller owns (free it with
/// `lg_features_free`); on failure NULL. `LG_INVALID_INPUT` for a file that cannot be read or
/// decoded (the message names it).
///
/// # Safety
/// `path` is NULL (refused) or NUL-terminated; `out` is NULL (refused) or valid for a
/// write.
#[no_mangle]
pub unsafe extern "C" fn lg_extract_file(
    extractor: *const LgExtractor,
    path: *const c_char,
    out: *mut *mut LgFeatures,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let e = handles::get(extractor, "extractor")?;
        let path = args::string(path, "path")?;
        let image = image_io::load(path, &LoadOptions::default())?;
        let rgb = &image.rgb;
        *out = e
            .extract(rgb.as_raw(), rgb.width(), rgb.height())
            .map_err(|f| f.context(path))?;
        Ok(())
    })
}

/// Frees an extractor (NULL: nothing to do). `LG_INVALID_INPUT` for a handle that is not a
/// live extractor.
///
/// # Safety
/// None beyond the call's contract: the handle is looked up before it is used.
#[no_mangle]
pub unsafe extern "C" fn lg_extractor_free(extractor: *mut LgExtractor) -> LgStatus {
    guard(|| handles::release(extractor, "extractor"))
}
