//! Pointers, counts and strings from C, checked before they are read.

use std::ffi::{c_char, CStr};

use crate::status::{Failure, Outcome};

/// `count` values at `ptr` (`what` names the argument in messages), without a copy: NULL is
/// refused unless `count` is 0, as are a misaligned pointer and a count whose bytes overflow.
///
/// # Safety
/// A non-NULL `ptr` is valid for reads of `count` values for `'a`.
pub unsafe fn slice<'a, T>(ptr: *const T, count: usize, what: &str) -> Outcome<&'a [T]> {
    if count == 0 {
        return Ok(&[]);
    }
    if ptr.is_null() {
        return Err(Failure::invalid(format!(
            "{what}: NULL with a count of {count}"
        )));
    }
    if !(ptr as usize).is_multiple_of(std::mem::align_of::<T>()) {
        return Err(Failure::invalid(format!(
            "{what}: pointer not aligned to {} bytes",
            std::mem::align_of::<T>()
        )));
    }
    if count > isize::MAX as usize / std::mem::size_of::<T>().max(1) {
        return Err(Failure::invalid(format!(
            "{what}: a count of {count} is too large"
        )));
    }
    Ok(std::slice::from_raw_parts(ptr, count))
}

/// `rows × width` values (`what` in messages): the product checked for overflow.
pub fn product(rows: usize, width: usize, what: &str) -> Outcome<usize> {
    rows.checked_mul(width)
        .ok_or_else(|| Failure::invalid(format!("{what}: {rows} × {width} overflows")))
}

/// A NUL-terminated UTF-8 string (`what` in messages); NULL is refused.
///
/// # Safety
/// A non-NULL `ptr` points to a NUL-terminated string valid for `'a`.
pub unsafe fn string<'a>(ptr: *const c_char, what: &str) -> Outcome<&'a str> {
    if ptr.is_null() {
        return Err(Failure::invalid(format!("{what}: NULL string")));
    }
    CStr::from_ptr(ptr)
        .to_str()
        .map_err(|e| Failure::invalid(format!("{what}: not UTF-8 ({e})")))
}

/// [`string`], where NULL and "" mean `None`.
///
/// # Safety
/// As [`string`].
pub unsafe fn optional_string<'a>(ptr: *const c_char, what: &str) -> Outcome<Option<&'a str>> {
    if ptr.is_null() {
        return Ok(None);
    }
    Ok(Some(string(ptr, what)?).filter(|s| !s.is_empty()))
}

/// `value` if it is finite (`what` in messages).
pub fn finite(value: f32, what: &str) -> Outcome<f32> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(Failure::invalid(format!(
            "{what} must be finite, is {value}"
        )))
    }
}
