//! `shaders/matcher/tiled/project.wgsl` and `shaders/matcher/tiled/linear.wgsl`: the model's products on
//! workgroup tiles, both images per dispatch, with their epilogues fused (bias, rotary
//! encoding, residual add).

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{read, write, Counts, GpuContext, GridRule, Kernel, Recorder};
use crate::matcher::kernels::linear::Linear;
use crate::matcher::Precision;
use crate::shader;

use super::{check_precision, precision_consts, TILE};

/// Mirrors `Params` in `shaders/matcher/tiled/project.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct ProjectParams {
    slot: u32,
    _pad2: u32,
    cols: u32,
    k4: u32,
    y_stride: u32,
    y_image: u32,
    m_stride4: u32,
    m_image4: u32,
    rot_cols: u32,
    has_bias: u32,
    bias4: u32,
    _pad: u32,
}

/// Mirrors `Params` in `shaders/matcher/tiled/linear.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct LinearParams {
    slot: u32,
    _pad0: u32,
    cols: u32,
    k4: u32,
    a_stride4: u32,
    a_image4: u32,
    y_stride: u32,
    y_image: u32,
}

/// Both images' rows of a scratch buffer: image 1 starts `image` elements after image 0.
/// Elements are the kernels' storage precision (f32, or f16 for activations at f16); both
/// counts must be multiples of 4.
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a> {
    /// The buffer.
    pub buffer: &'a wgpu::Buffer,
    /// Elements between rows.
    pub stride: u32,
    /// Elements from image 0's first row to image 1's.
    pub image: u32,
}

/// A projection of the states `[x | m] Wᵀ + b` into scratch.
#[derive(Clone, Copy)]
pub struct Projection<'a> {
    /// The states of image 0 and image 1, `[n, 256]` each.
    pub x: [&'a wgpu::Buffer; 2],
    /// More input columns after the states' 256 (the message of the update MLP).
    pub m: Option<Rows<'a>>,
    /// The weights, `[cols, 256]` or `[cols, 512]` with `m`.
    pub layer: &'a Linear,
    /// Rotary encodings `[n, 32]` of both images, turning the first 512 outputs (q and k).
    pub rotary: Option<[&'a wgpu::Buffer; 2]>,
    /// Where the outputs go, at the kernels' precision ([`TiledProduct::project_f32`]: f32).
    pub y: Rows<'a>,
    /// Live points of each image.
    pub rows: Counts<'a>,
}

/// The compiled product kernels. Scratch rows (`m` of a projection, its `y`, `a` and `y` of
/// the scratch products) are at the precision they were compiled for; states, weights and
/// encodings are f32.
pub struct TiledProduct {
    project: Arc<Kernel>,
    /// The projection with an f32 output whatever the precision: the assignment head's m.
    project_f32: Arc<Kernel>,
    to_scratch: Arc<Kernel>,
    to_states: Arc<Kernel>,
    /// Bound where an input is not used (the shader reads it only behind a flag).
    unused: wgpu::Buffer,
}

impl TiledProduct {
    /// The grid of a product with `cols` outputs: (blocks of columns, blocks of rows, image).
    pub const fn grid(cols: u32) -> GridRule {
        GridRule::largest([cols.div_ceil(TILE), 0, 2], 1, TILE)
    }

    /// Compiles (or fetches from the cache) the kernels, f32 throughout.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Self::with_precision(gpu, Precision::F32)
    }

    /// The kernels with scratch rows stored at `precision`.
    pub fn with_precision(gpu: &GpuContext, precision: Precision) -> Result<Self> {
        check_precision(gpu, precision)?;
        let cache = gpu.pipelines();
        let c = precision_consts(precision);
        let (project, linear) = (
            shader!("matcher/tiled/project"),
            shader!("matcher/tiled/linear"),
        );
        Ok(Self {
            project: cache.get::<ProjectParams>(&project, "main", c)?,
            project_f32: cache.get::<ProjectParams>(&project, "main", &[])?,
            to_scratch: cache.get::<LinearParams>(&linear, "to_scratch", c)?,
            to_states: cache.get::<LinearParams>(&linear, "to_states", c)?,
            unused: gpu.storage("tiled: unused input", 16)?,
        })
    }

    /// Records a projection of both images' states.
    pub fn project(&self, rec: &mut Recorder, p: &Projection) {
        self.record_projection(&self.project, rec, p)
    }

    /// [`Self::project`] into f32 rows whatever the precision, without `m`: for what the
    /// assignment head reads, which stays f32.
    pub fn project_f32(&self, rec: &mut Recorder, p: &Projection) {
        assert!(
            p.m.is_none(),
            "{}: m is at the scratch precision",
            self.project_f32.name
        );
        self.record_projection(&self.project_f32, rec, p)
    }

    fn record_projection(&self, kernel: &Arc<Kernel>, rec: &mut Recorder, p: &Projection) {
        let l = p.layer;
        let k = 256 + if p.m.is_some() { 256 } else { 0 };
        assert_eq!(l.in_features, k, "{}: inner dimension", kernel.name);
        assert!(
            p.y.stride.is_multiple_of(4) && p.y.image.is_multiple_of(4),
            "{}: rows must be vec4-aligned",
            kernel.name
        );
        assert!(l.out_features.is_multiple_of(4) && (p.rotary.is_none() || l.out_features >= 512));
        let m = p.m.unwrap_or(Rows {
            buffer: &self.unused,
            stride: 0,
            image: 0,
        });
        let enc = p.rotary.unwrap_or([&self.unused, &self.unused]);
        let params = ProjectParams {
            slot: p.rows.slot,
            _pad2: 0,
            cols: l.out_features,
            k4: k / 4,
            y_stride: p.y.stride,
            y_image: p.y.image,
            m_stride4: m.stride / 4,
            m_image4: m.image / 4,
            rot_cols: if p.rotary.is_some() { 512 } else { 0 },
            has_bias: l.bias().is_some() as u32,
            bias4: l.bias_in_weight().unwrap_or(0) / 4,
            _pad: 0,
        };
        let binds = [
            read("x0", p.x[0]),
            read("x1", p.x[1]),
            read("m", m.buffer),
            read("w", l.weight()),
            read("enc0", enc[0]),
            read("enc1", enc[1]),
            write("y", p.y.buffer),
            read("live", p.rows.buffer),
        ];
        let grid = p.rows.grid(Self::grid(l.out_features));
        rec.dispatch_on(kernel, &params, &binds, grid);
    }

    /// Records `y[img] = a[img] Wᵀ + b` for both images, into scratch rows.
    pub fn to_scratch(&self, rec: &mut Recorder, a: Rows, layer: &Linear, y: Rows, rows: &Counts) {
        assert!(
            y.stride.is_multiple_of(4) && y.image.is_multiple_of(4),
            "{}: rows must be vec4-aligned",
            self.to_scratch.name
        );
        let params = self.params(a, layer, y, rows);
        let binds = [
            read("a", a.buffer),
            read("w", layer.weight()),
            read("b", layer.bias().expect("tiled products have a bias")),
            write("y", y.buffer),
            read("live", rows.buffer),
        ];
        let grid = rows.grid(Self::grid(layer.out_features));
        rec.dispatch_on(&self.to_scratch, &params, &binds, grid);
    }

    /// Records `x[img] += a[img] Wᵀ + b` for both images' `[n, 256]` states.
    pub fn to_states(
        &self,
        rec: &mut Recorder,
        a: Rows,
        layer: &Linear,
        x: [&wgpu::Buffer; 2],
        rows: &Counts,
    ) {
        assert_eq!(
            layer.out_features, 256,
            "{}: states are 256 wide",
            self.to_states.name
        );
        let none = Rows {
            buffer: &self.unused,
            stride: 0,
            image: 0,
        };
        let params = self.params(a, layer, none, rows);
        let binds = [
            read("a", a.buffer),
            read("w", layer.weight()),
            read("b", layer.bias().expect("tiled products have a bias")),
            write("x0", x[0]),
            write("x1", x[1]),
            read("live", rows.buffer),
        ];
        let grid = rows.grid(Self::grid(layer.out_features));
        rec.dispatch_on(&self.to_states, &params, &binds, grid);
    }

    fn params(&self, a: Rows, layer: &Linear, y: Rows, rows: &Counts) -> LinearParams {
        assert!(
            a.stride.is_multiple_of(4) && a.image.is_multiple_of(4),
            "{}: rows must be vec4-aligned",
            self.to_scratch.name
        );
        LinearParams {
            slot: rows.slot,
            _pad0: 0,
            cols: layer.out_features,
            k4: layer.in_features / 4,
            a_stride4: a.stride / 4,
            a_image4: a.image / 4,
            y_stride: y.stride,
            y_image: y.image,
        }
    }
}
