//! Which weights file a model loads: the one named, else the released one from
//! `weights_dir` (the command's `--weights-dir`: the cache's file names), else from the
//! weights cache, fetched on first use.

use std::path::{Path, PathBuf};

use lightglue_wgpu::weights::pretrained::Pretrained;
use pyo3::PyResult;

use crate::errors::{to_py, WeightsError};

/// The file of `released` to load, as the arguments say.
pub fn resolve(
    released: Pretrained,
    file: Option<PathBuf>,
    dir: Option<PathBuf>,
) -> PyResult<PathBuf> {
    if let Some(f) = file {
        return Ok(f);
    }
    match dir {
        Some(d) => in_dir(&d, released),
        None => released.path().map_err(to_py),
    }
}

fn in_dir(dir: &Path, released: Pretrained) -> PyResult<PathBuf> {
    let path = dir.join(released.cache_name());
    if path.is_file() {
        return Ok(path);
    }
    Err(WeightsError::new_err(format!(
        "weights_dir {}: no {} there. It holds the converted files under the cache's names: \
         copy them from the cache (`lightglue weights path` prints where it is; leave \
         weights_dir out to use it), or convert the released {} with `lightglue weights \
         convert IN OUT`",
        dir.display(),
        released.cache_name(),
        released.pth_name()
    )))
}
