//! `shaders/matcher/linear.wgsl`: y = s·(x Wᵀ) + b. Every projection of the model, and the similarity
//! between the two point sets (cross-attention and assignment scores), run on it.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::{read, write, GpuContext, Kernel, Recorder};
use crate::shader;
use crate::tensors::Tensor;

use super::MatView;

/// Mirrors `Params` in `shaders/matcher/linear.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct Params {
    rows: u32,
    k4: u32,
    out: u32,
    x_stride4: u32,
    x_offset4: u32,
    w_stride4: u32,
    w_offset4: u32,
    y_stride: u32,
    y_offset: u32,
    x_head4: u32,
    w_head4: u32,
    y_head: u32,
    accumulate: u32,
    has_bias: u32,
    scale: f32,
    _pad: u32,
}

/// Register tile (rows, columns) per invocation. Software rasterisers want many FMAs per
/// load (on lavapipe, 16×16 ran at 7-10 GFLOP/s against 5-6 for 4×4 in `benches/matcher.rs`'s
/// sgemm ceiling); real GPUs want few registers per thread so that many warps stay resident.
pub fn tile_for(gpu: &GpuContext) -> (u32, u32) {
    if gpu.adapter().is_cpu() {
        (16, 16)
    } else {
        (4, 4)
    }
}

/// One product `y[h] (+)= scale · x[h] · w[h]ᵀ (+ bias)` over `heads` column windows.
#[derive(Clone, Copy, Debug)]
pub struct Product<'a> {
    /// Left operand, `rows × k` (its window's `cols` is k).
    pub x: MatView<'a>,
    /// Right operand, `out × k`.
    pub w: MatView<'a>,
    /// Output, `rows × out`.
    pub y: MatView<'a>,
    /// Rows of x.
    pub rows: u32,
    /// Rows of w (= columns of y).
    pub out: u32,
    /// Number of heads (z workgroups); head h shifts the windows by `shift.0·h`,
    /// `shift.1·h`, `shift.2·h` floats.
    pub heads: u32,
    /// Per-head window shifts of (x, w, y), in floats.
    pub shift: (u32, u32, u32),
    /// Multiplies the product (before the bias).
    pub scale: f32,
    /// `[out]` bias, if any.
    pub bias: Option<&'a wgpu::Buffer>,
    /// Add to y instead of overwriting it.
    pub accumulate: bool,
}

/// The compiled product kernel.
pub struct LinearKernel {
    kernel: Arc<Kernel>,
    tile: (u32, u32),
    no_bias: wgpu::Buffer,
}

impl LinearKernel {
    /// Compiles (or fetches from the cache) the variant for this adapter.
    pub fn new(gpu: &GpuContext) -> Result<Self> {
        Self::with_tile(gpu, tile_for(gpu))
    }

    /// A specific register tile (rows, columns) per invocation, for tuning.
    pub fn with_tile(gpu: &GpuContext, tile: (u32, u32)) -> Result<Self> {
        Ok(Self {
            kernel: gpu.pipelines().get::<Params>(
                &shader!("matcher/linear"),
                "main",
                &[("TM", tile.0), ("TN", tile.1)],
            )?,
            tile,
            no_bias: gpu.storage("no bias", 4)?,
        })
    }

    /// Records one product.
    pub fn record(&self, rec: &mut Recorder, p: &Product) {
        let k = p.x.cols;
        assert_eq!(
            k, p.w.cols,
            "{}: inner dimensions {} and {}",
            self.kernel.name, k, p.w.cols
        );
        assert_eq!(
            p.y.cols, p.out,
            "{}: y window has {} columns",
            self.kernel.name, p.y.cols
        );
        for v in [
            p.x.stride, p.x.offset, p.w.stride, p.w.offset, k, p.shift.0, p.shift.1,
        ] {
            assert!(
                v % 4 == 0,
                "{}: operands must be vec4-aligned",
                self.kernel.name
            );
        }
        let params = Params {
            rows: p.rows,
            k4: k / 4,
            out: p.out,
            x_stride4: p.x.stride / 4,
            x_offset4: p.x.offset / 4,
            w_stride4: p.w.stride / 4,
            w_offset4: p.w.offset / 4,
            y_stride: p.y.stride,
            y_offset: p.y.offset,
            x_head4: p.shift.0 / 4,
            w_head4: p.shift.1 / 4,
            y_head: p.shift.2,
            accumulate: p.accumulate as u32,
            has_bias: p.bias.is_some() as u32,
            scale: p.scale,
            _pad: 0,
        };
        // An invocation owns a TM × TN tile of y.
        let groups = self.kernel.groups([
            p.out.div_ceil(self.tile.1),
            p.rows.div_ceil(self.tile.0),
            p.heads,
        ]);
        let bias = p.bias.unwrap_or(&self.no_bias);
        rec.dispatch(
            &self.kernel,
            &params,
            &[
                read("x", p.x.buffer),
                read("w", p.w.buffer),
                read("b", bias),
                write("y", p.y.buffer),
            ],
            groups,
        );
    }
}

/// A linear layer's weights on the GPU.
pub struct Linear {
    weight: wgpu::Buffer,
    bias: Option<wgpu::Buffer>,
    /// Input features.
    pub in_features: u32,
    /// Output features.
    pub out_features: u32,
}

impl Linear {
    /// Uploads `weight` `[out, in]` and `bias` `[out]`, both multiplied by `scale` (the
    /// assignment head folds its 1/256^¼ into `final_proj` this way; a power of two is exact).
    pub fn new(
        gpu: &GpuContext,
        label: &str,
        weight: &Tensor,
        bias: Option<&Tensor>,
        scale: f32,
    ) -> Result<Self> {
        let [out, inp] = weight.shape[..] else {
            return Err(Error::InvalidInput(format!(
                "{label}: weight must be 2-D, is {:?}",
                weight.shape
            )));
        };
        Self::from_columns(gpu, label, weight, 0, inp, bias, scale).map(|l| Self {
            out_features: out as u32,
            ..l
        })
    }

    /// A layer made of columns `start..start + len` of `weight` (one half of the update MLP's
    /// first layer, which takes `[x | message]`: two products instead of a concatenation).
    pub fn from_columns(
        gpu: &GpuContext,
        label: &str,
        weight: &Tensor,
        start: usize,
        len: usize,
        bias: Option<&Tensor>,
        scale: f32,
    ) -> Result<Self> {
        let [out, inp] = weight.shape[..] else {
            return Err(Error::InvalidInput(format!(
                "{label}: weight must be 2-D, is {:?}",
                weight.shape
            )));
        };
        if !len.is_multiple_of(4) || start + len > inp {
            return Err(Error::InvalidInput(format!(
                "{label}: columns {start}..{} of {inp}",
                start + len
            )));
        }
        let mut w: Vec<f32> = (0..out)
            .flat_map(|o| {
                weight.data[o * inp + start..o * inp + start + len]
                    .iter()
                    .map(|v| v * scale)
            })
            .collect();
        let bias = match bias {
            Some(b) if b.shape != [out] => {
                return Err(Error::InvalidInput(format!(
                    "{label}: bias {:?} for {out} outputs",
                    b.shape
                )))
            }
            Some(b) => {
                let scaled: Vec<f32> = b.data.iter().map(|v| v * scale).collect();
                // Also after the weights: the tiled products read it there, one binding less.
                w.extend_from_slice(&scaled);
                Some(gpu.upload(&format!("{label}.bias"), &scaled)?)
            }
            None => None,
        };
        Ok(Self {
            weight: gpu.upload(&format!("{label}.weight"), &w)?,
            bias,
            in_features: len as u32,
            out_features: out as u32,
        })
    }

    /// The weights, `[out_features, in_features]` row-major (then the bias, if any).
    pub fn weight(&self) -> &wgpu::Buffer {
        &self.weight
    }

    /// The bias, `[out_features]`.
    pub fn bias(&self) -> Option<&wgpu::Buffer> {
        self.bias.as_ref()
    }

    /// Where the bias is in [`Self::weight`] too, in floats (right after the weights).
    pub fn bias_in_weight(&self) -> Option<u32> {
        self.bias
            .as_ref()
            .map(|_| self.in_features * self.out_features)
    }

    /// Records `y (+)= x Wᵀ + b` over `rows` rows.
    pub fn record(
        &self,
        k: &LinearKernel,
        rec: &mut Recorder,
        x: MatView,
        y: MatView,
        rows: u32,
        accumulate: bool,
    ) {
        k.record(
            rec,
            &Product {
                x,
                w: MatView::full(&self.weight, self.in_features),
                y,
                rows,
                out: self.out_features,
                heads: 1,
                shift: (0, 0, 0),
                scale: 1.0,
                bias: self.bias.as_ref(),
                accumulate,
            },
        );
    }
}
