//! The sha256 seen at the first download of a file with no published checksum, kept beside
//! its cache entry (`NAME.safetensors.sha256`), so that `weights verify` can later tell
//! whether the file is still the one first downloaded.
//!
//! The record is a few `key value` lines (`#` lines are comments):
//!
//! ```text
//! # superpoint_lightglue.safetensors: no published checksum; sha256 at its first download
//! sha256 3f5c...            (the converted file)
//! checkpoint superpoint_lightglue.pth
//! checkpoint_sha256 9a1e... (the checkpoint as downloaded)
//! source https://github.com/cvg/LightGlue/releases/download/v0.1_arxiv/superpoint_lightglue.pth
//! date 2026-12-22T07:40:12Z
//! ```

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::files::write_atomic;

/// What was seen of a file at its first download.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Record {
    /// sha256 (hex) of the converted file.
    pub sha256: String,
    /// The checkpoint's name.
    pub checkpoint: String,
    /// sha256 (hex) of the checkpoint as downloaded.
    pub checkpoint_sha256: String,
    /// Where it came from (a URL or a path).
    pub source: String,
    /// When, in UTC (RFC 3339, seconds).
    pub date: String,
}

impl Record {
    /// A record of now.
    pub fn now(sha256: String, checkpoint: &str, checkpoint_sha256: String, source: &str) -> Self {
        Self {
            sha256,
            checkpoint: checkpoint.into(),
            checkpoint_sha256,
            source: source.into(),
            date: utc_now(),
        }
    }

    /// Where the record of the cache entry `entry` lives.
    pub fn path_for(entry: &Path) -> PathBuf {
        let mut name = entry.file_name().unwrap_or_default().to_os_string();
        name.push(".sha256");
        entry.with_file_name(name)
    }

    /// The record of `entry`, if there is one.
    pub fn read(entry: &Path) -> Result<Option<Self>> {
        let path = Self::path_for(entry);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(Error::Io { path, source }),
        };
        Self::parse(&text)
            .map(Some)
            .ok_or_else(|| Error::InvalidInput(format!("{}: not a sha256 record", path.display())))
    }

    /// Writes the record of `entry` (atomically).
    pub fn write(&self, entry: &Path) -> Result<()> {
        let name = entry.file_name().unwrap_or_default().to_string_lossy();
        let text = format!(
            "# {name}: no published checksum; sha256 at its first download\n\
             sha256 {}\ncheckpoint {}\ncheckpoint_sha256 {}\nsource {}\ndate {}\n",
            self.sha256, self.checkpoint, self.checkpoint_sha256, self.source, self.date
        );
        write_atomic(&Self::path_for(entry), text.as_bytes())
    }

    fn parse(text: &str) -> Option<Self> {
        let field = |key: &str| {
            text.lines()
                .filter(|l| !l.starts_with('#'))
                .find_map(|l| l.strip_prefix(key)?.strip_prefix(' '))
                .map(|v| v.trim().to_string())
        };
        let hex =
            |v: String| (v.len() == 64 && v.bytes().all(|b| b.is_ascii_hexdigit())).then_some(v);
        Some(Self {
            sha256: hex(field("sha256")?)?,
            checkpoint: field("checkpoint")?,
            checkpoint_sha256: hex(field("checkpoint_sha256")?)?,
            source: field("source")?,
            date: field("date")?,
        })
    }
}

/// Now in UTC as `YYYY-MM-DDTHH:MM:SSZ`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    rfc3339(secs)
}

/// Seconds since 1970 as `YYYY-MM-DDTHH:MM:SSZ` (the proleptic Gregorian calendar).
fn rfc3339(secs: u64) -> String {
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    // Howard Hinnant's days-to-civil.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        // date -u -d @1766389212 +%FT%TZ
        assert_eq!(rfc3339(1_766_389_212), "2025-12-22T07:40:12Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
    }

    #[test]
    fn round_trip() {
        let dir = std::env::temp_dir().join(format!("lightglue-record-{}", std::process::id()));
        let entry = dir.join("x.safetensors");
        assert_eq!(Record::read(&entry).unwrap(), None);
        let r = Record::now("ab".repeat(32), "x.pth", "cd".repeat(32), "https://e/x.pth");
        r.write(&entry).unwrap();
        assert_eq!(Record::path_for(&entry), dir.join("x.safetensors.sha256"));
        assert_eq!(Record::read(&entry).unwrap(), Some(r));
        std::fs::write(Record::path_for(&entry), "sha256 12\n").unwrap();
        assert!(Record::read(&entry).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
