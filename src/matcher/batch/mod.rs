//! Many pairs at once, each keeping its own exit and pruning: every dispatch of a layer covers
//! all live pairs (the kernels read the table of pairs, see `shaders/shared/pairs.wgsl`), the
//! host reads one counts buffer per layer for the whole batch and applies the official rules
//! to each pair (`super::layout`), and the compaction between layers packs the pairs that go
//! on to the front, so a stopped pair or a pruned point costs nothing later. A pair stops
//! with the assignment head of its own exit layer.
//!
//! Here: the calls (each pair checked on its own), the split into batches that fit, one
//! batch's workspace; `forward.rs`: the layers over one batch.

mod forward;

use crate::error::{Error, Result};
use crate::features::{Features, GpuFeatures};
use crate::matcher::buffers::Shape;
use crate::matcher::config::MatcherConfig;
use crate::matcher::engine::Engine;
use crate::matcher::layout::Layout;
use crate::matcher::matches::Matches;
use crate::matcher::model::Model;
use crate::matcher::run::Wait;
use crate::matcher::workspace::Workspace;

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
                    let mut run = crate::matcher::run::Run::new(cfg, wait);
                    self.match_on_gpu(a, b, &mut run).await.map(|m| vec![m])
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

    /// One query against checked candidates as one batch: every dispatch serves all of them.
    pub(crate) fn one_to_many_batch(
        &self,
        query: &Features,
        candidates: &[Features],
    ) -> Result<Vec<Matches>> {
        let pairs: Vec<_> = candidates.iter().map(|c| (*query, *c)).collect();
        let mut stats = BatchStats::default();
        let src = BatchInput::Host(&pairs);
        let out = pollster::block_on(self.match_batch(src, &self.config, Wait::Block, &mut stats));
        out.into_iter().collect()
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
