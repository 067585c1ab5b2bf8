//! Output files: checked before the work, written whole after it.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};

/// A file the command will write, known to be writable: [`Output::check`] creates and
/// removes a file in its folder up front, so that a wrong path fails before minutes of GPU
/// work rather than after, and leaves nothing behind.
#[derive(Debug)]
pub struct Output {
    path: PathBuf,
}

impl Output {
    /// Fails now (`cannot write PATH: ...`) unless a file can be created beside `path`.
    pub fn check(path: &Path) -> anyhow::Result<Self> {
        let name = path
            .file_name()
            .with_context(|| format!("cannot write {}: not a file path", path.display()))?;
        let probe = path.with_file_name(format!(
            ".{}.{}.probe",
            name.to_string_lossy(),
            std::process::id()
        ));
        std::fs::File::create(&probe)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let _ = std::fs::remove_file(&probe);
        Ok(Self {
            path: path.to_path_buf(),
        })
    }

    /// Where it goes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes it whole (see [`write()`]).
    pub fn write(&self, bytes: &[u8]) -> anyhow::Result<()> {
        write(&self.path, bytes)
    }
}

/// Writes `bytes` to `path` through the library's atomic write (a reader, or a rerun after a
/// kill, sees the old file or the new one, never a part), saying `cannot write`: the
/// library's I/O error reads `cannot read`, as most of its I/O is reading.
pub fn write(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    lightglue_wgpu::files::write_atomic(path, bytes).map_err(|e| match e {
        lightglue_wgpu::Error::Io { source, .. } => {
            anyhow!("cannot write {}: {source}", path.display())
        }
        e => anyhow!(e),
    })
}
