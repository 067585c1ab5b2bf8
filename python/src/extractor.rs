//! `DISK` and `ALIKED`'s engine: the crate's extractors on 8-bit RGB, with the GIL released.

use std::path::PathBuf;

use lightglue_wgpu::extract::{ExtractorConfig, SuperPoint};
use lightglue_wgpu::{Aliked, Disk, ExtractOptions, ExtractWith, ExtractorKind, ImageFeatures};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::errors::to_py;
use crate::gpu::gpu;
use crate::weights;

/// The two networks, each with the options only it has (DISK's NMS window, ALIKED's radius);
/// boxed, as they differ in size.
enum Net {
    Disk(Box<Disk>),
    Aliked(Box<Aliked>),
    SuperPoint(Box<SuperPoint>),
}

/// A feature extractor on the package's GPU, built once from weights.
#[pyclass(frozen, module = "lightglue_wgpu._lightglue_wgpu")]
pub struct Extractor {
    net: Net,
    kind: ExtractorKind,
}

/// What `extract` returns: keypoints `[K, 2]`, scores `[K]`, descriptors `[K, D]` and the
/// image's (width, height).
type Extracted<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray2<f32>>,
    (u32, u32),
);

#[pymethods]
impl Extractor {
    /// Loads the weights of `kind` (`disk`, `aliked-n16`, ...) and compiles the kernels.
    #[new]
    #[pyo3(signature = (kind, weights=None, weights_dir=None))]
    fn new(
        py: Python<'_>,
        kind: &str,
        weights: Option<PathBuf>,
        weights_dir: Option<PathBuf>,
    ) -> PyResult<Self> {
        let kind: ExtractorKind = kind.parse().map_err(to_py)?;
        let path = weights::resolve(kind.weights(), weights, weights_dir)?;
        let net = py
            .detach(|| {
                let g = gpu()?;
                Ok::<_, lightglue_wgpu::Error>(match kind {
                    ExtractorKind::Disk => Net::Disk(Box::new(Disk::from_file(&g, &path)?)),
                    ExtractorKind::Aliked(m) => {
                        Net::Aliked(Box::new(Aliked::from_file(&g, m, &path)?))
                    }
                    ExtractorKind::SuperPoint => {
                        Net::SuperPoint(Box::new(SuperPoint::from_file(&g, &path)?))
                    }
                })
            })
            .map_err(to_py)?;
        Ok(Self { net, kind })
    }

    /// The extractor's name.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind.name()
    }

    /// Descriptor width.
    #[getter]
    fn descriptor_dim(&self) -> usize {
        self.kind.descriptor_dim()
    }

    /// Features of an `[H, W, 3]` uint8 RGB image; keypoints in its pixels. `nms` is DISK's
    /// window or ALIKED's radius; `None`s take the extractor's defaults.
    #[pyo3(signature = (rgb, max_keypoints=None, resize=None, detection_threshold=None, nms=None))]
    fn extract<'py>(
        &self,
        py: Python<'py>,
        rgb: PyReadonlyArray3<'py, u8>,
        max_keypoints: Option<usize>,
        resize: Option<u32>,
        detection_threshold: Option<f32>,
        nms: Option<u32>,
    ) -> PyResult<Extracted<'py>> {
        let [h, w, c] = [rgb.shape()[0], rgb.shape()[1], rgb.shape()[2]];
        if c != 3 {
            return Err(PyValueError::new_err(format!(
                "the image must be [H, W, 3] RGB, got {:?}",
                rgb.shape()
            )));
        }
        let bytes = rgb.as_array().iter().copied().collect::<Vec<u8>>();
        let options = ExtractOptions {
            max_keypoints,
            resize,
            detection_threshold,
        };
        let (w, h) = (w as u32, h as u32);
        let f = py
            .detach(|| match &self.net {
                Net::Disk(d) => with_nms(d.as_ref(), &bytes, w, h, &options, |c| {
                    c.nms_window = nms.unwrap_or(c.nms_window)
                }),
                Net::Aliked(a) => with_nms(a.as_ref(), &bytes, w, h, &options, |c| {
                    c.nms_radius = nms.unwrap_or(c.nms_radius)
                }),
                Net::SuperPoint(s) => with_nms(s.as_ref(), &bytes, w, h, &options, |c| {
                    c.nms_radius = nms.unwrap_or(c.nms_radius)
                }),
            })
            .map_err(to_py)?;
        Ok(arrays(py, f))
    }
}

/// Extracts with the extractor's own config: the common options, then its NMS setting.
fn with_nms<T: ExtractWith>(
    net: &T,
    rgb: &[u8],
    width: u32,
    height: u32,
    options: &ExtractOptions,
    nms: impl FnOnce(&mut T::Config),
) -> lightglue_wgpu::Result<ImageFeatures> {
    let mut config = T::Config::from_options(options);
    nms(&mut config);
    net.extract_rgb8_with(rgb, width, height, &config)
}

fn arrays(py: Python<'_>, f: ImageFeatures) -> Extracted<'_> {
    let n = f.len();
    let k: Vec<f32> = f.keypoints.iter().flatten().copied().collect();
    let k = Array2::from_shape_vec((n, 2), k).expect("two coordinates per keypoint");
    let d = Array2::from_shape_vec((n, f.descriptor_dim), f.descriptors)
        .expect("D values per keypoint");
    (
        k.into_pyarray(py),
        f.scores.into_pyarray(py),
        d.into_pyarray(py),
        (f.image_size[0], f.image_size[1]),
    )
}
