//! Numpy arrays in and out. The inputs are copied before the GIL is released (another
//! Python thread may write to its arrays while the GPU works); the outputs are handed to
//! numpy without a copy.

use lightglue_wgpu::{Features, Matches};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// One image's features, owned: `(keypoints [N, 2], descriptors [N, D], (width, height),
/// scale_orientation [N, 2] or None)` from Python.
pub struct Side {
    keypoints: Vec<[f32; 2]>,
    descriptors: Vec<f32>,
    image_size: [f32; 2],
    scale_orientation: Option<Vec<[f32; 2]>>,
}

type SideTuple<'py> = (
    PyReadonlyArray2<'py, f32>,
    PyReadonlyArray2<'py, f32>,
    (f32, f32),
    Option<PyReadonlyArray2<'py, f32>>,
);

fn pairs_of(a: &PyReadonlyArray2<'_, f32>, what: &str) -> PyResult<Vec<[f32; 2]>> {
    let shape = a.shape();
    if shape[1] != 2 {
        return Err(PyValueError::new_err(format!(
            "{what} must be [N, 2], got {shape:?}"
        )));
    }
    let v = a.as_array();
    Ok(v.rows().into_iter().map(|r| [r[0], r[1]]).collect())
}

impl Side {
    /// Copies a `(keypoints, descriptors, image_size, scale_orientation)` tuple.
    pub fn extract(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (k, d, (w, h), so): SideTuple = obj.extract()?;
        Ok(Self {
            keypoints: pairs_of(&k, "keypoints")?,
            descriptors: d.as_array().iter().copied().collect(),
            image_size: [w, h],
            scale_orientation: so.map(|a| pairs_of(&a, "scale_orientation")).transpose()?,
        })
    }

    /// The matcher's view.
    pub fn features(&self) -> Features<'_> {
        Features {
            scale_orientation: self.scale_orientation.as_deref(),
            ..Features::new(&self.keypoints, &self.descriptors, self.image_size)
        }
    }
}

fn i64_array<'py>(py: Python<'py>, v: &[i32]) -> Bound<'py, PyArray1<i64>> {
    PyArray1::from_iter(py, v.iter().map(|&x| x as i64))
}

/// One pair's result under the official names: `matches0/1` int64 (−1: none),
/// `matching_scores0/1` float32, `matches` int64 `[S, 2]`, `scores` float32 `[S]`, `stop`
/// int, `prune0/1` int64 (unbatched; the Python side adds the batch axis).
pub fn matches_dict(py: Python<'_>, m: Matches) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("matches0", i64_array(py, &m.matches0))?;
    d.set_item("matches1", i64_array(py, &m.matches1))?;
    d.set_item("matching_scores0", m.scores0.into_pyarray(py))?;
    d.set_item("matching_scores1", m.scores1.into_pyarray(py))?;
    let pairs: Vec<i64> = m.matches.iter().flatten().map(|&i| i as i64).collect();
    let pairs = Array2::from_shape_vec((m.matches.len(), 2), pairs).expect("two indices per match");
    d.set_item("matches", pairs.into_pyarray(py))?;
    d.set_item("scores", m.scores.into_pyarray(py))?;
    d.set_item("stop", m.stop_layer)?;
    let prune = |p: &[u32]| PyArray1::from_iter(py, p.iter().map(|&x| x as i64));
    d.set_item("prune0", prune(&m.prune0))?;
    d.set_item("prune1", prune(&m.prune1))?;
    Ok(d)
}
