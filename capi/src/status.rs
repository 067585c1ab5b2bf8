//! Status codes, the thread's last error, and the guard every call runs in.

use std::cell::RefCell;
use std::ffi::{c_char, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use lightglue_wgpu::Error;

/// What a call returns: `LG_OK`, or why it failed (the message: `lg_last_error()`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(non_camel_case_types)] // the names C sees
pub enum LgStatus {
    /// Done.
    LG_OK = 0,
    /// An argument is wrong: a null pointer, a size that does not fit, a NaN, an unknown
    /// name, a freed or foreign handle, an unreadable image.
    LG_INVALID_INPUT = 1,
    /// No GPU adapter (or none of the backend and name asked for). On Debian/Ubuntu without
    /// a GPU: `apt-get install mesa-vulkan-drivers` (lavapipe).
    LG_NO_ADAPTER = 2,
    /// The weights are not in the cache or the folder and could not be fetched, or the file
    /// is not the weights it must be.
    LG_WEIGHTS_UNAVAILABLE = 3,
    /// Too large for this device (points, image size).
    LG_TOO_LARGE = 4,
    /// The GPU failed: validation, out of memory, device lost, limits below what a kernel
    /// needs.
    LG_GPU_ERROR = 5,
    /// A bug in lightglue (a panic, caught at the boundary); the message says where.
    LG_INTERNAL = 6,
}

/// A failed call: its status and its message.
#[derive(Debug)]
pub struct Failure {
    /// The status returned.
    pub status: LgStatus,
    /// What `lg_last_error` says.
    pub message: String,
}

impl Failure {
    /// [`LgStatus::LG_INVALID_INPUT`] with `message`.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self {
            status: LgStatus::LG_INVALID_INPUT,
            message: message.into(),
        }
    }

    /// A library error met while loading weights: files that cannot be read there are the
    /// weights' fault, not the caller's input.
    pub fn loading(e: Error) -> Self {
        match e {
            Error::Io { .. } => Self {
                status: LgStatus::LG_WEIGHTS_UNAVAILABLE,
                message: e.to_string(),
            },
            e => e.into(),
        }
    }

    /// The same failure with `what: ` before its message.
    pub fn context(self, what: &str) -> Self {
        Self {
            message: format!("{what}: {}", self.message),
            ..self
        }
    }
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let status = match &e {
            Error::NoAdapter(_) => LgStatus::LG_NO_ADAPTER,
            Error::InvalidInput(_) | Error::Io { .. } => LgStatus::LG_INVALID_INPUT,
            Error::TooLarge(_) => LgStatus::LG_TOO_LARGE,
            Error::RequestDevice(_)
            | Error::Gpu { .. }
            | Error::DeviceLost(_)
            | Error::Limits(_)
            | Error::Binding { .. }
            | Error::Shader { .. } => LgStatus::LG_GPU_ERROR,
            Error::WeightsUnavailable { .. }
            | Error::Download { .. }
            | Error::Checksum { .. }
            | Error::SafeTensors { .. }
            | Error::MissingTensor { .. }
            | Error::BadTensor { .. }
            | Error::Checkpoint { .. } => LgStatus::LG_WEIGHTS_UNAVAILABLE,
            _ => LgStatus::LG_INTERNAL,
        };
        Self {
            status,
            message: e.to_string(),
        }
    }
}

/// A call's result.
pub type Outcome<T = ()> = Result<T, Failure>;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(message: &str) {
    // A NUL inside a message would end it early in C: shown as a space.
    let c = CString::new(message.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

/// Runs one call: its status, its message kept as the thread's last error ("" on success),
/// and a panic caught and reported as [`LgStatus::LG_INTERNAL`].
pub fn guard(call: impl FnOnce() -> Outcome) -> LgStatus {
    let failure = match catch_unwind(AssertUnwindSafe(call)) {
        Ok(Ok(())) => {
            set_last_error("");
            return LgStatus::LG_OK;
        }
        Ok(Err(f)) => f,
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".into());
            Failure {
                status: LgStatus::LG_INTERNAL,
                message: format!("internal error (a bug in lightglue, please report it): {what}"),
            }
        }
    };
    set_last_error(&failure.message);
    failure.status
}

/// What the last call on this thread that returns an `LgStatus` said: its error message,
/// or "" when it succeeded. Never NULL. The string belongs to the library and stays valid
/// until the next such call on the same thread; copy it to keep it.
#[no_mangle]
pub extern "C" fn lg_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// The status's name, `"LG_OK"`, `"LG_INVALID_INPUT"`, ...: a static string, never freed
/// (`"LG_UNKNOWN_STATUS"` for a value that is none of them).
#[no_mangle]
pub extern "C" fn lg_status_name(status: i32) -> *const c_char {
    let name: &'static [u8] = match status {
        0 => b"LG_OK\0",
        1 => b"LG_INVALID_INPUT\0",
        2 => b"LG_NO_ADAPTER\0",
        3 => b"LG_WEIGHTS_UNAVAILABLE\0",
        4 => b"LG_TOO_LARGE\0",
        5 => b"LG_GPU_ERROR\0",
        6 => b"LG_INTERNAL\0",
        _ => b"LG_UNKNOWN_STATUS\0",
    };
    name.as_ptr().cast()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CStr;

    fn last() -> String {
        unsafe { CStr::from_ptr(lg_last_error()) }
            .to_string_lossy()
            .into_owned()
    }

    #[test]
    fn a_panic_is_caught_and_reported_as_internal() {
        assert_eq!(
            guard(|| panic!("kernel table out of sync")),
            LgStatus::LG_INTERNAL
        );
        assert!(last().contains("kernel table out of sync"), "{}", last());
        assert_eq!(guard(|| Ok(())), LgStatus::LG_OK);
        assert_eq!(last(), "");
    }

    #[test]
    fn library_errors_keep_their_message_and_map_to_statuses() {
        let s = guard(|| Err(Error::TooLarge("8192 points".into()).into()));
        assert_eq!(s, LgStatus::LG_TOO_LARGE);
        assert_eq!(last(), "too large for this device: 8192 points");
        let s = guard(|| Err(Error::DeviceLost("reset".into()).into()));
        assert_eq!(s, LgStatus::LG_GPU_ERROR);
    }
}
