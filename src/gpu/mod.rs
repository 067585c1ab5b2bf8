//! GPU plumbing: device context, shader loading, pipeline cache, dispatch recording, buffers.
//!
//! Nothing here knows about LightGlue; the model code composes these pieces.

mod buffer;
mod clock;
mod compose;
mod context;
mod counts;
mod loop_budget;
mod pipeline;
mod prepare;
mod profiler;
mod recorder;
mod scope;
mod shader;
mod subgroups;
mod task;

pub use buffer::{size_class, Readback, STORAGE};
pub(crate) use clock::Instant;
pub use compose::F16;
pub use context::{AdapterSummary, ContextOptions, GpuContext, PIPELINE_CACHE_ENV};
pub use counts::{Counter, Counts, GpuCounts, GridRule, Source, ENTRIES};
pub use loop_budget::{measure_loops, probe_loops, LoopProbe, Metered, PROBE_ITERATIONS};
pub(crate) use pipeline::kernels;
pub use pipeline::{BindKind, Binding, Kernel, PipelineCache, PipelineTiming};
pub use prepare::{stderr_progress, PrepareHook, PrepareProgress};
pub use profiler::Profiler;
pub use recorder::{read, write, Access, Bind, Grid, Recorder, RecorderState};
pub use shader::{specialize, validate, ShaderSource};
pub use task::Pending;
