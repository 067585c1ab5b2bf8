//! LightGlue: the matcher, its settings and adaptive rules, and how it runs on the GPU.
//!
//! - [`Matcher`] (`lightglue.rs`): weights in, matches out; `model.rs` the calls up to the
//!   forward pass, `forward.rs` the paper's Fig. 3 loop.
//! - [`GpuMatches`] (`gpu_matches.rs`): matches written into buffers a render pass draws
//!   from, with no readback.
//! - [`decisions`]: the early-exit and pruning rules as pure functions.
//! - `batch.rs`: many pairs through the layers at once, each with its own exit and pruning;
//!   `layout.rs` where each pair lives on the GPU and what it does after a layer.
//! - `units.rs`: the units every kernel set shares (input encoding, token confidence,
//!   matchability, compaction, filter); `engine/`: the kernel sets (`tiled`, `per_point`),
//!   each the attention layers and the assignment head behind one interface.
//! - `kernels` (hidden from the docs, not a stable API): the host side of each shader of
//!   `shaders/matcher/`.

mod batch;
mod buffers;
mod config;
pub mod decisions;
mod engine;
mod forward;
mod gpu_matches;
#[doc(hidden)]
pub mod kernels;
mod layout;
mod lightglue;
mod matches;
mod model;
pub mod released;
mod run;
mod units;
mod workspace;

pub use batch::BatchStats;
pub use config::{KernelChoice, MatcherConfig, Precision};
pub use gpu_matches::{
    GpuMatchInfo, GpuMatches, MATCH_DRAW_BYTES, MATCH_DRAW_USAGE, MATCH_LIST_USAGE,
};
pub use lightglue::Matcher;
pub use matches::{LayerTrace, Matches, Trace};
pub use run::RunStats;
