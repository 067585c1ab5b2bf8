//! Fig. 3 over a batch on the GPU: the inputs at each pair's rows, the layers with one
//! counts readback each for the whole batch, each pair's step by the official rules
//! (`super::super::layout`), the heads of the pairs that stop, the compaction between
//! layers, and every pair's results from one readback at the end.

use crate::error::Result;
use crate::gpu::{GpuContext, Readback, Recorder};
use crate::matcher::buffers::{Buffers, ImageBuffers};
use crate::matcher::config::MatcherConfig;
use crate::matcher::engine::{Engine, Recount};
use crate::matcher::kernels::compact::Points;
use crate::matcher::kernels::confidence::ImageCounts;
use crate::matcher::kernels::pairs::Pairs;
use crate::matcher::layout::{step, Layout, Step, Transition};
use crate::matcher::matches::Matches;
use crate::matcher::model::Model;
use crate::matcher::run::Wait;
use crate::matcher::units::EncodedImage;
use crate::matcher::workspace::Workspace;

use super::{BatchInput, BatchStats, PairSize};

impl<E: Engine> Model<E> {
    /// Each pair's keypoints and descriptors at its rows.
    pub(super) fn upload_batch(
        &self,
        ws: &mut Workspace<E::Scratch>,
        src: &BatchInput<'_>,
        ids: &[usize],
        layout: &Layout,
    ) -> Result<()> {
        let (pd, dim) = (self.variant.pos_dims as u64, self.variant.input_dim as u64);
        let img = &ws.bufs.img;
        match src {
            BatchInput::Host(pairs) => {
                for (e, &id) in layout.entries.iter().zip(ids) {
                    let (a, b) = &pairs[id];
                    for (i, f) in [a, b].into_iter().enumerate() {
                        let row = e.start[i] as u64;
                        let rows = f.positional_rows(pd as usize);
                        self.gpu.write(&img[i].kpts, row * pd * 4, &rows);
                        self.gpu.write(&img[i].desc, row * dim * 4, f.descriptors);
                    }
                }
                Ok(())
            }
            BatchInput::Gpu(pairs) => {
                let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "upload");
                for (e, &id) in layout.entries.iter().zip(ids) {
                    let (a, b) = &pairs[id];
                    for (i, f) in [a, b].into_iter().enumerate() {
                        let (row, n) = (e.start[i] as u64, f.count as u64);
                        let img = &ws.bufs.img[i];
                        rec.copy(&f.keypoints, 0, &img.kpts, row * pd * 4, n * pd * 4);
                        rec.copy(&f.descriptors, 0, &img.desc, row * dim * 4, n * dim * 4);
                    }
                }
                rec.submit().map(drop)
            }
        }
    }

    /// The layers over a batch whose inputs are in `ws` at the rows of `layout`.
    pub(super) async fn forward_batch(
        &self,
        ws: &mut Workspace<E::Scratch>,
        mut layout: Layout,
        sizes: &[PairSize],
        cfg: &MatcherConfig,
        wait: &Wait,
        stats: &mut BatchStats,
    ) -> Result<Vec<Matches>> {
        let orig = originals(sizes);
        self.encode_batch(cfg, ws, &layout, sizes, &orig)?;
        let totals: Vec<u32> = sizes.iter().map(|s| s.n[0] + s.n[1]).collect();
        let mut stop = vec![0usize; sizes.len()];
        let decides_any = cfg.early_exit() || cfg.pruning();
        let mut pending: Option<(usize, Transition, [u32; 2])> = None;
        let mut layer = 0;
        loop {
            let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "layer");
            if let Some((at, t, rows)) = pending.take() {
                self.record_transition(&mut rec, &mut ws.bufs, (at, &t, rows), cfg);
                layout = t.next;
            }
            let live = layout.live().count() as u32;
            if live == 0 {
                record_outputs(&mut rec, (&ws.bufs.img, ws.shape.cap), ws.out_rb.staging());
                let index = rec.submit()?;
                let raw: Vec<u32> = read(&self.gpu, &ws.out_rb, index, wait).await?;
                return Ok(split(&raw, ws.shape.cap, sizes, (&orig, &stop)));
            }
            let b = &mut ws.bufs;
            let n = layout.rows;
            self.engine
                .recount(&mut rec, &mut b.scratch, Recount::Inputs(n));
            self.gpu.write(&b.tables.layer, 0, &layout.table());
            let pairs = Pairs::sized(&b.tables.layer, live, layout.most());
            rec.clear(&b.counts);
            self.engine
                .record_layer(&mut rec, layer, (&b.img, &b.scratch), n, &pairs);
            let decide = self.heads[layer]
                .confidence
                .as_ref()
                .filter(|_| layer + 1 < cfg.n_layers && decides_any);
            if let Some(weights) = decide {
                self.record_counts(&mut rec, b, (cfg, weights), layer, (n, &pairs));
                let bytes = Workspace::<E::Scratch>::counts_bytes(live);
                rec.copy(&b.counts, 0, ws.counts_rb[0].staging(), 0, bytes);
            }
            let index = rec.submit()?;
            let (dispatches, passes) = ws.binds.last_submission();
            stats.layers.push((live, dispatches, passes));
            let counts: Option<Vec<ImageCounts>> = match decide {
                Some(_) => Some(read(&self.gpu, &ws.counts_rb[0], index, wait).await?),
                None => None,
            };
            let steps: Vec<Step> = layout
                .live()
                .enumerate()
                .map(|(k, e)| {
                    let c = counts.as_ref().map(|c| [c[2 * k], c[2 * k + 1]]);
                    step(cfg, layer, (e.n, totals[e.id]), c)
                })
                .collect();
            let t = layout.after(&steps);
            for &id in &t.exits.1 {
                stop[id] = layer + 1;
            }
            for &id in &t.emptied {
                stop[id] = layer + 2;
            }
            pending = Some((layer, t, layout.rows));
            layer += 1;
        }
    }

    /// Input projection, positional encodings, index maps and counters of every pair; the
    /// outputs set to unmatched.
    fn encode_batch(
        &self,
        cfg: &MatcherConfig,
        ws: &mut Workspace<E::Scratch>,
        layout: &Layout,
        sizes: &[PairSize],
        orig: &[[u32; 2]],
    ) -> Result<()> {
        let prune_start = if cfg.pruning() {
            1
        } else {
            cfg.n_layers as u32
        };
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "encode");
        rec.stage("encode");
        let originals = orig.last().copied().unwrap_or_default();
        for (i, img) in ws.bufs.img.iter().enumerate() {
            let (_, _, ind) = img.live();
            let total = originals[i] + sizes.last().map_or(0, |s| s.n[i]);
            self.shared
                .filter
                .init(&mut rec, total, &img.matches, &img.scores);
            let mut images = Vec::with_capacity(sizes.len());
            for (e, s) in layout.entries.iter().zip(sizes) {
                let at = Points {
                    n: s.n[i],
                    first: e.start[i],
                    orig: orig[e.id][i],
                };
                self.shared
                    .compact
                    .init(&mut rec, at, ind, &img.prune, prune_start);
                images.push(EncodedImage {
                    first: e.start[i],
                    n: s.n[i],
                    size: s.sizes[i],
                });
            }
            self.inputs
                .record(&self.shared, &mut rec, (img, layout.rows[i]), &images);
        }
        rec.submit().map(drop)
    }

    /// What follows layer `at` (whose sides had `rows` rows): the heads of the pairs that stop
    /// there, then the compaction into the next layout.
    fn record_transition(
        &self,
        rec: &mut Recorder,
        b: &mut Buffers<E::Scratch>,
        (at, t, rows): (usize, &Transition, [u32; 2]),
        cfg: &MatcherConfig,
    ) {
        let exits = &t.exits.0;
        if !exits.is_empty() {
            self.gpu.write(&b.tables.head, 0, exits);
            let most = exits
                .iter()
                .fold([0; 2], |m, p| [m[0].max(p.n[0]), m[1].max(p.n[1])]);
            let pairs = Pairs::sized(&b.tables.head, exits.len() as u32, most);
            rec.stage("assignment");
            self.record_head(rec, b, at, (rows, pairs), None);
            self.shared
                .record_filter(rec, &b.img, &pairs, cfg.filter_threshold);
        }
        if let Some(moves) = &t.moves {
            self.gpu.write(&b.tables.moves, 0, moves);
            let pairs = Pairs::sized(&b.tables.moves, moves.len() as u32, [0; 2]);
            self.shared.record_moves(rec, &mut b.img, rows, &pairs);
        }
    }
}

/// The copy of both sides' matches, scores and prune counters (`cap` of each) to `staging`.
fn record_outputs(
    rec: &mut Recorder,
    (img, cap): (&[ImageBuffers; 2], [u32; 2]),
    staging: &wgpu::Buffer,
) {
    let mut off = 0;
    for (img, len) in img.iter().zip(cap) {
        for buf in [&img.matches, &img.scores, &img.prune] {
            rec.copy(buf, 0, staging, off, len as u64 * 4);
            off += len as u64 * 4;
        }
    }
}

/// Each pair's first original index on each side: the pairs' points back to back.
fn originals(sizes: &[PairSize]) -> Vec<[u32; 2]> {
    let mut at = [0u32; 2];
    sizes
        .iter()
        .map(|s| {
            let first = at;
            at = [at[0] + s.n[0], at[1] + s.n[1]];
            first
        })
        .collect()
}

/// Each pair's matches from the readback of both sides' outputs (matches, scores and prune
/// counters of `cap[i]` entries each, side 0 then side 1).
fn split(
    raw: &[u32],
    cap: [u32; 2],
    sizes: &[PairSize],
    (orig, stop): (&[[u32; 2]], &[usize]),
) -> Vec<Matches> {
    let cap = cap.map(|c| c as usize);
    let side = |i: usize, k: usize| {
        let first = 3 * cap[0] * i + k * cap[i];
        &raw[first..first + cap[i]]
    };
    sizes
        .iter()
        .zip(orig)
        .zip(stop)
        .map(|((s, o), &stop)| {
            let part = |i: usize, k: usize| &side(i, k)[o[i] as usize..(o[i] + s.n[i]) as usize];
            // Matches are original indices of the other side: local to the pair here.
            let matches = |i: usize| -> Vec<i32> {
                let base = o[1 - i] as i32;
                part(i, 0)
                    .iter()
                    .map(|&v| match v as i32 {
                        -1 => -1,
                        j => j - base,
                    })
                    .collect()
            };
            let scores = |i: usize| part(i, 1).iter().map(|&v| f32::from_bits(v)).collect();
            let mut m = Matches {
                matches: Vec::new(),
                scores: Vec::new(),
                matches0: matches(0),
                scores0: scores(0),
                prune0: part(0, 2).to_vec(),
                matches1: matches(1),
                scores1: scores(1),
                prune1: part(1, 2).to_vec(),
                stop_layer: stop,
            };
            m.collect_pairs();
            m
        })
        .collect()
}

/// The readback of the copy submitted in `index`.
async fn read<T: bytemuck::Pod>(
    gpu: &GpuContext,
    rb: &Readback,
    index: wgpu::SubmissionIndex,
    wait: &Wait,
) -> Result<Vec<T>> {
    match wait {
        Wait::Block => rb.wait_for(gpu, Some(index)),
        Wait::Async => rb.wait_async_for(gpu, Some(index)).await,
    }
}
