//! Feature sets: an extraction's result held by the library, or the caller's own arrays
//! read in place.

use lightglue_wgpu::{Features, ImageFeatures};

use crate::args;
use crate::handles::{self, Handle};
use crate::status::{guard, LgStatus, Outcome};

/// One image's features held by the library (opaque): what an extraction returns, or a
/// copy of the caller's arrays (`lg_features_copy`). Read them in place through
/// `lg_features_view`. Freed by `lg_features_free`; may be shared between threads (it is
/// never changed).
pub struct LgFeatures {
    keypoints: Vec<[f32; 2]>,
    descriptors: Vec<f32>,
    scores: Vec<f32>,
    scale_orientation: Option<Vec<[f32; 2]>>,
    descriptor_dim: usize,
    image_size: [f32; 2],
}

impl Handle for LgFeatures {
    const KIND: &'static str = "LgFeatures";
}

impl From<ImageFeatures> for LgFeatures {
    fn from(f: ImageFeatures) -> Self {
        Self {
            image_size: [f.image_size[0] as f32, f.image_size[1] as f32],
            keypoints: f.keypoints,
            descriptors: f.descriptors,
            scores: f.scores,
            scale_orientation: None,
            descriptor_dim: f.descriptor_dim,
        }
    }
}

/// One image's features as arrays: what the matcher reads, without a copy. Fill one over
/// your own arrays (they must stay valid and unchanged while a call reads them), or get one
/// of an `LgFeatures` from `lg_features_view` (valid until that is freed).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct LgFeatureView {
    /// `count` keypoints, (x, y) in pixels: `count × 2` floats. Pixel centres at integers
    /// (OpenCV's convention), as the extractors give them.
    pub keypoints: *const f32,
    /// Descriptors, row-major: `count × descriptor_dim` floats.
    pub descriptors: *const f32,
    /// Detection scores, `count` floats; may be NULL (the matcher does not read them).
    pub scores: *const f32,
    /// (scale, orientation) per keypoint, `count × 2` floats, for models whose positional
    /// encoding takes 4-D keypoints; NULL for the released DISK and ALIKED matchers.
    pub scale_orientation: *const f32,
    /// Number of keypoints (0 is allowed: no matches).
    pub count: usize,
    /// Descriptor width (128 for DISK and the released ALIKED models).
    pub descriptor_dim: usize,
    /// Image width in pixels (keypoints are normalised by the image size).
    pub width: f32,
    /// Image height in pixels.
    pub height: f32,
}

impl LgFeatureView {
    /// The matcher's view of these arrays, checked (`what` in messages): NULL arrays with
    /// points, misaligned ones, and sizes that overflow are refused here; the library refuses
    /// NaN, sizes that do not fit the model and a bad image size.
    ///
    /// # Safety
    /// The pointers are NULL or valid for the reads their counts say, for `'a`.
    pub(crate) unsafe fn features<'a>(&self, what: &str) -> Outcome<Features<'a>> {
        let n = self.count;
        let k = args::slice(
            self.keypoints.cast::<[f32; 2]>(),
            n,
            &format!("{what}.keypoints"),
        )?;
        let d_len = args::product(n, self.descriptor_dim, &format!("{what}.descriptors"))?;
        let d = args::slice(self.descriptors, d_len, &format!("{what}.descriptors"))?;
        let so = if self.scale_orientation.is_null() {
            None
        } else {
            Some(args::slice(
                self.scale_orientation.cast::<[f32; 2]>(),
                n,
                &format!("{what}.scale_orientation"),
            )?)
        };
        Ok(Features {
            scale_orientation: so,
            ..Features::new(k, d, [self.width, self.height])
        })
    }

    /// A pointer for C to an array, NULL when it is empty.
    fn of<T>(v: &[T]) -> *const f32 {
        if v.is_empty() {
            std::ptr::null()
        } else {
            v.as_ptr().cast()
        }
    }
}

/// Fills `*view` with the arrays of `features`, read in place: valid until `features` is
/// freed. Empty arrays are NULL.
///
/// # Safety
/// `view` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_features_view(
    features: *const LgFeatures,
    view: *mut LgFeatureView,
) -> LgStatus {
    guard(|| {
        let f = handles::get(features, "features")?;
        let value = LgFeatureView {
            keypoints: LgFeatureView::of(&f.keypoints),
            descriptors: LgFeatureView::of(&f.descriptors),
            scores: LgFeatureView::of(&f.scores),
            scale_orientation: f
                .scale_orientation
                .as_deref()
                .map_or(std::ptr::null(), LgFeatureView::of),
            count: f.keypoints.len(),
            descriptor_dim: f.descriptor_dim,
            width: f.image_size[0],
            height: f.image_size[1],
        };
        handles::write_out(view, value, "view")
    })
}

/// Copies the arrays of `view` into a new feature set the library holds (for features that
/// outlive the caller's arrays). NULL arrays with points are refused (`LG_INVALID_INPUT`);
/// the values (NaN, the image size, the descriptor width) are checked when they are matched.
///
/// On success `*out` is a new feature set the caller owns (free it with
/// `lg_features_free`); on failure NULL.
///
/// # Safety
/// `view` is NULL (refused) or valid for a read, its pointers as its counts say; `out` is
/// NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_features_copy(
    view: *const LgFeatureView,
    out: *mut *mut LgFeatures,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let v = view
            .as_ref()
            .ok_or_else(|| crate::status::Failure::invalid("view: NULL"))?;
        let f = v.features("view")?;
        let scores = if v.scores.is_null() {
            vec![0.0; v.count]
        } else {
            args::slice(v.scores, v.count, "view.scores")?.to_vec()
        };
        *out = handles::publish(LgFeatures {
            keypoints: f.keypoints.to_vec(),
            descriptors: f.descriptors.to_vec(),
            scores,
            scale_orientation: f.scale_orientation.map(<[_]>::to_vec),
            descriptor_dim: v.descriptor_dim,
            image_size: f.image_size,
        });
        Ok(())
    })
}

/// Frees a feature set (NULL: nothing to do); views of it are invalid afterwards.
/// `LG_INVALID_INPUT` for a handle that is not a live feature set.
///
/// # Safety
/// None beyond the call's contract: the handle is looked up before it is used.
#[no_mangle]
pub unsafe extern "C" fn lg_features_free(features: *mut LgFeatures) -> LgStatus {
    guard(|| handles::release(features, "features"))
}
