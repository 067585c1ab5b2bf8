//! The matcher: the paper's Fig. 3 as host code over the GPU units.

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::gpu::{Counter, GpuContext, Profiler, Readback, Recorder, RecorderState, Source};
use crate::kernels::confidence::{ImageCounts, LayerCounts, Thresholds};
use crate::kernels::linear::Linear;
use crate::kernels::MatView;
use crate::weights::{Variant, Weights, DIM};

use super::config::{KernelChoice, MatcherConfig, Precision};
use super::decisions::{confidence_threshold, keep_threshold, should_exit, should_prune};
use super::features::{Features, GpuFeatures, LayerTrace, Matches, Trace};
use super::units::{
    loop_demands, record_carry, record_prune, use_tiled, AssignmentHead, CrossAttentionUnit,
    Kernels, Points, SelfAttentionUnit, TokenConfidence,
};
use super::workspace::Workspace;

/// Workspaces kept for reuse (one per recent size class).
const POOL: usize = 2;

struct Layer {
    self_attention: SelfAttentionUnit,
    cross_attention: CrossAttentionUnit,
    assignment: AssignmentHead,
    /// Absent after the last layer, which never exits or prunes.
    confidence: Option<TokenConfidence>,
}

/// LightGlue on a GPU: built once from weights, then matches image pairs.
///
/// `Send + Sync`: calls from several threads each take a workspace of their own and share the
/// device's queue.
pub struct Matcher {
    gpu: GpuContext,
    config: MatcherConfig,
    variant: Variant,
    kernels: Kernels,
    input_proj: Option<Linear>,
    posenc: wgpu::Buffer,
    layers: Vec<Layer>,
    pool: Mutex<Vec<Workspace>>,
}

/// How the host waits for the per-layer counts.
enum Wait {
    Block,
    Async,
}

/// The query of [`Matcher::match_one_to_many`]: its projected states and positional
/// encodings, computed once and copied into image 0's buffers for each candidate.
struct EncodedQuery {
    x: wgpu::Buffer,
    enc: wgpu::Buffer,
}

/// One call's options and what it measured.
struct Run<'t> {
    config: MatcherConfig,
    trace: Option<&'t mut Trace>,
    /// Image 0 already encoded.
    query: Option<&'t EncodedQuery>,
    wait: Wait,
    profile: bool,
    stats: RunStats,
}

impl<'t> Run<'t> {
    fn new(config: &MatcherConfig, wait: Wait) -> Self {
        Self {
            config: config.clone(),
            trace: None,
            query: None,
            wait,
            profile: false,
            stats: RunStats::default(),
        }
    }
}

/// What every layer of one call records.
struct Plan<'c> {
    cfg: &'c MatcherConfig,
    /// Whether layers that may stop or prune count their confident and kept points.
    counts: bool,
}

/// Where the host is in the layers: the layer whose counts come next, its points, the slot
/// of the tiled kernels' live counts, and the prunings done per image.
struct Depth {
    layer: usize,
    n: [u32; 2],
    slot: u32,
    compactions: [u32; 2],
}

/// What starts a layer after one that may stop or prune.
#[derive(Clone, Copy)]
struct Moves {
    /// Points of the layer before.
    prev: [u32; 2],
    /// Per image: pruned (compacted) into the other buffers.
    prune: [bool; 2],
    /// Every image not pruned is moved too (a layer recorded ahead of its counts).
    carry: bool,
}

/// A submitted layer.
struct Recorded {
    index: wgpu::SubmissionIndex,
    /// Whether it counts its confident and kept points for the host.
    decides: bool,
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

impl Matcher {
    /// Uploads the weights and compiles every kernel (see [`GpuContext::prepare_pipelines`]).
    pub fn new(gpu: &GpuContext, weights: &Weights, config: MatcherConfig) -> Result<Self> {
        let v = weights.variant;
        check_config(&config, v)?;
        let tiled = use_tiled(gpu, config.kernels)?;
        let kernels = Kernels::new(gpu, tiled, config.precision)?;
        let input_proj = match &weights.input_proj {
            Some((w, b)) => Some(Linear::new(gpu, "input_proj", w, Some(b), 1.0)?),
            None => None,
        };
        let mut layers = Vec::new();
        // Every layer of the weights, so that a call may run as many as it asks for.
        for i in 0..v.n_layers {
            layers.push(Layer {
                self_attention: SelfAttentionUnit::new(gpu, i, &weights.self_attn[i], tiled)?,
                cross_attention: CrossAttentionUnit::new(gpu, i, &weights.cross_attn[i], tiled)?,
                assignment: AssignmentHead::new(gpu, i, &weights.assignment[i])?,
                confidence: if i + 1 < v.n_layers {
                    Some(TokenConfidence::new(
                        gpu,
                        i,
                        weights.confidence.get(i),
                        &weights.assignment[i],
                    )?)
                } else {
                    None
                },
            });
        }
        let posenc = gpu.upload("posenc.Wr", &weights.posenc.data)?;
        // Compiled now, not inside the first match (lavapipe compiles at first dispatch).
        gpu.prepare_pipelines()?;
        Ok(Self {
            gpu: gpu.clone(),
            config,
            variant: v,
            kernels,
            input_proj,
            posenc,
            layers,
            pool: Mutex::new(Vec::new()),
        })
    }

    /// The settings.
    pub fn config(&self) -> &MatcherConfig {
        &self.config
    }

    /// The model variant of the weights.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The kernel variant compiled: [`KernelChoice::Gpu`] or [`KernelChoice::Cpu`].
    pub fn kernels(&self) -> KernelChoice {
        if self.kernels.tiled.is_some() {
            KernelChoice::Gpu
        } else {
            KernelChoice::Cpu
        }
    }

    /// The storage precision of the activations compiled: [`Precision::F16`] only where it
    /// was asked for (and could run), else [`Precision::F32`].
    pub fn precision(&self) -> Precision {
        self.kernels
            .tiled
            .as_ref()
            .map_or(Precision::F32, |t| t.precision)
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.gpu
    }

    /// The most points per image this device can take: the largest buffer, `[n, 768]` for
    /// the self-attention projections of a size class (of both images, at the activations'
    /// precision, for the tiled kernels), must fit one storage binding; so must the tiled
    /// assignment's partials, `[n, ⌈n/64⌉]` of 8 bytes, which outgrow f16 projections
    /// beyond 32,768 points.
    pub fn max_points(&self) -> usize {
        let l = self.gpu.limits();
        let max = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        let tiled = self.kernels.tiled.is_some();
        let images = if tiled { 2 } else { 1 };
        let per_point = (images * 3 * DIM) as u64 * self.precision().bytes() as u64;
        let fits = |n: usize| {
            let c = Workspace::class_for(n, n)[0];
            let partials = crate::kernels::tiled::assignment::TiledAssignment::partial_bytes(c, c);
            c as u64 * per_point <= max && (!tiled || partials[0] <= max)
        };
        let mut n = (max / per_point) as usize;
        while n > 0 && !fits(n) {
            n -= n / 64 + 1;
        }
        n
    }

    /// Bytes of the largest single GPU buffer a call with `m` and `n` points uses (the
    /// workspace of that size class is allocated if none is pooled).
    pub fn largest_buffer_bytes(&self, m: usize, n: usize) -> Result<u64> {
        self.check_size(m, n)?;
        let ws = self.take_workspace(m, n)?;
        let bytes = ws.largest_buffer();
        self.give_back(ws);
        Ok(bytes)
    }

    /// Bytes of GPU memory the matcher's workspaces hold now.
    pub fn workspace_bytes(&self) -> u64 {
        // A poisoned pool still holds its workspaces: count them.
        let pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        pool.iter().map(|w| w.bytes).sum()
    }

    /// Matches two images' features, blocking the thread until done.
    pub fn match_features(&self, f0: &Features, f1: &Features) -> Result<Matches> {
        self.match_features_with(f0, f1, &self.config)
    }

    /// [`Matcher::match_features`] with other settings for this call: early exit, pruning,
    /// the filter threshold and the number of layers change nothing on the GPU, so no weight
    /// is uploaded again (`similarity_chunk_bytes`, `kernels` and `precision` stay the
    /// matcher's).
    pub fn match_features_with(
        &self,
        f0: &Features,
        f1: &Features,
        config: &MatcherConfig,
    ) -> Result<Matches> {
        check_config(config, self.variant)?;
        pollster::block_on(self.match_host(f0, f1, &mut Run::new(config, Wait::Block)))
    }

    /// Matches one query against many candidates (localisation against retrieved images),
    /// blocking: the query's input projection and positional encodings are computed once and
    /// one workspace serves every candidate. Each result is what [`Matcher::match_features`]
    /// gives for (query, candidate).
    pub fn match_one_to_many(
        &self,
        query: &Features,
        candidates: &[Features],
    ) -> Result<Vec<Matches>> {
        let (dim, pd) = (self.variant.input_dim, self.variant.pos_dims);
        query.validate("query", dim, pd)?;
        for (i, c) in candidates.iter().enumerate() {
            c.validate(&format!("candidate {i}"), dim, pd)?;
        }
        let m = query.len();
        let most = candidates.iter().map(Features::len).max().unwrap_or(0);
        self.check_size(m, most)?;
        if m == 0 || most == 0 {
            return Ok(candidates
                .iter()
                .map(|c| Matches::empty(m, c.len()))
                .collect());
        }
        let mut ws = self.take_workspace(m, most)?;
        self.gpu
            .write(&ws.img[0].kpts, 0, &query.positional_rows(pd));
        self.gpu.write(&ws.img[0].desc, 0, query.descriptors);
        let mut binds = std::mem::take(&mut ws.binds);
        let out = (|| {
            let size1 = [1.0, 1.0];
            let n0 = [m as u32, 0];
            self.encode_inputs(
                &self.config,
                &mut ws,
                &mut binds,
                n0,
                [query.image_size, size1],
                None,
            )?;
            let encoded = self.keep_query(&ws, &mut binds, m as u32)?;
            let mut out = Vec::with_capacity(candidates.len());
            for c in candidates {
                if c.is_empty() {
                    out.push(Matches::empty(m, 0));
                    continue;
                }
                self.gpu.write(&ws.img[1].kpts, 0, &c.positional_rows(pd));
                self.gpu.write(&ws.img[1].desc, 0, c.descriptors);
                let mut run = Run::new(&self.config, Wait::Block);
                run.query = Some(&encoded);
                let n = [m as u32, c.len() as u32];
                let sizes = [query.image_size, c.image_size];
                out.push(pollster::block_on(
                    self.forward(&mut ws, &mut binds, n, sizes, &mut run),
                )?);
            }
            Ok(out)
        })();
        ws.binds = binds;
        self.give_back(ws);
        out
    }

    /// Matches and reports where the time went; with `gpu_timestamps`, also the GPU time per
    /// stage (each submission is then waited for, so the wall time is not representative).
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
        self.match_host(f0, f1, &mut Run::new(&self.config, Wait::Async))
            .await
    }

    /// Matches and records intermediate tensors (slow: reads back every layer).
    /// `log_assignment` also returns the final log-assignment matrix, which must fit one
    /// similarity chunk.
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
    pub fn match_gpu_features(&self, f0: &GpuFeatures, f1: &GpuFeatures) -> Result<Matches> {
        pollster::block_on(self.match_on_gpu(f0, f1, Wait::Block))
    }

    /// [`Matcher::match_gpu_features`] without blocking the thread, as
    /// [`Matcher::match_features_async`].
    pub async fn match_gpu_features_async(
        &self,
        f0: &GpuFeatures<'_>,
        f1: &GpuFeatures<'_>,
    ) -> Result<Matches> {
        self.match_on_gpu(f0, f1, Wait::Async).await
    }

    async fn match_on_gpu(
        &self,
        f0: &GpuFeatures<'_>,
        f1: &GpuFeatures<'_>,
        wait: Wait,
    ) -> Result<Matches> {
        let pd = self.variant.pos_dims as u64;
        let dim = self.variant.input_dim as u64;
        for (name, f) in [("image0", f0), ("image1", f1)] {
            let need = (f.count as u64 * pd * 4, f.count as u64 * dim * 4);
            if f.keypoints.size() < need.0 || f.descriptors.size() < need.1 {
                return Err(Error::InvalidInput(format!(
                    "{name}: {} points need {} keypoint and {} descriptor bytes; buffers hold {} and {}",
                    f.count,
                    need.0,
                    need.1,
                    f.keypoints.size(),
                    f.descriptors.size()
                )));
            }
            let [w, h] = f.image_size;
            if !(w > 0.0 && h > 0.0 && w.is_finite() && h.is_finite()) {
                return Err(Error::InvalidInput(format!("{name}: image size {w} × {h}")));
            }
        }
        let (m, n) = (f0.count, f1.count);
        self.check_size(m, n)?;
        if m == 0 || n == 0 {
            return Ok(Matches::empty(m, n));
        }
        let mut ws = self.take_workspace(m, n)?;
        let mut binds = std::mem::take(&mut ws.binds);
        let mut rec = Recorder::new(&self.gpu, &mut binds, "upload");
        for (f, img) in [f0, f1].iter().zip(&ws.img) {
            rec.copy(f.keypoints, 0, &img.kpts, 0, f.count as u64 * pd * 4);
            rec.copy(f.descriptors, 0, &img.desc, 0, f.count as u64 * dim * 4);
        }
        rec.submit()?;
        let sizes = [f0.image_size, f1.image_size];
        let mut run = Run::new(&self.config, wait);
        let out = self
            .forward(&mut ws, &mut binds, [m as u32, n as u32], sizes, &mut run)
            .await;
        ws.binds = binds;
        self.give_back(ws);
        out
    }

    fn check_size(&self, m: usize, n: usize) -> Result<()> {
        let max = self.max_points();
        if m > max || n > max {
            return Err(Error::TooLarge(format!(
                "{m} × {n} points; this device's storage-binding limit allows at most {max} points per image"
            )));
        }
        if self.gpu.loop_budget()?.is_some() {
            for d in loop_demands(&self.kernels, [m as u32, n as u32]) {
                self.gpu.check_loops(d.kernel, &d.what, d.iterations)?;
            }
        }
        Ok(())
    }

    async fn match_host(
        &self,
        f0: &Features<'_>,
        f1: &Features<'_>,
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        let started = std::time::Instant::now();
        let (dim, pd) = (self.variant.input_dim, self.variant.pos_dims);
        f0.validate("image0", dim, pd)?;
        f1.validate("image1", dim, pd)?;
        let (m, n) = (f0.len(), f1.len());
        self.check_size(m, n)?;
        if m == 0 || n == 0 {
            return Ok(Matches::empty(m, n));
        }
        let mut ws = self.take_workspace(m, n)?;
        for (f, img) in [f0, f1].iter().zip(&ws.img) {
            self.gpu.write(&img.kpts, 0, &f.positional_rows(pd));
            self.gpu.write(&img.desc, 0, f.descriptors);
        }
        let sizes = [f0.image_size, f1.image_size];
        let mut binds = std::mem::take(&mut ws.binds);
        if run.profile {
            binds.profiler = Profiler::new(&self.gpu, 4096);
        }
        let out = self
            .forward(&mut ws, &mut binds, [m as u32, n as u32], sizes, run)
            .await;
        if let Some(p) = binds.profiler.take() {
            run.stats.gpu_ms = p.totals_ms();
        }
        run.stats.largest_buffer_bytes = ws.largest_buffer();
        ws.binds = binds;
        self.give_back(ws);
        run.stats.wall = started.elapsed();
        out
    }

    fn take_workspace(&self, m: usize, n: usize) -> Result<Workspace> {
        let class = Workspace::class_for(m, n);
        let mut pool = self.pool.lock().expect("workspace pool poisoned");
        if let Some(i) = pool.iter().position(|w| w.cap == class) {
            return Ok(pool.swap_remove(i));
        }
        drop(pool);
        Workspace::new(
            &self.gpu,
            class,
            self.variant.input_dim,
            self.variant.pos_dims,
            self.config.similarity_chunk_bytes,
            self.kernels.tiled.as_ref().map(|t| t.precision),
        )
    }

    fn give_back(&self, ws: Workspace) {
        let mut pool = self.pool.lock().expect("workspace pool poisoned");
        if pool.len() >= POOL {
            pool.remove(0);
        }
        pool.push(ws);
    }

    /// Fig. 3: layers of self- and cross-attention; after each, the confidence classifier
    /// decides whether to stop, and confidently unmatchable points are pruned.
    ///
    /// With the tiled kernels the host records and submits layer ℓ + 1 before layer ℓ's
    /// counts come back, so the GPU never waits for the host: the pruning counts the live
    /// points on the GPU and the kernels take their sizes from there. Layer ℓ + 1 starts by
    /// moving the states into the other buffers (pruned or not), so an exit after ℓ only
    /// discards it: the assignment reads layer ℓ's buffers, which it never wrote.
    async fn forward(
        &self,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        counts: [u32; 2],
        sizes: [[f32; 2]; 2],
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        let wait = &run.wait;
        let mut trace = run.trace.as_deref_mut();
        let cfg = &run.config;
        let stats = &mut run.stats;
        let speculate = self.kernels.tiled.is_some() && trace.is_none();
        let total = counts[0] + counts[1];
        let mut at = Depth {
            layer: 0,
            n: counts,
            slot: 0,
            compactions: [0; 2],
        };
        let mut stop = cfg.n_layers;
        let mut emptied = false;

        self.encode_inputs(cfg, ws, binds, counts, sizes, run.query)?;
        if let Some(t) = trace.as_deref_mut() {
            self.trace_inputs(ws, counts, t)?;
        }
        let plan = &Plan {
            cfg,
            counts: cfg.early_exit() || cfg.pruning() || trace.is_some(),
        };
        let mut current = self.record_layer(plan, ws, binds, &mut at.slot, 0, counts, None)?;
        stats.layer_work.push(binds.last_submission());
        loop {
            let (layer, n) = (at.layer, at.n);
            stats.points.push(n);
            if let Some(t) = trace.as_deref_mut() {
                t.layers.push(self.trace_layer(ws, n, current.decides)?);
            }
            let next = layer + 1;
            // What starts the next layer after one that may stop or prune: pruning where the
            // rules say so and, when recorded ahead of the counts, a move of the other image.
            let moves = current.decides.then(|| Moves {
                prev: n,
                prune: [0, 1].map(|i| should_prune(cfg, layer, n[i])),
                carry: speculate,
            });
            let ahead = if speculate && moves.is_some() && next < cfg.n_layers {
                let l = self.record_layer(plan, ws, binds, &mut at.slot, next, n, moves);
                stats.layer_work.push(binds.last_submission());
                stats.speculative_layers += 1;
                Some(l?)
            } else {
                None
            };
            let kept = match moves {
                None => n,
                Some(m) => {
                    let waited = std::time::Instant::now();
                    let rb = &ws.counts_rb[layer % 2];
                    let c: Vec<ImageCounts> =
                        read(&self.gpu, rb, Some(current.index.clone()), wait).await?;
                    stats.readback_wait += waited.elapsed();
                    match after_counts(cfg, layer, total, &c, m, &mut at) {
                        Some(kept) => kept,
                        None => {
                            stop = layer + 1;
                            if ahead.is_some() {
                                self.discard_ahead(ws, &mut at.slot);
                                stats.discarded_layers += 1;
                            }
                            break;
                        }
                    }
                }
            };
            if next == cfg.n_layers {
                break;
            }
            let recorded = ahead.is_some();
            let moves = moves.map(|m| Moves {
                carry: recorded,
                ..m
            });
            if kept.contains(&0) {
                // Everything of one image was pruned: the official code stops here, after
                // the pruning (its counters count).
                if !recorded {
                    self.record_moves_only(ws, binds, &mut at.slot, moves)?;
                }
                stop = next + 1;
                emptied = true;
                break;
            }
            current = match ahead {
                Some(l) => l,
                None => {
                    let l = self.record_layer(plan, ws, binds, &mut at.slot, next, kept, moves)?;
                    stats.layer_work.push(binds.last_submission());
                    l
                }
            };
            at.layer = next;
            at.n = kept;
        }
        let live = (!emptied).then_some(at.n);
        let out = self
            .finish(cfg, ws, binds, counts, stop, live, &at, wait)
            .await?;
        match live {
            Some(n) => self.trace_scores(ws, binds, n, trace, out),
            None => Ok(out),
        }
    }

    /// Records and submits layer `layer` over at most `n` points per image (exactly `n` for
    /// the layered kernels): first `moves`, from the layer before, then both attention units
    /// and, where the layer may stop or prune, the confidence counts.
    #[allow(clippy::too_many_arguments)]
    fn record_layer(
        &self,
        plan: &Plan,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        slot: &mut u32,
        layer: usize,
        n: [u32; 2],
        moves: Option<Moves>,
    ) -> Result<Recorded> {
        let mut rec = Recorder::new(&self.gpu, binds, "layer");
        self.record_moves(&mut rec, ws, slot, moves);
        let l = &self.layers[layer];
        let p = Points {
            n,
            live: ws.tiled.as_ref().map(|t| t.live.slot(*slot, n)),
        };
        l.self_attention.record(&self.kernels, &mut rec, ws, p);
        l.cross_attention.record(&self.kernels, &mut rec, ws, p);
        let decide = l
            .confidence
            .as_ref()
            // The last layer run never exits or prunes (official `check_if_stop`).
            .filter(|_| layer + 1 < plan.cfg.n_layers && plan.counts);
        if let Some(conf) = decide {
            self.record_counts(plan.cfg, conf, &mut rec, ws, layer, p);
        }
        Ok(Recorded {
            index: rec.submit()?,
            decides: decide.is_some(),
        })
    }

    /// The pruning of an image emptied by it, without a layer after it.
    fn record_moves_only(
        &self,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        slot: &mut u32,
        moves: Option<Moves>,
    ) -> Result<()> {
        let mut rec = Recorder::new(&self.gpu, binds, "layer");
        self.record_moves(&mut rec, ws, slot, moves);
        rec.submit().map(drop)
    }

    /// The start of a layer: each image's points pruned or (ahead of the counts) moved into
    /// its other buffers, and for the tiled kernels the live counts of the new layer; the
    /// layer's counters start from zero.
    fn record_moves(
        &self,
        rec: &mut Recorder,
        ws: &mut Workspace,
        slot: &mut u32,
        moves: Option<Moves>,
    ) {
        let k = &self.kernels;
        let Some(m) = moves else {
            // Cleared before the layer's first dispatch, so that the layer stays one pass.
            rec.clear(&ws.scratch.counts);
            return;
        };
        if ws.tiled.is_none() {
            rec.clear(&ws.scratch.counts);
        }
        for i in 0..2 {
            if m.prune[i] {
                record_prune(k, rec, &ws.img[i], m.prev[i]);
            } else if m.carry {
                record_carry(k, rec, &ws.img[i], m.prev[i]);
            } else {
                continue;
            }
            ws.img[i].cur = 1 - ws.img[i].cur;
        }
        if let Some(t) = &ws.tiled {
            let from = *slot;
            *slot = 1 - from;
            let how = m
                .prune
                .map(|p| if p { Source::Counted } else { Source::Keep });
            // The confidence kernel's (unconfident, kept) pairs: kept is word 2·i + 1; all
            // four words are zeroed for the new layer.
            let counter = Counter {
                buffer: &ws.scratch.counts,
                stride: 2,
                offset: 1,
                clear: 4,
            };
            t.live.update(rec, from, *slot, how, Some(&counter));
        }
    }

    /// Back to the buffers and counts of the layer before a discarded speculative layer
    /// (which moved both images).
    fn discard_ahead(&self, ws: &mut Workspace, slot: &mut u32) {
        for img in &mut ws.img {
            img.cur = 1 - img.cur;
        }
        *slot = 1 - *slot;
    }

    /// Confidence and matchability of the live points, and the (unconfident, kept) counts of
    /// both images copied for the host to read.
    fn record_counts(
        &self,
        cfg: &MatcherConfig,
        conf: &TokenConfidence,
        rec: &mut Recorder,
        ws: &Workspace,
        layer: usize,
        p: Points,
    ) {
        for i in 0..2 {
            let t = Thresholds {
                n: p.n[i],
                use_confidence: cfg.early_exit() as u32,
                lambda: confidence_threshold(layer, cfg.n_layers),
                keep_above: keep_threshold(cfg),
                image: 0,
                slot: 0,
                _pad: [0; 2],
            };
            conf.record(&self.kernels, rec, ws, i, p, t);
        }
        let bytes = std::mem::size_of::<LayerCounts>() as u64;
        let staging = ws.counts_rb[layer % 2].staging();
        rec.copy(&ws.scratch.counts, 0, staging, 0, bytes);
    }

    /// Input projection, positional encodings, index maps and counters; image 0's states and
    /// encodings copied from `query` when it is given.
    fn encode_inputs(
        &self,
        cfg: &MatcherConfig,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        n: [u32; 2],
        sizes: [[f32; 2]; 2],
        query: Option<&EncodedQuery>,
    ) -> Result<()> {
        let k = &self.kernels;
        let prune_start = if cfg.pruning() {
            1
        } else {
            cfg.n_layers as u32
        };
        let mut rec = Recorder::new(&self.gpu, binds, "encode");
        rec.stage("encode");
        for (i, img) in ws.img.iter().enumerate() {
            let (x, enc, ind) = img.live();
            k.compact.init(&mut rec, n[i], ind, &img.prune, prune_start);
            if let (0, Some(q)) = (i, query) {
                rec.copy(&q.x, 0, x, 0, q.x.size());
                rec.copy(&q.enc, 0, enc, 0, q.enc.size());
                continue;
            }
            match &self.input_proj {
                Some(p) => {
                    let d = self.variant.input_dim as u32;
                    p.record(
                        &k.linear,
                        &mut rec,
                        MatView::full(&img.desc, d),
                        MatView::full(x, DIM as u32),
                        n[i],
                        false,
                    )
                }
                None => rec.copy(&img.desc, 0, x, 0, n[i] as u64 * DIM as u64 * 4),
            }
            k.rotary.encode(
                &mut rec,
                &img.kpts,
                &self.posenc,
                enc,
                n[i],
                self.variant.pos_dims as u32,
                sizes[i],
            );
        }
        if let Some(t) = &ws.tiled {
            // The tiled kernels take the live points from slot 0 until the first pruning.
            t.live.update(&mut rec, 0, 0, n.map(Source::Host), None);
        }
        rec.submit()?;
        Ok(())
    }

    /// The query's states and encodings, from image 0's buffers after `encode_inputs`.
    fn keep_query(
        &self,
        ws: &Workspace,
        binds: &mut RecorderState,
        m: u32,
    ) -> Result<EncodedQuery> {
        let (x, enc, _) = ws.img[0].live();
        let q = EncodedQuery {
            x: self.gpu.storage("query.x", m as u64 * DIM as u64 * 4)?,
            enc: self.gpu.storage("query.enc", m as u64 * 64 * 4)?,
        };
        let mut rec = Recorder::new(&self.gpu, binds, "query");
        rec.copy(x, 0, &q.x, 0, q.x.size());
        rec.copy(enc, 0, &q.enc, 0, q.enc.size());
        rec.submit()?;
        Ok(q)
    }

    /// Assignment at the exit layer, match filter, and the one readback of the results.
    #[allow(clippy::too_many_arguments)]
    async fn finish(
        &self,
        cfg: &MatcherConfig,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        counts: [u32; 2],
        stop: usize,
        live: Option<[u32; 2]>,
        at: &Depth,
        wait: &Wait,
    ) -> Result<Matches> {
        let k = &self.kernels;
        let mut rec = Recorder::new(&self.gpu, binds, "assignment");
        rec.stage("assignment");
        for (i, img) in ws.img.iter().enumerate() {
            k.filter
                .init(&mut rec, counts[i], &img.matches, &img.scores);
        }
        if let Some(n) = live {
            let head = &self.layers[stop - 1].assignment;
            let p = Points {
                n,
                live: ws.tiled.as_ref().map(|t| t.live.slot(at.slot, n)),
            };
            head.record(k, &mut rec, ws, p, None);
            AssignmentHead::filter(k, &mut rec, ws, n, cfg.filter_threshold);
        }
        let (m, n) = (counts[0] as u64, counts[1] as u64);
        let staging = ws.out_rb.staging();
        let mut off = 0;
        for (img, len) in ws.img.iter().zip([m, n]) {
            for b in [&img.matches, &img.scores, &img.prune] {
                rec.copy(b, 0, staging, off, len * 4);
                off += len * 4;
            }
        }
        let index = rec.submit()?;
        let mut raw: Vec<u32> = read(&self.gpu, &ws.out_rb, Some(index), wait).await?;
        if cfg.pruning() {
            // A point takes part in one layer more with each pruning it survives; a discarded
            // speculative layer's compaction counted one that never happened.
            let (m, n) = (m as usize, n as usize);
            for (range, done) in [
                (2 * m..3 * m, at.compactions[0]),
                (3 * m + 2 * n..3 * m + 3 * n, at.compactions[1]),
            ] {
                for v in &mut raw[range] {
                    *v = (*v).min(1 + done);
                }
            }
        }
        let (m, n) = (m as usize, n as usize);
        let seg = |start: usize, len: usize| &raw[start..start + len];
        let as_i32 = |s: &[u32]| s.iter().map(|&v| v as i32).collect::<Vec<_>>();
        let as_f32 = |s: &[u32]| s.iter().map(|&v| f32::from_bits(v)).collect::<Vec<_>>();
        let mut out = Matches {
            matches: Vec::new(),
            scores: Vec::new(),
            matches0: as_i32(seg(0, m)),
            scores0: as_f32(seg(m, m)),
            prune0: seg(2 * m, m).to_vec(),
            matches1: as_i32(seg(3 * m, n)),
            scores1: as_f32(seg(3 * m + n, n)),
            prune1: seg(3 * m + 2 * n, n).to_vec(),
            stop_layer: stop,
        };
        out.collect_pairs();
        Ok(out)
    }

    fn trace_inputs(&self, ws: &Workspace, n: [u32; 2], t: &mut Trace) -> Result<()> {
        for i in 0..2 {
            let (x, enc, _) = ws.img[i].live();
            t.input[i] = self.gpu.read(x, 0, n[i] as usize * DIM)?;
            t.encoding[i] = self.gpu.read(enc, 0, n[i] as usize * 64)?;
        }
        Ok(())
    }

    fn trace_layer(&self, ws: &Workspace, n: [u32; 2], with_conf: bool) -> Result<LayerTrace> {
        let mut t = LayerTrace::default();
        for i in 0..2 {
            let img = &ws.img[i];
            let (x, _, ind) = img.live();
            let len = n[i] as usize;
            t.states[i] = self.gpu.read(x, 0, len * DIM)?;
            t.index[i] = self.gpu.read(ind, 0, len)?;
            if with_conf {
                t.confidence[i] = self.gpu.read(&img.conf, 0, len)?;
                t.matchability[i] = self.gpu.read(&img.matchability, 0, len)?;
            }
        }
        Ok(t)
    }

    /// Re-runs the exit layer's head writing the full log-assignment, when traced.
    fn trace_scores(
        &self,
        ws: &mut Workspace,
        binds: &mut RecorderState,
        n: [u32; 2],
        trace: Option<&mut Trace>,
        m: Matches,
    ) -> Result<Matches> {
        let Some(slot) = trace.and_then(|t| t.log_assignment.as_mut()) else {
            return Ok(m);
        };
        if self.kernels.tiled.is_some() {
            return Err(Error::InvalidInput(
                "the tiled (gpu) kernels never form the log-assignment: trace it with the cpu kernels"
                    .into(),
            ));
        }
        let (rows, cols) = (n[0] as u64 + 1, n[1] as u64 + 1);
        if ws.chunk_rows(1, n[1]) < n[0] {
            return Err(Error::TooLarge(format!(
                "the full log-assignment of {} × {} points does not fit one similarity chunk ({} bytes)",
                n[0], n[1], ws.scratch.sim_bytes
            )));
        }
        let out = self.gpu.storage("log_assignment", rows * cols * 4)?;
        let mut rec = Recorder::new(&self.gpu, binds, "log_assignment");
        self.layers[m.stop_layer - 1].assignment.record(
            &self.kernels,
            &mut rec,
            ws,
            Points { n, live: None },
            Some(&out),
        );
        rec.submit()?;
        *slot = self.gpu.read(&out, 0, (rows * cols) as usize)?;
        Ok(m)
    }
}

/// Eq. 10 and 13 on a layer's counts: `None` to stop after `layer`, else the points each image
/// keeps for the next layer (the pruned ones counted in `at`).
fn after_counts(
    cfg: &MatcherConfig,
    layer: usize,
    total: u32,
    c: &[ImageCounts],
    moves: Moves,
    at: &mut Depth,
) -> Option<[u32; 2]> {
    let unconfident = c[0].unconfident + c[1].unconfident;
    if should_exit(cfg, layer, unconfident, total) {
        return None;
    }
    let mut kept = moves.prev;
    for i in 0..2 {
        if moves.prune[i] {
            kept[i] = c[i].kept;
            at.compactions[i] += 1;
        }
    }
    Some(kept)
}

/// The readback of the copy submitted in `index`.
async fn read<T: bytemuck::Pod>(
    gpu: &GpuContext,
    rb: &Readback,
    index: Option<wgpu::SubmissionIndex>,
    wait: &Wait,
) -> Result<Vec<T>> {
    match wait {
        Wait::Block => rb.wait_for(gpu, index),
        Wait::Async => rb.wait_async_for(gpu, index).await,
    }
}

fn check_config(config: &MatcherConfig, v: Variant) -> Result<()> {
    if config.n_layers == 0 || config.n_layers > v.n_layers {
        return Err(Error::InvalidInput(format!(
            "n_layers = {} but the weights have {} layers",
            config.n_layers, v.n_layers
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(unconfident: [u32; 2], kept: [u32; 2]) -> Vec<ImageCounts> {
        (0..2)
            .map(|i| ImageCounts {
                unconfident: unconfident[i],
                kept: kept[i],
            })
            .collect()
    }

    #[test]
    fn counts_decide_exit_and_kept_points() {
        let cfg = MatcherConfig::default();
        let mut at = Depth {
            layer: 0,
            n: [100, 80],
            slot: 0,
            compactions: [0; 2],
        };
        let moves = Moves {
            prev: [100, 80],
            prune: [true, false],
            carry: true,
        };
        // 9 of 200 unconfident: 95.5 % confident, stop (pruned points count as confident).
        assert_eq!(
            after_counts(&cfg, 0, 200, &counts([5, 4], [60, 70]), moves, &mut at),
            None
        );
        assert_eq!(at.compactions, [0, 0], "no pruning after an exit");
        // Go on: image 0 pruned to its kept points, image 1 not pruned keeps all 80.
        assert_eq!(
            after_counts(&cfg, 0, 200, &counts([40, 40], [60, 70]), moves, &mut at),
            Some([60, 80])
        );
        assert_eq!(at.compactions, [1, 0]);
    }
}
