//! One call of the matcher: its options, how it waits, and what it measured.

use crate::matcher::config::MatcherConfig;
use crate::matcher::gpu_matches::GpuMatches;
use crate::matcher::matches::Trace;

/// How the host waits for the per-layer counts.
#[derive(Clone, Copy)]
pub(crate) enum Wait {
    Block,
    Async,
}

/// The query of a one-to-many call: its projected states and positional encodings,
/// computed once and copied into image 0's buffers for each candidate.
pub(crate) struct EncodedQuery {
    pub x: wgpu::Buffer,
    pub enc: wgpu::Buffer,
}

/// One call's options and what it measured.
pub(crate) struct Run<'t> {
    pub config: MatcherConfig,
    pub trace: Option<&'t mut Trace>,
    /// Image 0 already encoded.
    pub query: Option<&'t EncodedQuery>,
    pub wait: Wait,
    pub profile: bool,
    pub stats: RunStats,
    /// Where the matches go on the GPU instead of coming back (nothing is read back but
    /// the per-layer counts).
    pub out: Option<&'t GpuMatches>,
    /// The submission that wrote `out`, once it is recorded.
    pub written: Option<wgpu::SubmissionIndex>,
}

impl Run<'_> {
    pub fn new(config: &MatcherConfig, wait: Wait) -> Self {
        Self {
            config: config.clone(),
            trace: None,
            query: None,
            wait,
            profile: false,
            stats: RunStats::default(),
            out: None,
            written: None,
        }
    }
}

/// Where the time of one call went.
#[derive(Clone, Debug, Default)]
pub struct RunStats {
    /// From the call to the result.
    pub wall: std::time::Duration,
    /// Time the host spent waiting for the per-layer counts (GPU work of the layer included).
    pub readback_wait: std::time::Duration,
    /// Live points of (image 0, image 1) in each layer run.
    pub points: Vec<[u32; 2]>,
    /// GPU milliseconds and pass count per stage (`projections`, `self_attention`,
    /// `cross_attention`, `ffn`, `assignment`, `confidence`, `compaction`, `encode`), when
    /// profiled on a device with timestamp queries; empty otherwise.
    pub gpu_ms: std::collections::BTreeMap<&'static str, (f64, u32)>,
    /// (dispatches, compute passes) of each layer's submission.
    pub layer_work: Vec<(u32, u32)>,
    /// Bytes of the largest GPU buffer of the workspace used.
    pub largest_buffer_bytes: u64,
    /// Layers recorded and submitted before the counts of the layer before them came back
    /// (the tiled kernels, in adaptive mode).
    pub speculative_layers: u32,
    /// Speculative layers thrown away by an exit (0 or 1).
    pub discarded_layers: u32,
}
