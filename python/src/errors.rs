//! The crate's errors as Python exceptions. Bad input is a `ValueError` (a missing file a
//! `FileNotFoundError`), as Python code expects of a library; what the caller must fix on
//! the machine is a `RuntimeError` subclass whose message names the fix (the crate's
//! messages do: install a Vulkan driver, fetch the weights).

use lightglue_wgpu::Error;
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::PyErr;

create_exception!(
    _lightglue_wgpu,
    GpuError,
    PyRuntimeError,
    "No usable GPU, or the GPU failed (the message says what to install or change)."
);
create_exception!(
    _lightglue_wgpu,
    WeightsError,
    PyRuntimeError,
    "The released weights are missing, damaged or not the model's (the message says how to get them)."
);

/// `e` as the Python exception of its kind.
pub fn to_py(e: Error) -> PyErr {
    in_context(e, None)
}

/// [`to_py`] with `context` ("pair 3") before the crate's message.
pub fn in_context(e: Error, context: Option<&str>) -> PyErr {
    let msg = match context {
        Some(c) => format!("{c}: {e}"),
        None => e.to_string(),
    };
    match &e {
        Error::InvalidInput(_) | Error::TooLarge(_) => PyValueError::new_err(msg),
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        Error::Io { .. } => PyOSError::new_err(msg),
        Error::WeightsUnavailable { .. }
        | Error::Download { .. }
        | Error::Checksum { .. }
        | Error::MissingTensor { .. }
        | Error::BadTensor { .. }
        | Error::Checkpoint { .. }
        | Error::SafeTensors { .. } => WeightsError::new_err(msg),
        _ => GpuError::new_err(msg),
    }
}
