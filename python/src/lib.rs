//! Python bindings of lightglue-wgpu: the native module `lightglue_wgpu._lightglue_wgpu`
//! under the Python package `lightglue_wgpu` (`python/lightglue_wgpu/`), which speaks the
//! official `lightglue` API. This side is thin: arrays in and out, the GIL released while
//! the GPU works, errors as Python exceptions; matching and extraction are the library's.

mod arrays;
mod errors;
mod extractor;
mod gpu;
mod matcher;
mod weights;

use lightglue_wgpu::io::image::{load, LoadOptions};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The adapter the package runs on and the kernel set `kernels="auto"` picks there.
#[pyfunction]
fn device(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let info = py.detach(gpu::describe).map_err(errors::to_py)?;
    let d = PyDict::new(py);
    for (k, v) in info.fields {
        d.set_item(k, v)?;
    }
    Ok(d)
}

/// An image file (JPEG or PNG) as `[H, W, 3]` uint8 RGB, upright by its EXIF orientation
/// unless `exif` is false (as `cv2.imread` reads it).
#[pyfunction]
#[pyo3(signature = (path, exif=true))]
fn read_rgb(
    py: Python<'_>,
    path: std::path::PathBuf,
    exif: bool,
) -> PyResult<Bound<'_, PyArray3<u8>>> {
    let options = LoadOptions {
        apply_exif_orientation: exif,
        // The official loader takes any size; the extractors check theirs.
        min_side: 1,
    };
    let img = py.detach(|| load(&path, &options)).map_err(errors::to_py)?;
    let (w, h) = img.rgb.dimensions();
    let a = Array3::from_shape_vec((h as usize, w as usize, 3), img.rgb.into_raw())
        .expect("three bytes per pixel");
    Ok(a.into_pyarray(py))
}

#[pymodule]
fn _lightglue_wgpu(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("GpuError", py.get_type::<errors::GpuError>())?;
    m.add("WeightsError", py.get_type::<errors::WeightsError>())?;
    m.add_class::<matcher::Matcher>()?;
    m.add_class::<extractor::Extractor>()?;
    m.add_function(wrap_pyfunction!(device, m)?)?;
    m.add_function(wrap_pyfunction!(read_rgb, m)?)?;
    Ok(())
}
