//! The matcher: weights in, matches out, on the kernel set chosen when it is built.

use crate::error::{Error, Result};
use crate::features::{Features, GpuFeatures};
use crate::gpu::GpuContext;
use crate::matcher::batch::{BatchInput, BatchStats};
use crate::matcher::config::{KernelChoice, MatcherConfig, Precision};
use crate::matcher::engine::{per_point::PerPoint, tiled::Tiled, Engine};
use crate::matcher::gpu_matches::{GpuMatchInfo, GpuMatches};
use crate::matcher::matches::{Matches, Trace};
use crate::matcher::model::Model;
use crate::matcher::run::{Run, RunStats, Wait};
use crate::weights::{Variant, Weights};

/// LightGlue on a GPU: built once from weights, then matches image pairs.
///
/// `Send + Sync`: calls from several threads each take a workspace of their own and share the
/// device's queue.
pub struct Matcher {
    gpu: GpuContext,
    config: MatcherConfig,
    variant: Variant,
    model: Sets,
}

/// The model on the kernel set chosen in [`Matcher::new`].
enum Sets {
    Tiled(Model<Tiled>),
    PerPoint(Model<PerPoint>),
}

/// `$body` with `$m` bound to the model, whichever set it runs on.
macro_rules! with_model {
    ($self:expr, $m:ident => $body:expr) => {
        match &$self.model {
            Sets::Tiled($m) => $body,
            Sets::PerPoint($m) => $body,
        }
    };
}

impl Matcher {
    /// Uploads the weights and compiles every kernel (see [`GpuContext::prepare_pipelines`]).
    pub fn new(gpu: &GpuContext, weights: &Weights, config: MatcherConfig) -> Result<Self> {
        let v = weights.variant;
        check_config(&config, v)?;
        // The one place that knows the kernel sets.
        let model = match choose(gpu, config.kernels)? {
            KernelChoice::PerPoint => Sets::PerPoint(Model::new(gpu, weights, &config)?),
            _ => Sets::Tiled(Model::new(gpu, weights, &config)?),
        };
        // Compiled now, not inside the first match (lavapipe compiles at first dispatch).
        gpu.prepare_pipelines()?;
        Ok(Self {
            gpu: gpu.clone(),
            config,
            variant: v,
            model,
        })
    }

    /// The kernel set that [`Matcher::new`] compiles for `choice` on `gpu`
    /// ([`KernelChoice::Auto`]: `LIGHTGLUE_KERNELS`, else by the adapter), known before any
    /// matcher is built (the bindings report it).
    pub fn resolve_kernels(gpu: &GpuContext, choice: KernelChoice) -> Result<KernelChoice> {
        choose(gpu, choice)
    }

    /// The settings.
    pub fn config(&self) -> &MatcherConfig {
        &self.config
    }

    /// The model variant of the weights.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The kernel set compiled: [`KernelChoice::Tiled`] or [`KernelChoice::PerPoint`].
    pub fn kernels(&self) -> KernelChoice {
        with_model!(self, m => m.engine.set())
    }

    /// The storage precision of the activations compiled: [`Precision::F16`] only where it
    /// was asked for (and could run), else [`Precision::F32`].
    pub fn precision(&self) -> Precision {
        with_model!(self, m => m.engine.precision())
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// The most points per image this device can take: the largest buffer of a size class
    /// (the self-attention projections, `[n, 768]`, of one image for the per-point kernels
    /// and of both at the activations' precision for the tiled ones; the tiled assignment's
    /// partials, `[n, ⌈n/64⌉]` of 8 bytes, beyond 32,768 f16 points) must fit one storage
    /// binding.
    pub fn max_points(&self) -> usize {
        with_model!(self, m => m.engine.max_points(&self.gpu))
    }

    /// Bytes of the largest single GPU buffer a call with `m` and `n` points uses (the
    /// workspace of that size class is allocated if none is pooled).
    pub fn largest_buffer_bytes(&self, m: usize, n: usize) -> Result<u64> {
        with_model!(self, model => model.largest_buffer_bytes(m, n))
    }

    /// Bytes of GPU memory the matcher's workspaces hold now.
    pub fn workspace_bytes(&self) -> u64 {
        with_model!(self, m => m.workspace_bytes())
    }

    /// Matches two images' features, blocking the thread until done.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_features(&self, f0: &Features, f1: &Features) -> Result<Matches> {
        self.match_features_with(f0, f1, &self.config)
    }

    /// [`Matcher::match_features`] with other settings for this call: early exit, pruning,
    /// the filter threshold and the number of layers change nothing on the GPU, so no weight
    /// is uploaded again (`similarity_chunk_bytes`, `kernels` and `precision` stay the
    /// matcher's).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_features_with(
        &self,
        f0: &Features,
        f1: &Features,
        config: &MatcherConfig,
    ) -> Result<Matches> {
        check_config(config, self.variant)?;
        let mut run = Run::new(config, Wait::Block);
        pollster::block_on(self.match_host(f0, f1, &mut run))
    }

    /// Matches one query against many candidates (localisation against retrieved images),
    /// blocking: on the tiled kernels as one batch ([`Matcher::match_batch`]); on the
    /// per-point ones the query's input projection and positional encodings are computed once
    /// and one workspace serves every candidate. Each result is what
    /// [`Matcher::match_features`] gives for (query, candidate).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_one_to_many(
        &self,
        query: &Features,
        candidates: &[Features],
    ) -> Result<Vec<Matches>> {
        with_model!(self, m => m.match_one_to_many(query, candidates))
    }

    /// Matches a batch of pairs at once, blocking: each pair keeps its own early exit and
    /// pruning, and gets what [`Matcher::match_features`] gives for it alone (the same
    /// matches, stop layer and pruning). Pairs may all differ in size. A pair the matcher
    /// cannot take gets its own error; the others are matched. The batch is split where its
    /// buffers would pass the device's binding limit or
    /// [`MatcherConfig::batch_buffer_bytes`].
    ///
    /// On the tiled kernels every dispatch of a layer serves all live pairs; the per-point
    /// kernels (CPU adapters, which one pair already fills) run the pairs one after another.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_batch(&self, pairs: &[(Features, Features)]) -> Vec<Result<Matches>> {
        self.match_batch_profiled(pairs).0
    }

    /// [`Matcher::match_batch`], and what it measured.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_batch_profiled(
        &self,
        pairs: &[(Features, Features)],
    ) -> (Vec<Result<Matches>>, BatchStats) {
        let mut stats = BatchStats::default();
        let src = BatchInput::Host(pairs);
        let out = with_model!(self, m => pollster::block_on(
            m.match_batch(src, &self.config, Wait::Block, &mut stats)
        ));
        (out, stats)
    }

    /// [`Matcher::match_batch`] without blocking the thread, as
    /// [`Matcher::match_features_async`].
    pub async fn match_batch_async(
        &self,
        pairs: &[(Features<'_>, Features<'_>)],
    ) -> Vec<Result<Matches>> {
        let mut stats = BatchStats::default();
        let src = BatchInput::Host(pairs);
        with_model!(self, m => m.match_batch(src, &self.config, Wait::Async, &mut stats).await)
    }

    /// [`Matcher::match_batch`] over features already in GPU buffers on this device (as
    /// [`Matcher::match_gpu_features`]), blocking.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_batch_gpu(&self, pairs: &[(GpuFeatures, GpuFeatures)]) -> Vec<Result<Matches>> {
        let mut stats = BatchStats::default();
        let src = BatchInput::Gpu(pairs);
        with_model!(self, m => pollster::block_on(
            m.match_batch(src, &self.config, Wait::Block, &mut stats)
        ))
    }

    /// Bytes of the largest single GPU buffer that [`Matcher::match_batch`] over pairs of
    /// these `(m, n)` points uses, once split to fit; known before it runs.
    pub fn largest_batch_buffer_bytes(&self, sizes: &[(usize, usize)]) -> Result<u64> {
        with_model!(self, m => m.largest_batch_buffer(sizes))
    }

    /// Matches and reports where the time went; with `gpu_timestamps`, also the GPU time per
    /// stage (each submission is then waited for, so the wall time is not representative).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_profiled(
        &self,
        f0: &Features,
        f1: &Features,
        gpu_timestamps: bool,
    ) -> Result<(Matches, RunStats)> {
        let mut run = Run::new(&self.config, Wait::Block);
        run.profile = gpu_timestamps;
        let m = pollster::block_on(self.match_host(f0, f1, &mut run))?;
        Ok((m, run.stats))
    }

    /// Matches without blocking the thread: between layers the future yields while the GPU
    /// works, so it can be polled from a render loop or an async executor.
    pub async fn match_features_async(
        &self,
        f0: &Features<'_>,
        f1: &Features<'_>,
    ) -> Result<Matches> {
        let mut run = Run::new(&self.config, Wait::Async);
        self.match_host(f0, f1, &mut run).await
    }

    /// Matches and records intermediate tensors (slow: reads back every layer).
    /// `log_assignment` also returns the final log-assignment matrix, which must fit one
    /// similarity chunk.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_traced(
        &self,
        f0: &Features,
        f1: &Features,
        log_assignment: bool,
    ) -> Result<(Matches, Trace)> {
        let mut trace = Trace {
            log_assignment: log_assignment.then(Vec::new),
            ..Default::default()
        };
        let mut run = Run::new(&self.config, Wait::Block);
        run.trace = Some(&mut trace);
        let m = pollster::block_on(self.match_host(f0, f1, &mut run))?;
        Ok((m, trace))
    }

    /// Matches features that are already in GPU buffers on this matcher's device; nothing
    /// goes through the CPU but the per-layer counts and the results. The buffers must be
    /// `COPY_SRC`; their values are not checked (NaNs propagate).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_gpu_features(&self, f0: &GpuFeatures, f1: &GpuFeatures) -> Result<Matches> {
        pollster::block_on(self.match_on_gpu(f0, f1, Wait::Block))
    }

    /// [`Matcher::match_gpu_features`] without blocking the thread, as
    /// [`Matcher::match_features_async`].
    pub async fn match_gpu_features_async(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
    ) -> Result<Matches> {
        self.match_on_gpu(f0, f1, Wait::Async).await
    }

    /// Matches features in GPU buffers and writes the matches into `out` on the GPU
    /// (see [`GpuMatches`] for its layout), blocking until the list's submission is recorded
    /// (not until the GPU has run it). Only the per-layer counts are read back; the matches,
    /// scores and order are those of [`Matcher::match_gpu_features`]. `out` must hold
    /// min(m, n) matches.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn match_gpu_features_into(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
        out: &GpuMatches,
    ) -> Result<GpuMatchInfo> {
        pollster::block_on(self.match_into(f0, f1, out, Wait::Block))
    }

    /// [`Matcher::match_gpu_features_into`] without blocking the thread, for a frame loop:
    /// the future resolves once the list's submission is recorded, so a render pass submitted
    /// after that draws this match. Between layers it waits for the small per-layer counts;
    /// with the tiled kernels the next layer is already submitted then, so the GPU does not
    /// wait for the host. With [`GpuContext::set_caller_polls`] it starts no thread: poll it
    /// once per frame ([`crate::Pending`]).
    ///
    /// ```no_run
    /// # use lightglue_wgpu::*;
    /// # fn run(matcher: std::sync::Arc<Matcher>, f0: GpuFeatures, f1: GpuFeatures) -> Result<()> {
    /// matcher.gpu().set_caller_polls(true);
    /// let out = GpuMatches::new(matcher.gpu(), f0.count.min(f1.count), 2)?;
    /// let list = out.clone();
    /// let mut task = Pending::new(async move {
    ///     matcher.match_gpu_features_into_async(&f0, &f1, &list).await
    /// });
    /// loop {
    ///     if let Some(info) = task.poll() {
    ///         println!("stopped after {} layers", info?.stop_layer);
    ///         break; // draw_indirect(&out.draw, 0) from here on
    ///     }
    ///     // render the frame
    /// }
    /// # Ok(()) }
    /// ```
    pub async fn match_gpu_features_into_async(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
        out: &GpuMatches,
    ) -> Result<GpuMatchInfo> {
        self.match_into(f0, f1, out, Wait::Async).await
    }

    async fn match_into(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
        out: &GpuMatches,
        wait: Wait,
    ) -> Result<GpuMatchInfo> {
        let mut run = Run::new(&self.config, wait);
        run.out = Some(out);
        let m = with_model!(self, model => model.match_on_gpu(f0, f1, &mut run).await)?;
        Ok(GpuMatchInfo {
            stop_layer: m.stop_layer,
            points: [f0.count, f1.count],
            submission: run.written,
        })
    }

    async fn match_on_gpu(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
        wait: Wait,
    ) -> Result<Matches> {
        let mut run = Run::new(&self.config, wait);
        with_model!(self, m => m.match_on_gpu(f0, f1, &mut run).await)
    }

    async fn match_host(
        &self,
        f0: &Features<'_>,
        f1: &Features<'_>,
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        with_model!(self, m => m.match_host(f0, f1, run).await)
    }
}

fn check_config(config: &MatcherConfig, v: Variant) -> Result<()> {
    // A NaN would silently turn a test off (no exit, no pruning) or drop every match.
    let thresholds = [
        ("depth_confidence", config.depth_confidence),
        ("width_confidence", config.width_confidence),
        ("filter_threshold", config.filter_threshold),
    ];
    if let Some((name, _)) = thresholds.iter().find(|(_, t)| t.is_nan()) {
        return Err(Error::InvalidInput(format!("{name} is NaN")));
    }
    if config.n_layers == 0 || config.n_layers > v.n_layers {
        return Err(Error::InvalidInput(format!(
            "n_layers = {} but the weights have {} layers",
            config.n_layers, v.n_layers
        )));
    }
    Ok(())
}

/// The set `choice` means on this device (`Auto` reads `LIGHTGLUE_KERNELS`).
fn choose(gpu: &GpuContext, choice: KernelChoice) -> Result<KernelChoice> {
    let choice = match (choice, std::env::var("LIGHTGLUE_KERNELS")) {
        (KernelChoice::Auto, Ok(v)) if !v.is_empty() => v
            .parse()
            .map_err(|e: String| Error::InvalidInput(format!("LIGHTGLUE_KERNELS: {e}")))?,
        (c, _) => c,
    };
    let tiled = crate::matcher::kernels::tiled::supported(gpu);
    match choice {
        KernelChoice::PerPoint => Ok(KernelChoice::PerPoint),
        KernelChoice::Auto if !gpu.adapter().is_cpu() && tiled.is_ok() => Ok(KernelChoice::Tiled),
        KernelChoice::Auto => Ok(KernelChoice::PerPoint),
        KernelChoice::Tiled => tiled.map(|_| KernelChoice::Tiled).map_err(|e| {
            Error::InvalidInput(format!(
                "the tiled (gpu) kernels cannot run on this device: {e}"
            ))
        }),
    }
}
