//! `lightglue-match-pairs`: the `match_pairs` job as an installable binary (cargo feature
//! `cli`, with `hdf5` for `--h5`):
//!
//! ```sh
//! cargo install lightglue-wgpu --features cli,hdf5
//! lightglue-match-pairs --images DIR --pairs pairs.txt --database out.db --h5 OUT
//! ```
//!
//! It is compiled from the example's own source (`examples/match_pairs.rs`), so the two
//! cannot drift apart; see there for the options.

#[path = "../../examples/match_pairs.rs"]
mod match_pairs;

fn main() -> std::process::ExitCode {
    match_pairs::main()
}
