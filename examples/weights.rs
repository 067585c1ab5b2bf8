//! The pretrained-weights cache from the command line.
//!
//! ```sh
//! cargo run --release --example weights -- path            # where each file is / would be
//! cargo run --release --example weights -- fetch           # download what is missing
//! cargo run --release --example weights -- import DIR      # install the .pth files in DIR
//! cargo run --release --example weights -- verify          # exit 1 unless all are cached
//! cargo run --release --example weights -- convert IN.pth OUT.safetensors
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use lightglue_wgpu::weights::pretrained::{self, Cache, Kind, Pretrained};

#[derive(Parser)]
#[command(about = "Manage the cache of LightGlue / DISK weights")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print where each file is, or where it would be written.
    Path,
    /// Download (feature `download`), check and convert every missing file.
    Fetch,
    /// Install the released .pth files found in DIR (sha256-checked) into the cache.
    Import {
        /// Folder holding disk_lightglue.pth, aliked_lightglue.pth, disk-depth-save.pth.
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

#[derive(Clone, Copy, ValueEnum)]
enum KindArg {
    Lightglue,
    Disk,
}

fn run(args: Args) -> lightglue_wgpu::Result<bool> {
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
            for p in Pretrained::ALL {
                let source = p.source();
                if let Ok(Some(path)) = cache.verify(&source) {
                    println!("{} (already cached)", path.display());
                    continue;
                }
                let pth = [p.pth_name(), p.released_name()]
                    .iter()
                    .map(|n| dir.join(n))
                    .find(|f| f.is_file())
                    .unwrap_or_else(|| dir.join(p.pth_name()));
                println!("{}", cache.install(&source, &pth)?.display());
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
            return Ok(ok);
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
            });
            pretrained::convert_file(&input, &output, kind, keep_names)?;
            let sha = pretrained::sha256_file(&output)?;
            println!("{} -> {} (sha256 {sha})", input.display(), output.display());
        }
    }
    Ok(true)
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
