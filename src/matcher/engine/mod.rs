//! The kernel sets, one engine each: how a layer and the assignment head run on the GPU.
//!
//! The Fig. 3 loop (`super::forward`) knows what a layer does, never how: an [`Engine`] owns
//! its per-layer weights in the layout its kernels read, its scratch buffers, the recording
//! of a layer and of the head, its loop demands and largest size, and says what it can do.
//! A third kernel set is a third module here and one arm in `Matcher::new`
//! (`super::lightglue`).

pub(crate) mod per_point;
pub(crate) mod tiled;

use crate::error::Result;
use crate::gpu::{size_class, GpuContext, Recorder};
use crate::matcher::buffers::ImageBuffers;
use crate::matcher::buffers::Shape;
use crate::matcher::config::{KernelChoice, Precision};
use crate::matcher::kernels::confidence::{ConfidenceBuffers, Thresholds};
use crate::matcher::kernels::pairs::Pairs;
use crate::weights::Weights;

/// One kernel set.
pub(crate) trait Engine: Send + Sync + Sized {
    /// The buffers of one workspace (a size class) that only this set uses.
    type Scratch: Scratch;

    /// Uploads the weights of every layer in this set's layout and compiles its kernels.
    fn new(gpu: &GpuContext, weights: &Weights, precision: Precision) -> Result<Self>;

    /// Which set this is.
    fn set(&self) -> KernelChoice;

    /// How the activations are stored.
    fn precision(&self) -> Precision;

    /// Whether layer ℓ + 1 may be recorded before layer ℓ's counts are back: its kernels
    /// then take the live points from counts on the GPU, never from the host.
    fn records_ahead(&self) -> bool;

    /// Whether a batch of pairs runs as one: every dispatch of a layer over all its pairs
    /// (else the pairs of a batch run one after another).
    fn batches(&self) -> bool;

    /// The scratch of a workspace of `shape`; similarity blocks of at most `sim_budget`
    /// bytes where the set forms them.
    fn scratch(&self, gpu: &GpuContext, shape: &Shape, sim_budget: u64) -> Result<Self::Scratch>;

    /// Bytes of the largest buffer [`Engine::scratch`] makes for `shape`, without making it.
    fn largest_scratch(&self, shape: &Shape, sim_budget: u64) -> u64;

    /// The most points per image this device can take.
    fn max_points(&self, gpu: &GpuContext) -> usize;

    /// The loops of a forward over `n` points per image that grow with the points.
    fn loop_demands(&self, n: [u32; 2]) -> Vec<LoopDemand>;

    /// Records what the kernels need to know of the live points: those of the inputs, or
    /// (`Recount::Moved`) those after the moves that start a layer.
    fn recount(&self, rec: &mut Recorder, s: &mut Self::Scratch, how: Recount);

    /// Forgets the last [`Recount::Moved`] (its layer, recorded ahead, was discarded).
    fn undo_recount(&self, s: &mut Self::Scratch);

    /// Records both attention units of `layer` (eq. 1-5), updating both images' live states;
    /// `n` are the live rows of each side (exact, or an upper bound for a set that records
    /// ahead), attention staying inside each pair of `pairs`.
    fn record_layer(
        &self,
        rec: &mut Recorder,
        layer: usize,
        at: (&[ImageBuffers; 2], &Self::Scratch),
        n: [u32; 2],
        pairs: &Pairs,
    );

    /// Records the token confidence (eq. 9) of one image's live points, counted per pair.
    fn record_confidence(
        &self,
        rec: &mut Recorder,
        s: &Self::Scratch,
        how: (&Thresholds, &ConfidenceBuffers),
        n: [u32; 2],
        pairs: &Pairs,
    );

    /// Records `layer`'s assignment head (eq. 6-8) over the live points of `head.pairs`: from
    /// the states and the matchability logits, each image's log-sum-exps and best matches; with
    /// `log_assignment` (see [`Engine::check_log_assignment`]), the full `(M+1)×(N+1)` matrix.
    fn record_head(&self, rec: &mut Recorder, head: Head<Self::Scratch>);

    /// Whether [`Engine::record_head`] can write the full log-assignment for `n` points.
    fn check_log_assignment(&self, s: &Self::Scratch, n: [u32; 2]) -> Result<()>;
}

/// What [`Engine::record_head`] works on.
pub(crate) struct Head<'a, S> {
    pub layer: usize,
    pub img: &'a [ImageBuffers; 2],
    pub scratch: &'a S,
    /// Live rows of each side.
    pub n: [u32; 2],
    /// The pairs whose assignment is recorded (one for a set that does not batch).
    pub pairs: Pairs<'a>,
    pub log_assignment: Option<&'a wgpu::Buffer>,
}

/// Buffers of a workspace that belong to one kernel set.
pub(crate) trait Scratch: Send {
    /// Every storage buffer held.
    fn buffers(&self) -> Vec<&wgpu::Buffer>;

    /// Bytes held besides [`Scratch::buffers`].
    fn other_bytes(&self) -> u64 {
        0
    }
}

/// What [`Engine::recount`] follows.
pub(crate) enum Recount<'a> {
    /// The inputs' points, from the host.
    Inputs([u32; 2]),
    /// Each image's points moved into its other buffers, pruned (`prune`) to the kept points
    /// the confidence kernel counted into `counts`, or carried whole; `counts` is zeroed for
    /// the new layer.
    Moved {
        prune: [bool; 2],
        counts: &'a wgpu::Buffer,
    },
}

/// A kernel whose loops grow with the points of a call, and the iterations its worst
/// invocation takes (what a driver's loop budget must cover).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct LoopDemand {
    pub kernel: &'static str,
    pub what: String,
    pub iterations: u64,
}

/// The most points per image such that `bytes(class)` of every buffer that grows with the
/// points stays within one storage binding, `bytes` being given for the size class a call
/// of that many points is rounded up to.
pub(crate) fn most_points(
    gpu: &GpuContext,
    per_point: u64,
    fits: impl Fn(u64, u32) -> bool,
) -> usize {
    let l = gpu.limits();
    let max = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
    let mut n = (max / per_point) as usize;
    while n > 0 {
        let c = size_class(n as u64) as u32;
        if c as u64 * per_point <= max && fits(max, c) {
            break;
        }
        n -= n / 64 + 1;
    }
    n
}
