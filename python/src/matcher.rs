//! `LightGlue`'s engine: the crate's [`lightglue_wgpu::Matcher`] with the GIL released while
//! it works, many pairs in slices between which Ctrl-C is heard.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use lightglue_wgpu::{KernelChoice, MatcherConfig, Precision, Weights};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{matches_dict, Side};
use crate::errors::{in_context, to_py};
use crate::gpu::gpu;
use crate::weights;

/// Pairs per GPU batch on the tiled kernels (the command's `--batch` default on GPUs); the
/// per-point kernels run pairs one after another anyway, so there it is one.
const TILED_SLICE: usize = 16;

/// LightGlue on the package's GPU, built once from weights.
#[pyclass(frozen, module = "lightglue_wgpu._lightglue_wgpu")]
pub struct Matcher {
    inner: lightglue_wgpu::Matcher,
    /// Seconds (f64 bits) the library's call took in the last `match_pairs`: what the bench
    /// subtracts from the Python call's time to get the bindings' overhead.
    last_seconds: AtomicU64,
}

/// The released matcher trained for `features` (`superpoint`, `disk`, `aliked`, `sift`,
/// `doghardnet`, or an extractor's name).
fn released(features: &str) -> PyResult<lightglue_wgpu::weights::pretrained::Pretrained> {
    lightglue_wgpu::matcher::released::for_features(features)
        .map_err(|e| PyValueError::new_err(format!("features={features:?}: {e}")))
}

#[pymethods]
impl Matcher {
    /// Loads the weights and compiles the kernels, with the GIL released.
    #[new]
    #[pyo3(signature = (features, weights=None, weights_dir=None, n_layers=9,
        depth_confidence=0.95, width_confidence=0.99, filter_threshold=0.1,
        kernels="auto", precision="f32"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        features: &str,
        weights: Option<PathBuf>,
        weights_dir: Option<PathBuf>,
        n_layers: usize,
        depth_confidence: f32,
        width_confidence: f32,
        filter_threshold: f32,
        kernels: &str,
        precision: &str,
    ) -> PyResult<Self> {
        let bad = |e: String| PyValueError::new_err(e);
        let config = MatcherConfig::default()
            .with_n_layers(n_layers)
            .with_depth_confidence(depth_confidence)
            .with_width_confidence(width_confidence)
            .with_filter_threshold(filter_threshold)
            .with_kernels(kernels.parse::<KernelChoice>().map_err(bad)?)
            .with_precision(precision.parse::<Precision>().map_err(bad)?);
        let path = match weights {
            Some(f) => f,
            None => weights::resolve(released(features)?, None, weights_dir)?,
        };
        let inner = py
            .detach(|| {
                let g = gpu()?;
                let w = Weights::from_file(&path)?;
                lightglue_wgpu::Matcher::new(&g, &w, config)
            })
            .map_err(to_py)?;
        Ok(Self {
            inner,
            last_seconds: AtomicU64::new(0),
        })
    }

    /// The kernel set compiled: `tiled` or `per_point`.
    #[getter]
    fn kernels(&self) -> &'static str {
        self.inner.kernels().name()
    }

    /// Descriptor width the weights take.
    #[getter]
    fn descriptor_dim(&self) -> usize {
        self.inner.variant().input_dim
    }

    /// Whether keypoints need (scale, orientation) too (SIFT-like models).
    #[getter]
    fn needs_scale_orientation(&self) -> bool {
        self.inner.variant().pos_dims == 4
    }

    /// Layers run at most.
    #[getter]
    fn n_layers(&self) -> usize {
        self.inner.config().n_layers
    }

    /// Whether pruning is on (the official `prune0` is float without it).
    #[getter]
    fn pruning(&self) -> bool {
        self.inner.config().pruning()
    }

    /// Matches `pairs` (`(side0, side1)` tuples of [`Side`]s), each with its own exit and
    /// pruning: one pair alone, more in batches of a slice each, Ctrl-C checked between.
    fn match_pairs<'py>(
        &self,
        py: Python<'py>,
        pairs: Vec<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let sides = pairs
            .iter()
            .map(|(a, b)| Ok((Side::extract(a)?, Side::extract(b)?)))
            .collect::<PyResult<Vec<_>>>()?;
        if let [(a, b)] = sides.as_slice() {
            let (m, seconds) = py.detach(|| {
                let t = Instant::now();
                let m = self.inner.match_features(&a.features(), &b.features());
                (m, t.elapsed().as_secs_f64())
            });
            self.last_seconds
                .store(seconds.to_bits(), Ordering::Relaxed);
            return Ok(vec![matches_dict(py, m.map_err(to_py)?)?]);
        }
        let slice = match self.inner.kernels() {
            KernelChoice::Tiled => TILED_SLICE,
            _ => 1,
        };
        let mut out = Vec::with_capacity(sides.len());
        for (s, group) in sides.chunks(slice).enumerate() {
            py.check_signals()?;
            let results = py.detach(|| {
                let f: Vec<_> = group
                    .iter()
                    .map(|(a, b)| (a.features(), b.features()))
                    .collect();
                self.inner.match_batch(&f)
            });
            for (k, r) in results.into_iter().enumerate() {
                let at = format!("pair {}", s * slice + k);
                let m = r.map_err(|e| in_context(e, Some(&at)))?;
                out.push(matches_dict(py, m)?);
            }
        }
        Ok(out)
    }

    /// Matches `query` against every one of `candidates` ([`Side`]s).
    fn match_one_to_many<'py>(
        &self,
        py: Python<'py>,
        query: Bound<'py, PyAny>,
        candidates: Vec<Bound<'py, PyAny>>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let q = Side::extract(&query)?;
        let c = candidates
            .iter()
            .map(Side::extract)
            .collect::<PyResult<Vec<_>>>()?;
        let results = py
            .detach(|| {
                let f: Vec<_> = c.iter().map(Side::features).collect();
                self.inner.match_one_to_many(&q.features(), &f)
            })
            .map_err(to_py)?;
        results.into_iter().map(|m| matches_dict(py, m)).collect()
    }

    /// Seconds the library's call took in the last one-pair `match_pairs` (of any thread).
    #[getter]
    fn last_match_seconds(&self) -> f64 {
        f64::from_bits(self.last_seconds.load(Ordering::Relaxed))
    }

    /// Seconds of `repeats` matches of one pair timed inside Rust (the bench's reference for
    /// the Python call's overhead).
    fn time_match(
        &self,
        py: Python<'_>,
        side0: Bound<'_, PyAny>,
        side1: Bound<'_, PyAny>,
        repeats: usize,
    ) -> PyResult<Vec<f64>> {
        let (a, b) = (Side::extract(&side0)?, Side::extract(&side1)?);
        py.detach(|| {
            (0..repeats)
                .map(|_| {
                    let t = Instant::now();
                    self.inner.match_features(&a.features(), &b.features())?;
                    Ok(t.elapsed().as_secs_f64())
                })
                .collect::<lightglue_wgpu::Result<Vec<_>>>()
        })
        .map_err(to_py)
    }
}
