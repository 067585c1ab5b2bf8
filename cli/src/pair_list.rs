//! The pairs of a `pairs` job: read from a pairs file (each bad line reported and skipped),
//! or made from the images of a folder or the names a feature file holds.

use std::collections::HashMap;
#[cfg(feature = "hdf5")]
use std::collections::HashSet;
use std::path::Path;

use anyhow::Context;
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc;

#[cfg(feature = "hdf5")]
use crate::job::PREFIX;

/// Where a job's pairs come from.
#[derive(Clone, Copy, Debug)]
pub enum PairSource<'a> {
    /// A pairs file, `name0 name1` per line (hloc's format).
    File(&'a Path),
    /// Every two images of the folder.
    Exhaustive,
    /// Each image with the next K, by name.
    Sequential(usize),
}

/// The images a job may pair.
#[derive(Clone, Copy, Debug)]
pub enum Catalog<'a> {
    /// The JPEG and PNG files of a folder (recursively), named by their paths in it.
    Folder(&'a Path),
    /// The images a feature file holds (`--input-features`), by the names it gives them.
    Names {
        /// The names, sorted.
        names: &'a [String],
        /// The file, for messages.
        file: &'a Path,
    },
}

impl Catalog<'_> {
    /// Every image, sorted by name.
    fn names(&self) -> anyhow::Result<Vec<String>> {
        match self {
            Catalog::Folder(dir) => list_images(dir),
            Catalog::Names { names, .. } => Ok(names.to_vec()),
        }
    }

    /// Whether `name` is one of them.
    fn has(&self, name: &str) -> bool {
        match self {
            Catalog::Folder(dir) => dir.join(name).is_file(),
            Catalog::Names { names, .. } => {
                names.binary_search_by(|n| n.as_str().cmp(name)).is_ok()
            }
        }
    }

    /// Where they are, for messages.
    fn place(&self) -> String {
        match self {
            Catalog::Folder(dir) => dir.display().to_string(),
            Catalog::Names { file, .. } => file.display().to_string(),
        }
    }
}

/// The images of a folder (JPEG and PNG, recursively), as sorted names with '/'.
fn list_images(dir: &Path) -> anyhow::Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> anyhow::Result<()> {
        let cannot = || format!("cannot read {}", dir.display());
        for e in std::fs::read_dir(dir).with_context(cannot)? {
            let e = e.with_context(cannot)?;
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out)?;
            } else if p
                .extension()
                .map(|x| {
                    let x = x.to_string_lossy().to_ascii_lowercase();
                    x == "jpg" || x == "jpeg" || x == "png"
                })
                .unwrap_or(false)
            {
                let rel = p.strip_prefix(root).expect("under the root");
                let name: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push(name.join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// The job's pairs, and how many input lines were rejected (each reported).
pub fn build_pairs(
    source: PairSource,
    images: Catalog,
) -> anyhow::Result<(Vec<(String, String)>, usize)> {
    let mut rejected = 0;
    let mut pairs = Vec::new();
    if let PairSource::File(file) = source {
        let text = std::fs::read_to_string(file)
            .with_context(|| format!("cannot read {}", file.display()))?;
        let mut seen: HashMap<(String, String), usize> = HashMap::new();
        let mut exists: HashMap<String, bool> = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let at = format!("{}:{}", file.display(), i + 1);
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let parts: Vec<&str> = line.split_whitespace().collect();
            if parts.len() != 2 {
                eprintln!(
                    "{at}: expected two image names, found {}; line skipped",
                    parts.len()
                );
                rejected += 1;
                continue;
            }
            let (a, b) = (parts[0].to_string(), parts[1].to_string());
            if a == b {
                eprintln!("{at}: {a} is paired with itself; line skipped");
                rejected += 1;
                continue;
            }
            let key = if a < b {
                (a.clone(), b.clone())
            } else {
                (b.clone(), a.clone())
            };
            if let Some(first) = seen.get(&key) {
                eprintln!("{at}: {a} {b} duplicates line {first}; line skipped");
                rejected += 1;
                continue;
            }
            let mut missing = None;
            for n in [&a, &b] {
                let ok = *exists.entry(n.clone()).or_insert_with(|| images.has(n));
                if !ok {
                    missing = Some(n.clone());
                    break;
                }
            }
            if let Some(n) = missing {
                eprintln!(
                    "{at}: no image {n} in {}; pair {a} {b} skipped",
                    images.place()
                );
                rejected += 1;
                continue;
            }
            seen.insert(key, i + 1);
            pairs.push((a, b));
        }
    } else {
        let names = images.names()?;
        let k = match source {
            PairSource::Sequential(k) => k,
            _ => names.len(),
        };
        for i in 0..names.len() {
            for j in i + 1..names.len().min(i + 1 + k) {
                pairs.push((names[i].clone(), names[j].clone()));
            }
        }
    }
    Ok((pairs, rejected))
}

/// Rejects each pair whose hloc key another pair of the list already has (each
/// reported); returns how many.
#[cfg(feature = "hdf5")]
pub fn reject_key_collisions(pairs: &mut Vec<(String, String)>) -> usize {
    let bad = hloc::key_collisions(pairs);
    for (i, key, j) in &bad {
        let ((a, b), (c, d)) = (&pairs[*i], &pairs[*j]);
        eprintln!("{PREFIX}: pair {a} {b} has hloc's key {key}, as pair {c} {d}; pair skipped");
    }
    let drop: HashSet<usize> = bad.iter().map(|b| b.0).collect();
    let mut k = 0;
    pairs.retain(|_| {
        k += 1;
        !drop.contains(&(k - 1))
    });
    drop.len()
}
