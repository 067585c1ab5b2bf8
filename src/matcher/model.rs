//! LightGlue on one kernel set: the weights every set shares, the engine, and the pool of
//! workspaces; the calls of [`crate::Matcher`] up to the forward pass (`super::forward`).

use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::features::{Features, GpuFeatures};
use crate::gpu::{GpuContext, Profiler, Recorder};
use crate::matcher::buffers::Shape;
use crate::matcher::config::MatcherConfig;
use crate::matcher::engine::Engine;
use crate::matcher::matches::Matches;
use crate::matcher::run::{EncodedQuery, Run, Wait};
use crate::matcher::units::{InputEncoding, LayerHead, Shared};
use crate::matcher::workspace::Workspace;
use crate::weights::{Variant, Weights};

/// Workspaces kept for reuse (one per recent size class).
const POOL: usize = 2;

/// The model on kernel set `E`.
pub(crate) struct Model<E: Engine> {
    pub gpu: GpuContext,
    pub variant: Variant,
    pub engine: E,
    pub shared: Shared,
    pub inputs: InputEncoding,
    /// Per layer: token confidence and matchability.
    pub heads: Vec<LayerHead>,
    /// The matcher's settings, for what is fixed when it is built.
    pub config: MatcherConfig,
    pool: Mutex<Vec<Workspace<E::Scratch>>>,
}

impl<E: Engine> Model<E> {
    /// Uploads every layer of the weights, so that a call may run as many as it asks for.
    pub fn new(gpu: &GpuContext, weights: &Weights, config: &MatcherConfig) -> Result<Self> {
        let heads = (0..weights.variant.n_layers)
            .map(|i| LayerHead::new(gpu, i, weights))
            .collect::<Result<_>>()?;
        Ok(Self {
            gpu: gpu.clone(),
            variant: weights.variant,
            engine: E::new(gpu, weights, config.precision)?,
            shared: Shared::new(gpu)?,
            inputs: InputEncoding::new(gpu, weights)?,
            heads,
            config: config.clone(),
            pool: Mutex::new(Vec::new()),
        })
    }

    /// Whether this device takes `m` and `n` points: the largest buffers and the driver's
    /// loop budget.
    pub fn check_size(&self, m: usize, n: usize) -> Result<()> {
        let max = self.engine.max_points(&self.gpu);
        if m > max || n > max {
            return Err(Error::TooLarge(format!(
                "{m} × {n} points; this device's storage-binding limit allows at most {max} points per image"
            )));
        }
        if self.gpu.loop_budget()?.is_some() {
            for d in self.engine.loop_demands([m as u32, n as u32]) {
                self.gpu.check_loops(d.kernel, &d.what, d.iterations)?;
            }
        }
        Ok(())
    }

    /// A pooled workspace of the size class of `m` and `n` points, or a new one.
    pub fn take_workspace(&self, m: usize, n: usize) -> Result<Workspace<E::Scratch>> {
        self.take_shape(Shape::alone(m, n))
    }

    /// A pooled workspace of `shape`, or a new one.
    pub fn take_shape(&self, shape: Shape) -> Result<Workspace<E::Scratch>> {
        let mut pool = self.pool.lock().expect("workspace pool poisoned");
        if let Some(i) = pool.iter().position(|w| w.shape == shape) {
            return Ok(pool.swap_remove(i));
        }
        drop(pool);
        let dims = (self.variant.input_dim, self.variant.pos_dims);
        let budget = self.config.similarity_chunk_bytes;
        Workspace::new(&self.gpu, &self.engine, shape, dims, budget)
    }

    pub fn give_back(&self, ws: Workspace<E::Scratch>) {
        let mut pool = self.pool.lock().expect("workspace pool poisoned");
        if pool.len() >= POOL {
            pool.remove(0);
        }
        pool.push(ws);
    }

    /// Bytes of GPU memory the workspaces hold now.
    pub fn workspace_bytes(&self) -> u64 {
        // A poisoned pool still holds its workspaces: count them.
        let pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        pool.iter().map(|w| w.bytes).sum()
    }

    /// Bytes of the largest buffer of the workspace for `m` and `n` points.
    pub fn largest_buffer_bytes(&self, m: usize, n: usize) -> Result<u64> {
        self.check_size(m, n)?;
        let ws = self.take_workspace(m, n)?;
        let bytes = ws.largest_buffer();
        self.give_back(ws);
        Ok(bytes)
    }

    /// Matches features on the host.
    pub async fn match_host(
        &self,
        f0: &Features<'_>,
        f1: &Features<'_>,
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        let started = crate::gpu::Instant::now();
        let (dim, pd) = (self.variant.input_dim, self.variant.pos_dims);
        f0.validate("image0", dim, pd)?;
        f1.validate("image1", dim, pd)?;
        let (m, n) = (f0.len(), f1.len());
        self.check_size(m, n)?;
        if m == 0 || n == 0 {
            return Ok(Matches::empty(m, n));
        }
        let mut ws = self.take_workspace(m, n)?;
        for (f, img) in [f0, f1].iter().zip(&ws.bufs.img) {
            self.gpu.write(&img.kpts, 0, &f.positional_rows(pd));
            self.gpu.write(&img.desc, 0, f.descriptors);
        }
        let sizes = [f0.image_size, f1.image_size];
        if run.profile {
            ws.binds.profiler = Profiler::new(&self.gpu, 4096);
        }
        let out = self
            .forward(&mut ws, [m as u32, n as u32], sizes, run)
            .await;
        if let Some(p) = ws.binds.profiler.take() {
            run.stats.gpu_ms = p.totals_ms();
        }
        run.stats.largest_buffer_bytes = ws.largest_buffer();
        self.give_back(ws);
        run.stats.wall = started.elapsed();
        out
    }

    /// Matches features already in GPU buffers on this device; with `run.out`, into the
    /// caller's match list (the result then holds the stop layer only).
    pub async fn match_on_gpu(
        &self,
        f0: &GpuFeatures,
        f1: &GpuFeatures,
        run: &mut Run<'_>,
    ) -> Result<Matches> {
        let pd = self.variant.pos_dims as u64;
        let dim = self.variant.input_dim as u64;
        self.check_gpu_features("image0", f0)?;
        self.check_gpu_features("image1", f1)?;
        let (m, n) = (f0.count, f1.count);
        self.check_size(m, n)?;
        if let Some(out) = run.out {
            if out.capacity() < m.min(n) {
                return Err(Error::InvalidInput(format!(
                    "the match list holds {} matches; {m} × {n} points may give {}",
                    out.capacity(),
                    m.min(n)
                )));
            }
            if m == 0 || n == 0 {
                out.clear(&self.gpu);
            }
        }
        if m == 0 || n == 0 {
            return Ok(Matches::empty(m, n));
        }
        let mut ws = self.take_workspace(m, n)?;
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "upload");
        for (f, img) in [f0, f1].iter().zip(&ws.bufs.img) {
            rec.copy(&f.keypoints, 0, &img.kpts, 0, f.count as u64 * pd * 4);
            rec.copy(&f.descriptors, 0, &img.desc, 0, f.count as u64 * dim * 4);
        }
        rec.submit()?;
        let sizes = [f0.image_size, f1.image_size];
        let out = self
            .forward(&mut ws, [m as u32, n as u32], sizes, run)
            .await;
        self.give_back(ws);
        out
    }

    /// Whether GPU-resident features fit this model: their width, buffers and image size.
    pub fn check_gpu_features(&self, name: &str, f: &GpuFeatures) -> Result<()> {
        let pd = self.variant.pos_dims as u64;
        let dim = self.variant.input_dim as u64;
        if f.descriptor_dim != dim as usize {
            return Err(Error::InvalidInput(format!(
                "{name}: {}-D descriptors for a model of {dim}-D descriptors",
                f.descriptor_dim
            )));
        }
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
        Ok(())
    }

    /// One query against many candidates: one batch on a set that batches, else the query
    /// encoded once and one workspace for all.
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
        if self.engine.batches() {
            return self.one_to_many_batch(query, candidates);
        }
        let mut ws = self.take_workspace(m, most)?;
        let out = self.one_to_many(&mut ws, query, candidates);
        self.give_back(ws);
        out
    }

    fn one_to_many(
        &self,
        ws: &mut Workspace<E::Scratch>,
        query: &Features,
        candidates: &[Features],
    ) -> Result<Vec<Matches>> {
        let (m, pd) = (query.len(), self.variant.pos_dims);
        let q = &ws.bufs.img[0];
        self.gpu.write(&q.kpts, 0, &query.positional_rows(pd));
        self.gpu.write(&q.desc, 0, query.descriptors);
        let n0 = [m as u32, 0];
        self.encode_inputs(&self.config, ws, n0, [query.image_size, [1.0, 1.0]], None)?;
        let encoded = self.keep_query(ws, m as u32)?;
        let mut out = Vec::with_capacity(candidates.len());
        for c in candidates {
            if c.is_empty() {
                out.push(Matches::empty(m, 0));
                continue;
            }
            let img = &ws.bufs.img[1];
            self.gpu.write(&img.kpts, 0, &c.positional_rows(pd));
            self.gpu.write(&img.desc, 0, c.descriptors);
            let mut run = Run::new(&self.config, Wait::Block);
            run.query = Some(&encoded);
            let n = [m as u32, c.len() as u32];
            let sizes = [query.image_size, c.image_size];
            out.push(pollster::block_on(self.forward(ws, n, sizes, &mut run))?);
        }
        Ok(out)
    }

    /// The query's states and encodings, from image 0's buffers after `encode_inputs`.
    fn keep_query(&self, ws: &mut Workspace<E::Scratch>, m: u32) -> Result<EncodedQuery> {
        let (x, enc, _) = ws.bufs.img[0].live();
        let q = EncodedQuery {
            x: self
                .gpu
                .storage("query.x", m as u64 * crate::weights::DIM as u64 * 4)?,
            enc: self.gpu.storage("query.enc", m as u64 * 64 * 4)?,
        };
        let mut rec = Recorder::new(&self.gpu, &mut ws.binds, "query");
        rec.copy(x, 0, &q.x, 0, q.x.size());
        rec.copy(enc, 0, &q.enc, 0, q.enc.size());
        rec.submit()?;
        Ok(q)
    }
}
