//! The matcher for an extractor's released weights, and its three calls: one pair, a
//! batch, one image against many.

use std::ffi::c_char;

use lightglue_wgpu::matcher::released::RELEASED;
use lightglue_wgpu::{ExtractOptions, KernelChoice, Matcher, MatcherConfig, Precision, Weights};

use crate::args;
use crate::context::LgContext;
use crate::extractor::{settings, weights_file};
use crate::features::LgFeatureView;
use crate::handles::{self, Handle};
use crate::matches::LgMatches;
use crate::status::{guard, Failure, LgStatus, Outcome};

/// LightGlue on a context's GPU (opaque), its weights and settings fixed when it is made.
/// Made by `lg_matcher_new`, freed by `lg_matcher_free`. May be shared between threads:
/// calls from several threads run side by side, each with a workspace of its own, and each
/// gets what it would get alone.
pub struct LgMatcher {
    inner: Matcher,
}

impl Handle for LgMatcher {
    const KIND: &'static str = "LgMatcher";
}

/// `LgMatcherOptions::kernels`: the tiled kernels on GPUs, the per-point ones on CPU
/// adapters (or `LIGHTGLUE_KERNELS` when set).
pub const LG_KERNELS_AUTO: u32 = 0;
/// `LgMatcherOptions::kernels`: workgroup-tiled kernels, what GPUs run fastest.
pub const LG_KERNELS_TILED: u32 = 1;
/// `LgMatcherOptions::kernels`: an invocation per point, what lavapipe runs fastest.
pub const LG_KERNELS_PER_POINT: u32 = 2;
/// `LgMatcherOptions::precision`: f32 activations, the official model's results.
pub const LG_PRECISION_F32: u32 = 0;
/// `LgMatcherOptions::precision`: f16 storage of the tiled kernels' activations (close to,
/// not identical with, the official results; needs `LG_KERNELS_TILED` and SHADER_F16).
pub const LG_PRECISION_F16: u32 = 1;

/// How a matcher matches (`lg_matcher_options_default()`: the official settings). Start
/// from the defaults and change fields: later versions may add some.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct LgMatcherOptions {
    /// Early exit once this fraction of points is confident (the paper's α, default 0.95);
    /// negative: every layer.
    pub depth_confidence: f32,
    /// Pruning of confident unmatchable points (default 0.99); negative: no pruning.
    pub width_confidence: f32,
    /// Matches need a score above this (the paper's τ, default 0.1).
    pub filter_threshold: f32,
    /// Layers at most, 1 to 9 (default 9).
    pub n_layers: u32,
    /// `LG_KERNELS_AUTO` (default), `LG_KERNELS_TILED` or `LG_KERNELS_PER_POINT`.
    pub kernels: u32,
    /// `LG_PRECISION_F32` (default) or `LG_PRECISION_F16`.
    pub precision: u32,
}

/// The official settings: α 0.95, pruning 0.99, τ 0.1, 9 layers, kernels by adapter, f32.
#[no_mangle]
pub extern "C" fn lg_matcher_options_default() -> LgMatcherOptions {
    let d = MatcherConfig::default();
    LgMatcherOptions {
        depth_confidence: d.depth_confidence,
        width_confidence: d.width_confidence,
        filter_threshold: d.filter_threshold,
        n_layers: d.n_layers as u32,
        kernels: LG_KERNELS_AUTO,
        precision: LG_PRECISION_F32,
    }
}

impl LgMatcherOptions {
    fn config(&self) -> Outcome<MatcherConfig> {
        let kernels = match self.kernels {
            LG_KERNELS_AUTO => KernelChoice::Auto,
            LG_KERNELS_TILED => KernelChoice::Tiled,
            LG_KERNELS_PER_POINT => KernelChoice::PerPoint,
            k => {
                return Err(Failure::invalid(format!(
                    "kernels = {k}: one of LG_KERNELS_*"
                )))
            }
        };
        let precision = match self.precision {
            LG_PRECISION_F32 => Precision::F32,
            LG_PRECISION_F16 => Precision::F16,
            p => {
                return Err(Failure::invalid(format!(
                    "precision = {p}: one of LG_PRECISION_*"
                )))
            }
        };
        Ok(MatcherConfig::default()
            .with_depth_confidence(args::finite(self.depth_confidence, "depth_confidence")?)
            .with_width_confidence(args::finite(self.width_confidence, "width_confidence")?)
            .with_filter_threshold(args::finite(self.filter_threshold, "filter_threshold")?)
            .with_n_layers(self.n_layers as usize)
            .with_kernels(kernels)
            .with_precision(precision))
    }
}

/// Makes the LightGlue trained for the extractor `extractor_name`'s descriptors
/// (`disk_lightglue` for `"disk"`, `aliked_lightglue` for the ALIKED models,
/// `superpoint_lightglue` for `"superpoint"`), or the released LightGlue of that name for
/// features of your own (`"sift"` and `"doghardnet"`, whose views carry
/// `scale_orientation`; `"aliked"`), on `context`
/// with `options` (NULL: `lg_matcher_options_default()`), its weights from `weights_dir`
/// (`disk_lightglue.safetensors` or `aliked_lightglue.safetensors`; NULL or "": the weights
/// cache, fetched on first use). Compiles its GPU kernels (about 20 s on lavapipe the first
/// time, then from the driver's cache).
///
/// On success `*out` is a new matcher the caller owns (free it with `lg_matcher_free`); on
/// failure NULL. `LG_INVALID_INPUT` for an unknown name or a bad option,
/// `LG_WEIGHTS_UNAVAILABLE` when the weights cannot be read or fetched.
///
/// # Safety
/// The strings are NULL or NUL-terminated; `options` is NULL or valid for a read; `out` is
/// NULL (refused) or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn lg_matcher_new(
    context: *const LgContext,
    extractor_name: *const c_char,
    weights_dir: *const c_char,
    options: *const LgMatcherOptions,
    out: *mut *mut LgMatcher,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let context = handles::get(context, "context")?;
        let name = args::string(extractor_name, "extractor_name")?;
        let dir = args::optional_string(weights_dir, "weights_dir")?;
        let options = options
            .as_ref()
            .copied()
            .unwrap_or_else(|| lg_matcher_options_default());
        let config = options.config()?;
        let released = RELEASED.iter().find(|(n, _)| n.eq_ignore_ascii_case(name));
        let pretrained = match released {
            Some((_, p)) => *p,
            None => settings(name, ExtractOptions::default())?
                .extractor
                .matcher_weights(),
        };
        let file = weights_file(dir, pretrained)?;
        let weights = Weights::from_file(&file).map_err(Failure::loading)?;
        let inner = Matcher::new(&context.gpu, &weights, config)?;
        *out = handles::publish(LgMatcher { inner });
        Ok(())
    })
}

/// `count` views at `views` (`what` in messages).
unsafe fn views<'a>(
    views: *const LgFeatureView,
    count: usize,
    what: &str,
) -> Outcome<&'a [LgFeatureView]> {
    args::slice(views, count, what)
}

/// Matches two images' features (read in place, not copied), blocking until done.
///
/// On success `*out` is a new result the caller owns (free it with `lg_matches_free`); on
/// failure NULL. `LG_INVALID_INPUT` for NULL arrays, NaN or infinite values, a descriptor
/// width other than the matcher's, a bad image size; `LG_TOO_LARGE` for more points than
/// the device can take.
///
/// # Safety
/// `features0` and `features1` are NULL (refused) or valid for reads, their arrays as
/// their counts say and unchanged during the call; `out` is NULL (refused) or valid for a
/// write.
#[no_mangle]
pub unsafe extern "C" fn lg_match(
    matcher: *const LgMatcher,
    features0: *const LgFeatureView,
    features1: *const LgFeatureView,
    out: *mut *mut LgMatches,
) -> LgStatus {
    guard(|| {
        handles::write_out(out, std::ptr::null_mut(), "out")?;
        let m = handles::get(matcher, "matcher")?;
        let f0 = views(features0, 1, "features0")?[0].features("features0")?;
        let f1 = views(features1, 1, "features1")?[0].features("features1")?;
        let result = m.inner.match_features(&f0, &f1)?;
        *out = handles::publish(LgMatches { inner: result });
        Ok(())
    })
}

/// Matches `count` pairs `(features0[i], features1[i])` as one batch: on the tiled
/// kernels every dispatch serves all pairs; each pair gets what `lg_match` gives it alone.
///
/// `out` (and `statuses`, when not NULL) are arrays of `count` the caller provides: `out[i]`
/// is pair i's new result (the caller owns and frees each with `lg_matches_free`), or NULL
/// when that pair failed (`statuses[i]` says why). Returns `LG_OK` when every pair was
/// matched, else the first failed pair's status, with its message (`"pair 3: ..."`).
///
/// # Safety
/// `features0`, `features1` and `out` (and `statuses` when not NULL) are NULL (refused) or
/// valid for `count` values, the views' arrays as their counts say and unchanged during the
/// call.
#[no_mangle]
pub unsafe extern "C" fn lg_match_batch(
    matcher: *const LgMatcher,
    features0: *const LgFeatureView,
    features1: *const LgFeatureView,
    count: usize,
    out: *mut *mut LgMatches,
    statuses: *mut LgStatus,
) -> LgStatus {
    guard(|| {
        let out = out_array(out, count, "out")?;
        let mut statuses = if statuses.is_null() {
            None
        } else {
            Some(out_array(statuses, count, "statuses")?)
        };
        let m = handles::get(matcher, "matcher")?;
        let v0 = views(features0, count, "features0")?;
        let v1 = views(features1, count, "features1")?;
        // A pair whose arrays cannot be read fails alone, as a pair the library refuses.
        let mut pairs = Vec::with_capacity(count);
        let mut read: Vec<Outcome> = Vec::with_capacity(count);
        for i in 0..count {
            let f0 = v0[i].features(&format!("features0[{i}]"));
            let f1 = v1[i].features(&format!("features1[{i}]"));
            read.push(f0.and_then(|f0| {
                pairs.push((f0, f1?));
                Ok(())
            }));
        }
        let mut matched = m.inner.match_batch(&pairs).into_iter();
        let results = read.into_iter().map(|r| {
            r.and_then(|()| {
                let inner = matched.next().expect("one result per pair")?;
                Ok(LgMatches { inner })
            })
        });
        let mut first: Option<Failure> = None;
        for (i, r) in results.enumerate() {
            let (status, handle) = match r {
                Ok(inner) => (LgStatus::LG_OK, handles::publish(inner)),
                Err(f) => {
                    let status = f.status;
                    first.get_or_insert(f.context(&format!("pair {i}")));
                    (status, std::ptr::null_mut())
                }
            };
            out[i] = handle;
            if let Some(s) = statuses.as_deref_mut() {
                s[i] = status;
            }
        }
        first.map_or(Ok(()), Err)
    })
}

/// Matches `query` against each of `count` `candidates` (localisation against retrieved
/// images): on the tiled kernels as one batch; on the per-point ones the query's encoding is
/// computed once. `out` is an array of `count` the caller provides: on success `out[i]` is
/// the new result of `(query, candidates[i])`, which the caller owns and frees with
/// `lg_matches_free`; on failure every `out[i]` is NULL.
///
/// # Safety
/// `query` is NULL (refused) or valid for a read; `candidates` and `out` are NULL (refused)
/// or valid for `count` values; the views' arrays as their counts say and unchanged during
/// the call.
#[no_mangle]
pub unsafe extern "C" fn lg_match_one_to_many(
    matcher: *const LgMatcher,
    query: *const LgFeatureView,
    candidates: *const LgFeatureView,
    count: usize,
    out: *mut *mut LgMatches,
) -> LgStatus {
    guard(|| {
        let out = out_array(out, count, "out")?;
        let m = handles::get(matcher, "matcher")?;
        let q = views(query, 1, "query")?[0].features("query")?;
        let c = views(candidates, count, "candidates")?
            .iter()
            .enumerate()
            .map(|(i, v)| v.features(&format!("candidates[{i}]")))
            .collect::<Outcome<Vec<_>>>()?;
        let results = m.inner.match_one_to_many(&q, &c)?;
        for (slot, inner) in out.iter_mut().zip(results) {
            *slot = handles::publish(LgMatches { inner });
        }
        Ok(())
    })
}

/// The caller's array of `count` out-values, each set to its null (zero) value first.
unsafe fn out_array<'a, T: Zeroed>(ptr: *mut T, count: usize, what: &str) -> Outcome<&'a mut [T]> {
    let read = args::slice(ptr.cast_const(), count, what)?;
    let all = std::slice::from_raw_parts_mut(read.as_ptr().cast_mut(), read.len());
    all.iter_mut().for_each(|v| *v = T::zeroed());
    Ok(all)
}

/// What an out-array holds before it is filled.
trait Zeroed {
    fn zeroed() -> Self;
}

impl Zeroed for *mut LgMatches {
    fn zeroed() -> Self {
        std::ptr::null_mut()
    }
}

impl Zeroed for LgStatus {
    fn zeroed() -> Self {
        LgStatus::LG_INTERNAL
    }
}

/// Frees a matcher (NULL: nothing to do); a call in progress on another thread finishes
/// first. `LG_INVALID_INPUT` for a handle that is not a live matcher.
///
/// # Safety
/// None beyond the call's contract: the handle is looked up before it is used.
#[no_mangle]
pub unsafe extern "C" fn lg_matcher_free(matcher: *mut LgMatcher) -> LgStatus {
    guard(|| handles::release(matcher, "matcher"))
}
