//! LightGlue: the matcher, its settings and adaptive rules, and how it runs on the GPU.
//!
//! - [`Matcher`] (`lightglue.rs`): weights in, matches out; `model.rs` the calls up to the
//!   forward pass, `forward.rs` the paper's Fig. 3 loop.
//! - [`decisions`]: the early-exit and pruning rules as pure functions.
//! - `units.rs`: the units every kernel set shares (input encoding, token confidence,
//!   matchability, compaction, filter); `engine/`: the kernel sets (`tiled`, `per_point`),
//!   each the attention layers and the assignment head behind one interface.
//! - `kernels` (hidden from the docs, not a stable API): the host side of each shader of
//!   `shaders/matcher/`.

mod buffers;
mod config;
pub mod decisions;
mod engine;
mod forward;
#[doc(hidden)]
pub mod kernels;
mod lightglue;
mod matches;
mod model;
mod run;
mod units;
mod workspace;

pub use config::{KernelChoice, MatcherConfig, Precision};
pub use lightglue::Matcher;
pub use matches::{LayerTrace, Matches, Trace};
pub use run::RunStats;
