//! A match result, read in place.

use lightglue_wgpu::Matches;

use crate::handles::{self, Handle};
use crate::status::{guard, LgStatus};

/// One pair's matches (opaque), read in place through `lg_matches_view` until it is freed
/// by `lg_matches_free`. May be shared between threads (it is never changed).
pub struct LgMatches {
    pub(crate) inner: Matches,
}

impl Handle for LgMatches {
    const KIND: &'static str = "LgMatches";
}

/// A match result's arrays, owned by the `LgMatches` they come from: valid until it is
/// freed. Empty arrays are NULL.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct LgMatchesView {
    /// The matches: `count` pairs (index in image 0, index in image 1), `count × 2`
    /// values, by increasing index in image 0.
    pub pairs: *const u32,
    /// Each match's score (its assignment probability), `count` values.
    pub scores: *const f32,
    /// Number of matches.
    pub count: usize,
    /// Layers run (the official `stop`): with early exit, fewer than the matcher's layers.
    pub stop_layer: u32,
    /// Keypoints of image 0.
    pub count0: usize,
    /// Keypoints of image 1.
    pub count1: usize,
    /// For each keypoint of image 0, its match in image 1 or −1 (the official `matches0`):
    /// `count0` values.
    pub matches0: *const i32,
    /// For each keypoint of image 1, its match in image 0 or −1: `count1` values.
    pub matches1: *const i32,
    /// For each keypoint of image 0, the layers it took part in before it was pruned (the
    /// official `prune0`; all layers without pruning): `count0` values.
    pub prune0: *const u32,
    /// The same for image 1: `count1` values.
    pub prune1: *const u32,
}

fn ptr<T, U>(v: &[T]) -> *const U {
    if v.is_empty() {
        std::ptr::null()
    } else {
        v.as_ptr().cast()
    }
}

/// Fills `*view` with the arrays of `matches` (valid until it is freed).
///
/// # Safety
/// `view` is NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_matches_view(
    matches: *const LgMatches,
    view: *mut LgMatchesView,
) -> LgStatus {
    guard(|| {
        let held = handles::get(matches, "matches")?;
        let m = &held.inner;
        let value = LgMatchesView {
            pairs: ptr(&m.matches),
            scores: ptr(&m.scores),
            count: m.matches.len(),
            stop_layer: m.stop_layer as u32,
            count0: m.matches0.len(),
            count1: m.matches1.len(),
            matches0: ptr(&m.matches0),
            matches1: ptr(&m.matches1),
            prune0: ptr(&m.prune0),
            prune1: ptr(&m.prune1),
        };
        handles::write_out(view, value, "view")
    })
}

/// Frees a match result (NULL: nothing to do); views of it are invalid afterwards.
/// `LG_INVALID_INPUT` for a handle that is not a live result.
///
/// # Safety
/// None beyond the call's contract: the handle is looked up before it is used.
#[no_mangle]
pub unsafe extern "C" fn lg_matches_free(matches: *mut LgMatches) -> LgStatus {
    guard(|| handles::release(matches, "matches"))
}
