//! LightGlue: the matcher built from the GPU units, and its adaptive rules.

mod config;
pub mod cost;
pub mod decisions;
mod features;
mod matcher;
mod units;
mod workspace;

pub use config::{KernelChoice, MatcherConfig, Precision};
pub use features::{FeatureSet, Features, GpuFeatures, LayerTrace, Matches, Trace};
pub use matcher::{Matcher, RunStats};
