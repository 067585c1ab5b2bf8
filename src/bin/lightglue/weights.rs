//! `lightglue weights`: the cache of released weights.
//!
//! ```sh
//! lightglue weights path                 # where each file is / would be
//! lightglue weights fetch                # download what is missing
//! lightglue weights import DIR           # install the released .pth files found in DIR
//! lightglue weights verify               # exit 1 unless all are cached
//! lightglue weights convert IN.pth OUT.safetensors
//! ```

use std::path::PathBuf;

use anyhow::bail;
use clap::{Subcommand, ValueEnum};
use lightglue_wgpu::weights::pretrained::{self, Cache, Kind, Pretrained};

use crate::Outcome;

/// Manage the cache of LightGlue / DISK / ALIKED weights (`$LIGHTGLUE_WEIGHTS_DIR`, else the
/// platform cache).
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print where each file is, or where it would be written.
    Path,
    /// Download (feature `download`), check and convert every missing file.
    Fetch,
    /// Install the released .pth files found in DIR (sha256-checked) into the cache; those
    /// not in DIR are skipped (an error when DIR holds none and some file is not cached).
    Import {
        /// Folder holding some of disk_lightglue.pth, aliked_lightglue.pth,
        /// disk-depth-save.pth (or depth-save.pth), aliked-{t16,n16,n16rot,n32}.pth.
        dir: PathBuf,
    },
    /// Check that every file is cached with the expected sha256 (exit 1 otherwise).
    Verify,
    /// Convert one checkpoint, as tools/convert_weights.py does.
    Convert {
        /// The PyTorch checkpoint.
        input: PathBuf,
        /// The safetensors file to write.
        output: PathBuf,
        /// Conversion rules (guessed from the contents by default).
        #[arg(long, value_enum)]
        kind: Option<KindArg>,
        /// Keep nested `transformers.{i}.*` names.
        #[arg(long)]
        keep_names: bool,
    },
}

/// `--kind`: which conversion rules.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum KindArg {
    Lightglue,
    Disk,
    Aliked,
}

/// Runs `lightglue weights`.
pub fn run(args: Args) -> anyhow::Result<Outcome> {
    let cache = Cache::from_env();
    match args.command {
        Command::Path => {
            for p in Pretrained::ALL {
                let source = p.source();
                match cache.find(&source) {
                    Some(path) => println!("{}", path.display()),
                    None => println!("{} (missing)", cache.target(&source)?.display()),
                }
            }
        }
        Command::Fetch => {
            for p in Pretrained::ALL {
                println!("{}", cache.get(&p.source())?.display());
            }
        }
        Command::Import { dir } => {
            let (mut found, mut skipped) = (0, 0);
            for p in Pretrained::ALL {
                let source = p.source();
                let pth = [p.pth_name(), p.released_name()]
                    .iter()
                    .map(|n| dir.join(n))
                    .find(|f| f.is_file());
                found += usize::from(pth.is_some());
                if let Ok(Some(path)) = cache.verify(&source) {
                    println!("{} (already cached)", path.display());
                    continue;
                }
                match pth {
                    Some(pth) => println!("{}", cache.install(&source, &pth)?.display()),
                    None => {
                        println!("skipped  {} (not in {})", p.pth_name(), dir.display());
                        skipped += 1;
                    }
                }
            }
            if found == 0 && skipped > 0 {
                bail!("{} holds none of the released .pth files", dir.display());
            }
            if skipped > 0 {
                eprintln!(
                    "{skipped} file(s) not imported; `lightglue weights verify` lists the cache"
                );
            }
        }
        Command::Verify => {
            let mut ok = true;
            for p in Pretrained::ALL {
                match cache.verify(&p.source()) {
                    Ok(Some(path)) => println!("ok       {}", path.display()),
                    Ok(None) => {
                        println!("missing  {}", p.cache_name());
                        ok = false;
                    }
                    Err(e) => {
                        println!("bad      {e}");
                        ok = false;
                    }
                }
            }
            if !ok {
                bail!("not every file is cached with its expected sha256");
            }
        }
        Command::Convert {
            input,
            output,
            kind,
            keep_names,
        } => {
            let kind = kind.map(|k| match k {
                KindArg::Lightglue => Kind::LightGlue,
                KindArg::Disk => Kind::Disk,
                KindArg::Aliked => Kind::Aliked,
            });
            pretrained::convert_file(&input, &output, kind, keep_names)?;
            let sha = pretrained::sha256_file(&output)?;
            println!("{} -> {} (sha256 {sha})", input.display(), output.display());
        }
    }
    Ok(Outcome::Done)
}
