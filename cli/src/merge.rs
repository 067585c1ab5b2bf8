//! `lightglue merge`: the databases (or h5 folders) of shards joined into one.

use std::path::{Path, PathBuf};

use lightglue_wgpu::io::colmap::Database;
#[cfg(feature = "hdf5")]
use lightglue_wgpu::io::hloc::HlocFiles;

use crate::{BadInput, Outcome};

/// Join shard databases (or shard `--h5` folders) into one; images are matched by name,
/// renumbered where ids collide, and pairs already there are kept.
#[derive(clap::Args, Debug)]
#[command(group = clap::ArgGroup::new("merge_out").required(true))]
pub struct Args {
    /// The database to write (created, or added to); the inputs are databases.
    #[arg(long, group = "merge_out")]
    database: Option<PathBuf>,
    /// The h5 folder to write (created, or added to); the inputs are h5 folders.
    #[cfg(feature = "hdf5")]
    #[arg(long, value_name = "DIR", group = "merge_out")]
    h5: Option<PathBuf>,
    /// The databases (or folders) to join.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

/// Runs `lightglue merge`.
pub fn run(args: &Args) -> anyhow::Result<Outcome> {
    #[cfg(feature = "hdf5")]
    if let Some(dir) = &args.h5 {
        merge_h5(dir, &args.inputs)?;
        return Ok(Outcome::Done);
    }
    match &args.database {
        Some(db) => merge(db, &args.inputs)?,
        None => return Err(BadInput("merge needs --database OUT.db".into()).into()),
    }
    Ok(Outcome::Done)
}

/// Adds each input database to `out`.
fn merge(out: &Path, inputs: &[PathBuf]) -> anyhow::Result<()> {
    let mut db = Database::open(out)?;
    for p in inputs {
        let s = db.merge_from(p)?;
        println!(
            "{}: {} images, {} keypoint sets, {} pairs added ({} already there){}",
            p.display(),
            s.images,
            s.keypoints,
            s.pairs,
            s.duplicate_pairs,
            if s.dropped_geometries > 0 {
                format!(
                    "; {} two-view geometries dropped (image order flipped: verify again)",
                    s.dropped_geometries
                )
            } else {
                String::new()
            }
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}

/// Joins shard h5 folders: the output takes the first input's settings when it is new.
#[cfg(feature = "hdf5")]
fn merge_h5(out: &Path, inputs: &[PathBuf]) -> anyhow::Result<()> {
    let (first, settings) = HlocFiles::existing(&inputs[0])?;
    let files = HlocFiles::open(out, first.precision(), &settings)?;
    for p in inputs {
        let s = files.merge_from(p)?;
        println!(
            "{}: {} images, {} pairs added ({} images, {} pairs already there)",
            p.display(),
            s.images,
            s.pairs,
            s.images_present,
            s.pairs_present
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}
