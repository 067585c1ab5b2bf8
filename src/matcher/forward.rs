//! The paper's Fig. 3 on the host: layers of self- and cross-attention; after each, the
//! confidence classifier decides whether to stop, and confidently unmatchable points are
//! pruned. What a layer does is the engine's (`super::engine`); when is decided here.

// Per-image loops index several per-image arrays at once (counts, buffers, flags).
#![allow(clippy::needless_range_loop)]

use crate::error::Result;
use crate::gpu::{GpuContext, Readback, Recorder};
use crate::matcher::buffers::Buffers;
use crate::matcher::config::MatcherConfig;
use crate::matcher::decisions::{confidence_threshold, keep_threshold, should_exit, should_prune};
use crate::matcher::engine::{Engine, Head, Recount};
use crate::matcher::gpu_matches::GpuMatches;
use crate::matcher::kernels::compact::Points;
use crate::matcher::kernels::confidence::{ConfidenceBuffers, ImageCounts, Thresholds};
use crate::matcher::kernels::pairs::{Pair, Pairs};
use crate::matcher::matches::{LayerTrace, Matches, Trace};
use crate::matcher::model::Model;
use crate::matcher::run::{EncodedQuery, Run, Wait};
use crate::matcher::units::EncodedImage;
use crate::matcher::workspace::Workspace;
use crate::weights::DIM;

/// What every layer of one call records.
struct Plan<'c> {
    cfg: &'c MatcherConfig,
    /// Whether layers that may stop or prune count their confident and kept points.
    counts: bool,
}

/// Where the host is in the layers: the layer whose counts come next, its points, and the
/// prunings done per image.
struct Cursor {
    layer: usize,
    n: [u32; 2],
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

/// The caller's match list, and where the submission that writes it goes.
type ToGpu<'o, 'w> = (
    Option<&'o GpuMatches>,
    &'w mut Option<wgpu::SubmissionIndex>,
);

/// Where the layers ended.
struct Exit<'a> {
    /// Layers run (the stop layer of the results).
    stop: usize,
    /// The live points after the last layer, or `None` when pruning emptied an image.
    live: Option<[u32; 2]>,
    cursor: &'a Cursor,
}

impl<E: Engine> Model<E> {
    /// Fig. 3 over `counts` points per image already in the workspace.
    ///
    /// With an engine that records ahead, the host records and submits layer ℓ + 1 before
    /// layer ℓ's counts come back, so the GPU never waits for the host: the pruning counts
    /// the live points on the GPU and the kernels take their sizes from there. Layer ℓ + 1
    /// starts by moving the states into the other buffers (pruned or not), so an exit after
    /// ℓ only discards it: the assignment reads layer ℓ's buffers, which it never wrote.
    pub(crate) async fn forward(
        &self,
        ws: &mut Workspace<E::Scratch>,
        counts: [u32; 2],
        sizes: [[f32; 2]; 2],
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        let wait = &run.wait;
        let out = (run.out, &mut run.written);
        let mut trace = run.trace.as_deref_mut();
        let cfg = &run.config;
        let stats = &mut run.stats;
        let speculate = self.engine.records_ahead() && trace.is_none();
        let total = counts[0] + counts[1];
        let mut at = Cursor {
            layer: 0,
            n: counts,
            compactions: [0; 2],
        };
        let mut stop = cfg.n_layers;
        let mut emptied = false;

        self.encode_inputs(cfg, ws, counts, sizes, run.query)?;
        if let Some(t) = trace.as_deref_mut() {
            self.trace_inputs(&ws.bufs, counts, t)?;
        }
        let plan = &Plan {
            cfg,
            counts: cfg.early_exit() || cfg.pruning() || trace.is_some(),
        };
        let mut current = self.record_layer(plan, ws, 0, counts, None)?;
        stats.layer_work.push(ws.binds.last_submission());
        loop {
            let (layer, n) = (at.layer, at.n);
            stats.points.push(n);
            if let Some(t) = trace.as_deref_mut() {
                t.layers
                    .push(self.trace_layer(&ws.bufs, n, current.decides)?);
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
                let l = self.record_layer(plan, ws, next, n, moves);
                stats.layer_work.push(ws.binds.last_submission());
                stats.speculative_layers += 1;
                Some(l?)
            } else {
                None
            };
            let kept = match moves {
                None => n,
                Some(m) => {
                    let waited = crate::gpu::Instant::now();
                    let rb = &ws.counts_rb[layer % 2];
                    let c: Vec<ImageCounts> =
                        read(&self.gpu, rb, Some(current.index.clone()), wait).await?;
                    stats.readback_wait += waited.elapsed();
                    match after_counts(cfg, layer, total, &c, m, &mut at) {
                        Some(kept) => kept,
                        None => {
                            stop = layer + 1;
                            if ahead.is_some() {
                                self.discard_ahead(&mut ws.bufs);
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
                    self.record_moves_only(ws, moves)?;
                }
                stop = next + 1;
                emptied = true;
                break;
            }
            current = match ahead {
                Some(l) => l,
                None => {
                    let l = self.record_layer(plan, ws, next, kept, moves)?;
                    stats.layer_work.push(ws.binds.last_submission());
                    l
                }
            };
            at.layer = next;
            at.n = kept;
        }
        let exit = Exit {
            stop,
            live: (!emptied).then_some(at.n),
            cursor: &at,
        };
        let m = self.finish(cfg, ws, counts, (&exit, out), wait).await?;
        match exit.live {
            Some(n) => self.trace_scores(ws, n, trace, m),
            None => Ok(m),
        }
    }

    /// Records and submits layer `layer` over at most `n` points per image (exactly `n` for
    /// an engine that does not record ahead): first `moves`, from the layer before, then the
    /// engine's attention units and, where the layer may stop or prune, the confidence counts.
    fn record_layer(
        &self,
        plan: &Plan,
        ws: &mut Workspace<E::Scratch>,
        layer: usize,
        n: [u32; 2],
        moves: Option<Moves>,
    ) -> Result<Recorded> {
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "layer");
        let b = &mut ws.bufs;
        self.record_moves(&mut rec, b, moves);
        let alone = Pairs::alone(&b.tables.alone, n);
        self.engine
            .record_layer(&mut rec, layer, (&b.img, &b.scratch), n, &alone);
        let decide = self.heads[layer]
            .confidence
            .as_ref()
            // The last layer run never exits or prunes (official `check_if_stop`).
            .filter(|_| layer + 1 < plan.cfg.n_layers && plan.counts);
        if let Some(weights) = decide {
            let alone = Pairs::alone(&b.tables.alone, n);
            self.record_counts(&mut rec, b, (plan.cfg, weights), layer, (n, &alone));
            let bytes = Workspace::<E::Scratch>::counts_bytes(1);
            rec.copy(&b.counts, 0, ws.counts_rb[layer % 2].staging(), 0, bytes);
        }
        Ok(Recorded {
            index: rec.submit()?,
            decides: decide.is_some(),
        })
    }

    /// The pruning of an image emptied by it, without a layer after it.
    fn record_moves_only(
        &self,
        ws: &mut Workspace<E::Scratch>,
        moves: Option<Moves>,
    ) -> Result<()> {
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "layer");
        self.record_moves(&mut rec, &mut ws.bufs, moves);
        rec.submit().map(drop)
    }

    /// The start of a layer: the engine told of the new points, and each image's points
    /// pruned or (ahead of the counts) moved into its other buffers; the layer's counters
    /// start from zero.
    fn record_moves(&self, rec: &mut Recorder, b: &mut Buffers<E::Scratch>, moves: Option<Moves>) {
        let Some(m) = moves else {
            // Cleared before the layer's first dispatch, so that the layer stays one pass.
            rec.clear(&b.counts);
            return;
        };
        let how = Recount::Moved {
            prune: m.prune,
            counts: &b.counts,
        };
        self.engine.recount(rec, &mut b.scratch, how);
        for i in 0..2 {
            if m.prune[i] || m.carry {
                self.shared
                    .record_move(rec, &mut b.img[i], m.prev[i], m.prune[i]);
            }
        }
    }

    /// Back to the buffers and counts of the layer before a discarded speculative layer
    /// (which moved both images).
    fn discard_ahead(&self, b: &mut Buffers<E::Scratch>) {
        for img in &mut b.img {
            img.flip();
        }
        self.engine.undo_recount(&mut b.scratch);
    }

    /// Confidence and matchability of the live points (`n` rows per side), and the
    /// (unconfident, kept) counts of both images of each pair of `pairs`.
    pub(crate) fn record_counts(
        &self,
        rec: &mut Recorder,
        b: &Buffers<E::Scratch>,
        (cfg, weights): (&MatcherConfig, &wgpu::Buffer),
        layer: usize,
        (n, pairs): ([u32; 2], &Pairs),
    ) {
        for i in 0..2 {
            let t = Thresholds {
                n: n[i],
                use_confidence: cfg.early_exit() as u32,
                lambda: confidence_threshold(layer, cfg.n_layers),
                keep_above: keep_threshold(cfg),
                image: i as u32,
                slot: 0,
                _pad: [0; 2],
            };
            let img = &b.img[i];
            rec.stage("confidence");
            let bufs = ConfidenceBuffers {
                x: img.live().0,
                weights,
                out: (&img.conf, &img.matchability, &img.keep),
                counts: &b.counts,
            };
            self.engine
                .record_confidence(rec, &b.scratch, (&t, &bufs), n, pairs);
        }
    }

    /// Input projection, positional encodings, index maps and counters; image 0's states and
    /// encodings copied from `query` when it is given.
    pub(crate) fn encode_inputs(
        &self,
        cfg: &MatcherConfig,
        ws: &mut Workspace<E::Scratch>,
        n: [u32; 2],
        sizes: [[f32; 2]; 2],
        query: Option<&EncodedQuery>,
    ) -> Result<()> {
        let prune_start = if cfg.pruning() {
            1
        } else {
            cfg.n_layers as u32
        };
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "encode");
        let b = &mut ws.bufs;
        rec.stage("encode");
        for (i, img) in b.img.iter().enumerate() {
            let (x, enc, ind) = img.live();
            let compact = &self.shared.compact;
            compact.init(&mut rec, Points::alone(n[i]), ind, &img.prune, prune_start);
            if let (0, Some(q)) = (i, query) {
                rec.copy(&q.x, 0, x, 0, q.x.size());
                rec.copy(&q.enc, 0, enc, 0, q.enc.size());
                continue;
            }
            let image = EncodedImage {
                first: 0,
                n: n[i],
                size: sizes[i],
            };
            self.inputs
                .record(&self.shared, &mut rec, (img, n[i]), &[image]);
        }
        self.engine
            .recount(&mut rec, &mut b.scratch, Recount::Inputs(n));
        rec.submit()?;
        Ok(())
    }

    /// Assignment at the exit layer, match filter, and the one readback of the results; or,
    /// with `out`, the match list written there and nothing read back (the result then
    /// holds the stop layer only, and the submission goes to `written`).
    async fn finish(
        &self,
        cfg: &MatcherConfig,
        ws: &mut Workspace<E::Scratch>,
        counts: [u32; 2],
        (exit, (out, written)): (&Exit<'_>, ToGpu<'_, '_>),
        wait: &Wait,
    ) -> Result<Matches> {
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "assignment");
        let b = &ws.bufs;
        rec.stage("assignment");
        for (i, img) in b.img.iter().enumerate() {
            self.shared
                .filter
                .init(&mut rec, counts[i], &img.matches, &img.scores);
        }
        if let Some(n) = exit.live {
            self.gpu.write(&b.tables.head, 0, &[Pair::sized(n)]);
            let pair = Pairs::sized(&b.tables.head, 1, n);
            self.record_head(&mut rec, b, exit.stop - 1, (n, pair), None);
            self.shared
                .record_filter(&mut rec, &b.img, &pair, cfg.filter_threshold);
        }
        if let Some(out) = out {
            let outputs = (&b.img[0].matches, &b.img[0].scores);
            self.shared
                .match_list
                .record(&mut rec, counts[0], outputs, &out.list());
            *written = Some(rec.submit()?);
            return Ok(Matches {
                stop_layer: exit.stop,
                ..Matches::empty(0, 0)
            });
        }
        let (m, n) = (counts[0] as u64, counts[1] as u64);
        let staging = ws.out_rb.staging();
        let mut off = 0;
        for (img, len) in b.img.iter().zip([m, n]) {
            for buf in [&img.matches, &img.scores, &img.prune] {
                rec.copy(buf, 0, staging, off, len * 4);
                off += len * 4;
            }
        }
        let index = rec.submit()?;
        let raw: Vec<u32> = read(&self.gpu, &ws.out_rb, Some(index), wait).await?;
        Ok(results(cfg, raw, [m as usize, n as usize], exit))
    }

    /// `layer`'s assignment head over `n` live rows per side, for the pairs of `pairs`: the
    /// matchability, then the engine's similarity statistics (and the full log-assignment
    /// into `log_assignment`).
    pub(crate) fn record_head<'a>(
        &self,
        rec: &mut Recorder,
        b: &'a Buffers<E::Scratch>,
        layer: usize,
        (n, pairs): ([u32; 2], Pairs<'a>),
        log_assignment: Option<&'a wgpu::Buffer>,
    ) {
        self.heads[layer].record_matchability(&self.shared, rec, &b.img, n);
        let head = Head {
            layer,
            img: &b.img,
            scratch: &b.scratch,
            n,
            pairs,
            log_assignment,
        };
        self.engine.record_head(rec, head);
    }

    fn trace_inputs(&self, b: &Buffers<E::Scratch>, n: [u32; 2], t: &mut Trace) -> Result<()> {
        for i in 0..2 {
            let (x, enc, _) = b.img[i].live();
            t.input[i] = self.gpu.read(x, 0, n[i] as usize * DIM)?;
            t.encoding[i] = self.gpu.read(enc, 0, n[i] as usize * 64)?;
        }
        Ok(())
    }

    fn trace_layer(
        &self,
        b: &Buffers<E::Scratch>,
        n: [u32; 2],
        with_conf: bool,
    ) -> Result<LayerTrace> {
        let mut t = LayerTrace::default();
        for i in 0..2 {
            let img = &b.img[i];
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
        ws: &mut Workspace<E::Scratch>,
        n: [u32; 2],
        trace: Option<&mut Trace>,
        m: Matches,
    ) -> Result<Matches> {
        let Some(slot) = trace.and_then(|t| t.log_assignment.as_mut()) else {
            return Ok(m);
        };
        self.engine.check_log_assignment(&ws.bufs.scratch, n)?;
        let (rows, cols) = (n[0] as u64 + 1, n[1] as u64 + 1);
        let out = self.gpu.storage("log_assignment", rows * cols * 4)?;
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "log_assignment");
        let pair = Pairs::sized(&ws.bufs.tables.head, 1, n);
        self.record_head(&mut rec, &ws.bufs, m.stop_layer - 1, (n, pair), Some(&out));
        rec.submit()?;
        *slot = self.gpu.read(&out, 0, (rows * cols) as usize)?;
        Ok(m)
    }
}

/// The matches from the raw readback: per image, matches, scores and prune counters over
/// the original points.
fn results(cfg: &MatcherConfig, mut raw: Vec<u32>, [m, n]: [usize; 2], exit: &Exit) -> Matches {
    if cfg.pruning() {
        // A point takes part in one layer more with each pruning it survives; a discarded
        // speculative layer's compaction counted one that never happened.
        let done = exit.cursor.compactions;
        for (range, done) in [
            (2 * m..3 * m, done[0]),
            (3 * m + 2 * n..3 * m + 3 * n, done[1]),
        ] {
            for v in &mut raw[range] {
                *v = (*v).min(1 + done);
            }
        }
    }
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
        stop_layer: exit.stop,
    };
    out.collect_pairs();
    out
}

/// Eq. 10 and 13 on a layer's counts: `None` to stop after `layer`, else the points each image
/// keeps for the next layer (the pruned ones counted in `at`).
fn after_counts(
    cfg: &MatcherConfig,
    layer: usize,
    total: u32,
    c: &[ImageCounts],
    moves: Moves,
    at: &mut Cursor,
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
        let mut at = Cursor {
            layer: 0,
            n: [100, 80],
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
