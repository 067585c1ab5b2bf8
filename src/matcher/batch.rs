//! Fig. 3 over a batch of pairs at once, each pair keeping its own exit and pruning: every
//! dispatch of a layer covers all live pairs (the kernels read the table of pairs, see
//! `shaders/shared/pairs.wgsl`), the host reads one counts buffer per layer for the whole
//! batch and applies the official rules to each pair (`super::layout`), and the compaction
//! between layers packs the pairs that go on to the front, so a stopped pair or a pruned point
//! costs nothing later. A pair stops with the assignment head of its own exit layer.

use crate::error::{Error, Result};
use crate::features::{Features, GpuFeatures};
use crate::gpu::Recorder;
use crate::matcher::config::MatcherConfig;
use crate::matcher::decisions::{confidence_threshold, keep_threshold};
use crate::matcher::engine::{Engine, Recount};
use crate::matcher::kernels::compact::Points;
use crate::matcher::kernels::confidence::{ConfidenceBuffers, ImageCounts, Thresholds};
use crate::matcher::kernels::pairs::Pairs;
use crate::matcher::layout::{step, Layout, Step, Transition};
use crate::matcher::matches::Matches;
use crate::matcher::model::Model;
use crate::matcher::run::Wait;
use crate::matcher::units::EncodedImage;
use crate::matcher::workspace::{Shape, Workspace};

/// Most pairs in one batch on the GPU; more are split.
pub(crate) const MOST_PAIRS: usize = 256;

/// What a batched call measured.
#[derive(Clone, Debug, Default)]
pub struct BatchStats {
    /// Batches run on the GPU (more than one when the pairs did not fit one).
    pub batches: u32,
    /// Per layer submission of each batch: (live pairs, dispatches, compute passes).
    pub layers: Vec<(u32, u32, u32)>,
    /// Bytes of the largest GPU buffer used.
    pub largest_buffer_bytes: u64,
}

/// A pair's inputs as the batch sees them.
#[derive(Clone, Copy)]
pub(crate) struct PairSize {
    /// Points of each image.
    pub n: [u32; 2],
    /// Each image's size in pixels.
    pub sizes: [[f32; 2]; 2],
}

/// The size of a pair that does not run.
const EMPTY: PairSize = PairSize {
    n: [0; 2],
    sizes: [[1.0; 2]; 2],
};

/// Where the features of a batch come from.
pub(crate) enum BatchInput<'a> {
    Host(&'a [(Features<'a>, Features<'a>)]),
    Gpu(&'a [(GpuFeatures, GpuFeatures)]),
}

impl<E: Engine> Model<E> {
    /// Matches a batch: each pair's result, or that pair's own error.
    pub(crate) async fn match_batch(
        &self,
        src: BatchInput<'_>,
        cfg: &MatcherConfig,
        wait: Wait,
        stats: &mut BatchStats,
    ) -> Vec<Result<Matches>> {
        let checked: Vec<Result<PairSize>> = match &src {
            BatchInput::Host(pairs) => pairs.iter().map(|(a, b)| self.check_host(a, b)).collect(),
            BatchInput::Gpu(pairs) => pairs.iter().map(|(a, b)| self.check_gpu(a, b)).collect(),
        };
        let sizes: Vec<PairSize> = checked
            .iter()
            .map(|c| c.as_ref().map_or(EMPTY, |s| *s))
            .collect();
        let mut out: Vec<Option<Result<Matches>>> = checked
            .into_iter()
            .map(|c| match c {
                Err(e) => Some(Err(e)),
                Ok(s) if s.n.contains(&0) => {
                    Some(Ok(Matches::empty(s.n[0] as usize, s.n[1] as usize)))
                }
                Ok(_) => None,
            })
            .collect();
        let ids: Vec<usize> = (0..out.len()).filter(|&i| out[i].is_none()).collect();
        let batches = match self.engine.batches() {
            true => self.plan(&sizes, &ids),
            false => ids.iter().map(|&i| vec![i]).collect(),
        };
        for ids in batches {
            let got = match (self.engine.batches(), &src) {
                (true, _) => {
                    self.run_batch(&src, (&sizes, &ids), cfg, &wait, stats)
                        .await
                }
                // A set that does not batch runs each pair as a pair alone.
                (false, BatchInput::Host(pairs)) => {
                    let (a, b) = &pairs[ids[0]];
                    let mut run = crate::matcher::run::Run::new(cfg, wait);
                    self.match_host(a, b, &mut run).await.map(|m| vec![m])
                }
                (false, BatchInput::Gpu(pairs)) => {
                    let (a, b) = &pairs[ids[0]];
                    self.match_on_gpu(a, b, wait).await.map(|m| vec![m])
                }
            };
            match got {
                Ok(ms) => {
                    for (&i, m) in ids.iter().zip(ms) {
                        out[i] = Some(Ok(m));
                    }
                }
                Err(e) => {
                    for &i in &ids {
                        out[i] = Some(Err(for_each_pair(&e)));
                    }
                }
            }
        }
        out.into_iter()
            .map(|r| r.expect("every pair has a result"))
            .collect()
    }

    /// A host pair's sizes, if this model and device take it.
    fn check_host(&self, a: &Features, b: &Features) -> Result<PairSize> {
        let (dim, pd) = (self.variant.input_dim, self.variant.pos_dims);
        a.validate("image0", dim, pd)?;
        b.validate("image1", dim, pd)?;
        self.check_size(a.len(), b.len())?;
        Ok(PairSize {
            n: [a.len() as u32, b.len() as u32],
            sizes: [a.image_size, b.image_size],
        })
    }

    /// A GPU-resident pair's sizes, if this model and device take it.
    fn check_gpu(&self, a: &GpuFeatures, b: &GpuFeatures) -> Result<PairSize> {
        self.check_gpu_features("image0", a)?;
        self.check_gpu_features("image1", b)?;
        self.check_size(a.count, b.count)?;
        Ok(PairSize {
            n: [a.count as u32, b.count as u32],
            sizes: [a.image_size, b.image_size],
        })
    }

    /// Bytes of the largest buffer that matching pairs of `sizes` points as one batch uses
    /// (after it is split to fit).
    pub(crate) fn largest_batch_buffer(&self, sizes: &[(usize, usize)]) -> Result<u64> {
        let mut pairs = Vec::with_capacity(sizes.len());
        for &(m, n) in sizes {
            self.check_size(m, n)?;
            pairs.push(PairSize {
                n: [m as u32, n as u32],
                sizes: EMPTY.sizes,
            });
        }
        let ids: Vec<usize> = (0..pairs.len())
            .filter(|&i| !pairs[i].n.contains(&0))
            .collect();
        if !self.engine.batches() {
            let most = |k: usize| ids.iter().map(|&i| pairs[i].n[k]).max().unwrap_or(0);
            return match ids.is_empty() {
                true => Ok(0),
                false => self.largest_buffer_bytes(most(0) as usize, most(1) as usize),
            };
        }
        let plan = self.plan(&pairs, &ids);
        Ok(plan
            .iter()
            .map(|b| self.batch_bytes(&pairs, b))
            .max()
            .unwrap_or(0))
    }

    /// The pairs `ids` (of `sizes`) split into batches whose largest buffer stays within the
    /// device's binding limit and `cfg.batch_buffer_bytes`, in order.
    pub(crate) fn plan(&self, sizes: &[PairSize], ids: &[usize]) -> Vec<Vec<usize>> {
        let limit = self.batch_limit();
        let mut out: Vec<Vec<usize>> = Vec::new();
        let mut cur: Vec<usize> = Vec::new();
        for &id in ids {
            cur.push(id);
            let fits = cur.len() <= MOST_PAIRS && self.batch_bytes(sizes, &cur) <= limit;
            if !fits && cur.len() > 1 {
                cur.pop();
                out.push(std::mem::replace(&mut cur, vec![id]));
            }
        }
        if !cur.is_empty() {
            out.push(cur);
        }
        out
    }

    /// The most bytes one buffer of a batch may take.
    fn batch_limit(&self) -> u64 {
        let l = self.gpu.limits();
        let device = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        self.config.batch_buffer_bytes.min(device)
    }

    /// The shape of the workspace of the pairs `ids`.
    fn batch_shape(sizes: &[PairSize], ids: &[usize]) -> Shape {
        let layout = Layout::new(ids.iter().map(|&i| (i, sizes[i].n)));
        Shape::batch(layout.rows, layout.most(), ids.len() as u32)
    }

    /// Bytes of the largest buffer of the batch of pairs `ids`.
    pub(crate) fn batch_bytes(&self, sizes: &[PairSize], ids: &[usize]) -> u64 {
        let dims = (self.variant.input_dim, self.variant.pos_dims);
        let shape = Self::batch_shape(sizes, ids);
        let budget = self.config.similarity_chunk_bytes;
        Workspace::<E::Scratch>::largest_for(&self.engine, &shape, dims, budget)
    }

    /// One batch on the GPU: the pairs `ids` of `src`, each with at least one point per
    /// image and within the device's sizes.
    pub(crate) async fn run_batch(
        &self,
        src: &BatchInput<'_>,
        (sizes, ids): (&[PairSize], &[usize]),
        cfg: &MatcherConfig,
        wait: &Wait,
        stats: &mut BatchStats,
    ) -> Result<Vec<Matches>> {
        let layout = Layout::new(ids.iter().enumerate().map(|(k, &i)| (k, sizes[i].n)));
        let shape = Shape::batch(layout.rows, layout.most(), ids.len() as u32);
        let mut ws = self.take_shape(shape)?;
        stats.largest_buffer_bytes = stats.largest_buffer_bytes.max(ws.largest_buffer());
        stats.batches += 1;
        let out = match self.upload_batch(&mut ws, src, ids, &layout) {
            Ok(()) => {
                let sizes: Vec<PairSize> = ids.iter().map(|&i| sizes[i]).collect();
                self.forward_batch(&mut ws, layout, &sizes, cfg, wait, stats)
                    .await
            }
            Err(e) => Err(e),
        };
        self.give_back(ws);
        out
    }

    /// Each pair's keypoints and descriptors at its rows.
    fn upload_batch(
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
    async fn forward_batch(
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
                self.record_pair_counts(&mut rec, b, (cfg, weights), layer, (n, &pairs));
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
        b: &mut crate::matcher::buffers::Buffers<E::Scratch>,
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

    /// Confidence and matchability of every live point, counted per pair and image.
    fn record_pair_counts(
        &self,
        rec: &mut Recorder,
        b: &crate::matcher::buffers::Buffers<E::Scratch>,
        (cfg, weights): (&MatcherConfig, &wgpu::Buffer),
        layer: usize,
        (rows, pairs): ([u32; 2], &Pairs),
    ) {
        for i in 0..2 {
            let t = Thresholds {
                n: 0,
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
                .record_confidence(rec, &b.scratch, (&t, &bufs), rows, pairs);
        }
    }
}

/// The copy of both sides' matches, scores and prune counters (`cap` of each) to `staging`.
fn record_outputs(
    rec: &mut Recorder,
    (img, cap): (&[crate::matcher::buffers::ImageBuffers; 2], [u32; 2]),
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
    gpu: &crate::gpu::GpuContext,
    rb: &crate::gpu::Readback,
    index: wgpu::SubmissionIndex,
    wait: &Wait,
) -> Result<Vec<T>> {
    match wait {
        Wait::Block => rb.wait_for(gpu, Some(index)),
        Wait::Async => rb.wait_async_for(gpu, Some(index)).await,
    }
}

/// The error of a batch, as each of its pairs reports it.
pub(crate) fn for_each_pair(e: &Error) -> Error {
    match e {
        Error::DeviceLost(m) => Error::DeviceLost(m.clone()),
        other => Error::Gpu {
            context: "a batch of pairs".into(),
            source: other.to_string().into(),
        },
    }
}
