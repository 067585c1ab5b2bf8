//! GPU buffers for one size class of inputs, allocated once and reused across calls.

use crate::error::Result;
use crate::gpu::{size_class, GpuContext, GpuCounts, Readback, RecorderState};
use crate::kernels::confidence::LayerCounts;
use crate::kernels::tiled::attention::Heads;
use crate::kernels::tiled::product::Rows;
use crate::model::Precision;
use crate::weights::DIM;

/// Buffers of one image.
pub(crate) struct ImageBuffers {
    pub kpts: wgpu::Buffer,
    pub desc: wgpu::Buffer,
    /// States, positional encodings and original indices; `[cur]` is live, the other is the
    /// target of the next compaction.
    pub x: [wgpu::Buffer; 2],
    pub enc: [wgpu::Buffer; 2],
    pub ind: [wgpu::Buffer; 2],
    pub cur: usize,
    pub keep: wgpu::Buffer,
    pub pos: wgpu::Buffer,
    pub prune: wgpu::Buffer,
    pub conf: wgpu::Buffer,
    pub matchability: wgpu::Buffer,
    /// Assignment head: projected states, matchability logits, row/col statistics.
    pub mproj: wgpu::Buffer,
    /// Matchability logits z of the assignment head.
    pub logits: wgpu::Buffer,
    pub lse: wgpu::Buffer,
    pub sum: wgpu::Buffer,
    pub best: wgpu::Buffer,
    pub arg: wgpu::Buffer,
    /// Cross-attention: shared query/key, value and incoming message.
    pub qk: wgpu::Buffer,
    pub v: wgpu::Buffer,
    pub cmsg: wgpu::Buffer,
    /// Outputs over original indices.
    pub matches: wgpu::Buffer,
    pub scores: wgpu::Buffer,
}

impl ImageBuffers {
    fn new(
        gpu: &GpuContext,
        img: usize,
        cap: u64,
        (input_dim, pos_dims): (u64, u64),
        tiled: bool,
    ) -> Result<Self> {
        let f = |name: &str, floats: u64| gpu.storage(&format!("image{img}.{name}"), floats * 4);
        // The tiled kernels keep these in their scratch, for both images at once.
        let layered = |name: &str, floats: u64| f(name, if tiled { 1 } else { floats });
        let d = DIM as u64;
        Ok(Self {
            kpts: f("kpts", cap * pos_dims)?,
            desc: f("desc", cap * input_dim)?,
            x: [f("x.a", cap * d)?, f("x.b", cap * d)?],
            enc: [f("enc.a", cap * 64)?, f("enc.b", cap * 64)?],
            ind: [f("ind.a", cap)?, f("ind.b", cap)?],
            cur: 0,
            keep: f("keep", cap)?,
            pos: f("pos", cap)?,
            prune: f("prune", cap)?,
            conf: f("conf", cap)?,
            matchability: f("matchability", cap)?,
            mproj: layered("mproj", cap * d)?,
            logits: f("logits", cap)?,
            lse: f("lse", cap)?,
            sum: f("sum", cap)?,
            best: f("best", cap)?,
            arg: f("arg", cap)?,
            qk: layered("qk", cap * d)?,
            v: layered("v", cap * d)?,
            cmsg: layered("cmsg", cap * d)?,
            matches: f("matches", cap)?,
            scores: f("scores", cap)?,
        })
    }

    /// The live states, encodings and index map.
    pub fn live(&self) -> (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) {
        (&self.x[self.cur], &self.enc[self.cur], &self.ind[self.cur])
    }

    /// The spare set, target of a compaction.
    pub fn spare(&self) -> (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer) {
        let o = 1 - self.cur;
        (&self.x[o], &self.enc[o], &self.ind[o])
    }
}

/// Scratch shared by both images, sized for the larger.
pub(crate) struct Scratch {
    pub qkv: wgpu::Buffer,
    pub q: wgpu::Buffer,
    pub k: wgpu::Buffer,
    pub v: wgpu::Buffer,
    pub attn: wgpu::Buffer,
    pub msg: wgpu::Buffer,
    pub hidden: wgpu::Buffer,
    pub sim: wgpu::Buffer,
    pub sim_bytes: u64,
    /// Most rows per similarity chunk (the driver's loop budget bounds the column passes).
    pub row_cap: u32,
    pub col_stats: wgpu::Buffer,
    pub col_acc: wgpu::Buffer,
    pub counts: wgpu::Buffer,
}

/// Scratch of the tiled kernels: each buffer holds both images, image 1's rows `rows` rows
/// after image 0's, so that one dispatch serves both. The activations (all but the
/// partials) are stored at the kernels' precision, f16 halving these buffers.
pub(crate) struct TiledScratch {
    /// Rows per image (the larger capacity).
    pub rows: u32,
    /// Projections: `[q | k | v]` in self-attention, `[qk | v | ·]` in cross-attention.
    pub proj: wgpu::Buffer,
    pub attn: wgpu::Buffer,
    pub msg: wgpu::Buffer,
    /// The update MLP's hidden layer; after the layers, the assignment head's m (f32).
    pub hidden: wgpu::Buffer,
    /// Per-row and per-column partials of the assignment head.
    pub partials: [wgpu::Buffer; 2],
    /// Both images' live points, in two slots (a layer's and the next one's), and the
    /// kernels' dispatch sizes for them.
    pub live: GpuCounts,
}

impl TiledScratch {
    fn new(gpu: &GpuContext, cap: [u32; 2], precision: Precision) -> Result<Self> {
        let rows = cap[0].max(cap[1]);
        let bytes = precision.bytes() as u64;
        let f = |name: &str, width: u64| {
            gpu.storage(&format!("tiled.{name}"), 2 * rows as u64 * width * bytes)
        };
        let d = DIM as u64;
        let [pr, pc] =
            crate::kernels::tiled::assignment::TiledAssignment::partial_bytes(cap[0], cap[1]);
        Ok(Self {
            rows,
            proj: f("proj", 3 * d)?,
            attn: f("attn", d)?,
            msg: f("msg", d)?,
            // Also m, [2, rows, 256] f32, after the layers.
            hidden: gpu.storage("tiled.hidden", 2 * rows as u64 * (2 * d * bytes).max(4 * d))?,
            partials: [
                gpu.storage("tiled.row_partials", pr)?,
                gpu.storage("tiled.col_partials", pc)?,
            ],
            live: GpuCounts::new(gpu, super::units::tiled_grids(), 2)?,
        })
    }

    /// Both images' rows of `buffer`, `width` elements each.
    pub fn rows<'a>(&self, buffer: &'a wgpu::Buffer, width: u32) -> Rows<'a> {
        Rows {
            buffer,
            stride: width,
            image: self.rows * width,
        }
    }

    /// The heads in `proj`, with q, k and v at these columns.
    pub fn heads(&self, q: u32, k: u32, v: u32) -> Heads<'_> {
        let stride = 3 * DIM as u32;
        Heads {
            proj: &self.proj,
            stride,
            image: self.rows * stride,
            q,
            k,
            v,
        }
    }
}

/// Everything one forward pass needs for inputs up to `cap` points per image.
pub(crate) struct Workspace {
    pub cap: [u32; 2],
    pub img: [ImageBuffers; 2],
    pub scratch: Scratch,
    /// Present for the tiled kernels, which use it instead of most of `scratch`.
    pub tiled: Option<TiledScratch>,
    pub binds: RecorderState,
    /// Layer counts, alternating: layer ℓ's copy goes to `[ℓ % 2]` while the host may still
    /// be reading layer ℓ − 1's.
    pub counts_rb: [Readback; 2],
    pub out_rb: Readback,
    /// Bytes of GPU memory held (sum of the buffers' sizes).
    pub bytes: u64,
}

impl Workspace {
    /// The size class that holds `m` and `n` points.
    pub fn class_for(m: usize, n: usize) -> [u32; 2] {
        [size_class(m as u64) as u32, size_class(n as u64) as u32]
    }

    pub fn new(
        gpu: &GpuContext,
        cap: [u32; 2],
        input_dim: usize,
        pos_dims: usize,
        sim_budget: u64,
        // The tiled kernels' activation precision, or `None` for the layered kernels.
        precision: Option<Precision>,
    ) -> Result<Self> {
        let tiled = precision.is_some();
        let (c0, c1) = (cap[0] as u64, cap[1] as u64);
        let cmax = c0.max(c1);
        let img = [
            ImageBuffers::new(gpu, 0, c0, (input_dim as u64, pos_dims as u64), tiled)?,
            ImageBuffers::new(gpu, 1, c1, (input_dim as u64, pos_dims as u64), tiled)?,
        ];
        // The tiled kernels need none of the layered kernels' scratch: one float stands in.
        let f = |name: &str, floats: u64| gpu.storage(name, if tiled { 4 } else { floats * 4 });
        let d = DIM as u64;
        let binding = gpu.limits().max_storage_buffer_binding_size;
        let sim_bytes = if tiled {
            4
        } else {
            (16 * c0 * c1).min(sim_budget).min(binding).max(16 * c1)
        };
        let s = Scratch {
            qkv: f("qkv", cmax * 3 * d)?,
            q: f("q", cmax * d)?,
            k: f("k", cmax * d)?,
            v: f("v", cmax * d)?,
            attn: f("attn", cmax * d)?,
            msg: f("msg", cmax * d)?,
            hidden: f("hidden", cmax * 2 * d)?,
            sim: f("sim", sim_bytes / 4)?,
            sim_bytes,
            row_cap: super::units::chunk_row_cap(gpu.loop_budget()?),
            col_stats: f("col_stats", 4 * c1 * 2)?,
            col_acc: f("col_acc", 4 * c1 * 64)?,
            counts: gpu.storage("counts", std::mem::size_of::<LayerCounts>() as u64)?,
        };
        let tiled = match precision {
            Some(p) => Some(TiledScratch::new(gpu, cap, p)?),
            None => None,
        };
        // matches (i32) + scores (f32) + prune (u32) per original point of both images.
        let out_bytes = 3 * 4 * (c0 + c1);
        let mut ws = Self {
            cap,
            img,
            scratch: s,
            tiled,
            binds: RecorderState::default(),
            counts_rb: [0, 1].map(|i| {
                Readback::new(
                    gpu,
                    &format!("counts.{i}"),
                    std::mem::size_of::<LayerCounts>() as u64,
                )
            }),
            out_rb: Readback::new(gpu, "outputs", out_bytes),
            bytes: 0,
        };
        ws.bytes = ws.buffers().iter().map(|b| b.size()).sum::<u64>()
            + ws.counts_rb.iter().map(Readback::size).sum::<u64>()
            + ws.tiled.as_ref().map_or(0, |t| t.live.bytes())
            + ws.out_rb.size();
        Ok(ws)
    }

    /// Bytes of the largest buffer held.
    pub fn largest_buffer(&self) -> u64 {
        self.buffers().iter().map(|b| b.size()).max().unwrap_or(0)
    }

    /// Every storage buffer held.
    fn buffers(&self) -> Vec<&wgpu::Buffer> {
        let s = &self.scratch;
        let mut v = vec![
            &s.qkv,
            &s.q,
            &s.k,
            &s.v,
            &s.attn,
            &s.msg,
            &s.hidden,
            &s.sim,
            &s.col_stats,
            &s.col_acc,
            &s.counts,
        ];
        if let Some(t) = &self.tiled {
            v.extend([
                &t.proj,
                &t.attn,
                &t.msg,
                &t.hidden,
                &t.partials[0],
                &t.partials[1],
            ]);
        }
        for i in &self.img {
            v.extend([
                &i.kpts,
                &i.desc,
                &i.x[0],
                &i.x[1],
                &i.enc[0],
                &i.enc[1],
                &i.ind[0],
                &i.ind[1],
                &i.keep,
                &i.pos,
                &i.prune,
                &i.conf,
                &i.matchability,
                &i.mproj,
                &i.logits,
                &i.lse,
                &i.sum,
                &i.best,
                &i.arg,
                &i.qk,
                &i.v,
                &i.cmsg,
                &i.matches,
                &i.scores,
            ]);
        }
        v
    }

    /// Rows of image 0 per similarity chunk, for `heads` similarity matrices over `n` columns.
    pub fn chunk_rows(&self, heads: u64, n: u32) -> u32 {
        let rows = (self.scratch.sim_bytes / (4 * heads * n.max(1) as u64)).max(1);
        rows.min(self.scratch.row_cap as u64) as u32
    }
}
