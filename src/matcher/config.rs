//! The matcher's settings.

/// How a [`crate::Matcher`] runs. Defaults are the official LightGlue ones.
///
/// ```
/// let cfg = lightglue_wgpu::MatcherConfig::default()
///     .with_depth_confidence(-1.0) // no early exit
///     .with_filter_threshold(0.2);
/// assert!(!cfg.early_exit() && cfg.pruning());
/// ```
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct MatcherConfig {
    /// Transformer layers to run at most (9 in the released models; fewer truncates).
    pub n_layers: usize,
    /// Early exit: stop after layer ℓ when more than this fraction of points is confident
    /// (the paper's α). Negative disables early exit.
    pub depth_confidence: f32,
    /// Pruning: drop points whose matchability is at most `1 − width_confidence` and that are
    /// confident. Negative disables pruning.
    pub width_confidence: f32,
    /// Matches need `exp(P_ij) > filter_threshold` (the paper's τ).
    pub filter_threshold: f32,
    /// Prune an image's points only while it has at least this many.
    ///
    /// Default 0 (always prune), which is what the official code does on the CPU. The official
    /// code skips pruning at or below 1024 points on CUDA because there a gather costs about as
    /// much as the attention it saves on small sets. Here compaction is two small kernels per
    /// image (under 1 % of GPU time) and the counts are read back for the exit test anyway.
    /// Measured on lavapipe (median of 3, adaptive defaults), always pruning against the
    /// CUDA rule (1025): 256 points 1.49 s vs 1.72 s, 512 points 2.19 s vs 2.21 s, 1024 points
    /// (the easy real pair) 6.9 s vs 11.4 s. Always pruning also keeps results identical to the
    /// official CPU run. Set 1025 for the official CUDA behaviour.
    pub prune_min_points: usize,
    /// Largest similarity block, in bytes, that cross-attention and the assignment hold at once.
    /// The M×N similarity is computed in chunks of image-0 rows of at most this size, so
    /// memory does not grow with M×N (8192 × 8192 points fit the default 128 MiB binding
    /// limit). The default, 64 MiB, holds a 2048 × 2048 pair in one chunk; it is capped by the
    /// device's binding limit.
    pub similarity_chunk_bytes: u64,
    /// Largest single GPU buffer a batch ([`crate::Matcher::match_batch`]) may use: a batch
    /// that needs more is split into batches that fit, as is one above the device's binding
    /// limit, which caps this. The default, 256 MiB, holds 40 pairs of 1024 points (the
    /// tiled kernels at f32: their projections take 6 KiB per row of a side).
    pub batch_buffer_bytes: u64,
    /// Which kernels run the model: tiled ones for GPUs or the ones tuned for software Vulkan.
    /// Fixed when the [`crate::Matcher`] is built (a per-call value is ignored).
    pub kernels: KernelChoice,
    /// How the tiled kernels store their activations: [`Precision::F32`] (the default, the
    /// parity setting) or [`Precision::F16`] where the device has `SHADER_F16`. Fixed when the
    /// [`crate::Matcher`] is built; asking for f16 where it cannot run is an error.
    pub precision: Precision,
}

/// The storage precision of the tiled kernels' activations.
///
/// At [`Precision::F16`] the projections (q, k, v), the attention output, the message and
/// the update MLP's hidden layer are stored as f16, halving their memory traffic; every sum,
/// the online softmax, the LayerNorm statistics, the states (residual stream) and the whole
/// assignment head stay f32. Matches agree closely with the official f32 model but are not
/// identical (measured per fixture in `docs/BENCHMARKS.md`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// f32 everywhere: what the parity tests check against the official outputs.
    #[default]
    F32,
    /// f16 storage of the activations (the tiled kernels on a device with `SHADER_F16`).
    F16,
}

impl Precision {
    /// The name used by `--precision` and the bench JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
        }
    }

    /// Bytes of one stored activation.
    pub fn bytes(self) -> u32 {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f32" | "fp32" => Ok(Self::F32),
            "f16" | "fp16" => Ok(Self::F16),
            other => Err(format!("precision `{other}`: expected f32 or f16")),
        }
    }
}

/// The kernel set a [`crate::Matcher`] compiles (one engine of `src/matcher/engine/`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum KernelChoice {
    /// `LIGHTGLUE_KERNELS` (`tiled`, `per_point` or `auto`) when set; else
    /// [`KernelChoice::Tiled`] on GPUs that can run it and [`KernelChoice::PerPoint`] on CPU
    /// adapters.
    #[default]
    Auto,
    /// Workgroup-tiled products, FlashAttention-style attention and an assignment head
    /// without a similarity matrix, both images per dispatch (`shaders/matcher/tiled/`): what
    /// GPUs want. Alias `gpu`.
    Tiled,
    /// One invocation per point, one image at a time, register tiles without workgroup memory
    /// (`shaders/matcher/per_point/`): what software Vulkan (lavapipe) runs fastest, and the
    /// set that can trace the log-assignment. Alias `cpu`.
    PerPoint,
}

impl KernelChoice {
    /// The name used by `LIGHTGLUE_KERNELS`, `--kernels` and the bench JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Tiled => "tiled",
            Self::PerPoint => "per_point",
        }
    }
}

impl std::str::FromStr for KernelChoice {
    type Err = String;

    /// The names of [`KernelChoice::name`], `per-point`, and the older `gpu` and `cpu`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "tiled" | "gpu" => Ok(Self::Tiled),
            "per_point" | "per-point" | "cpu" => Ok(Self::PerPoint),
            other => Err(format!(
                "kernels `{other}`: expected tiled (alias gpu), per_point (alias cpu) or auto"
            )),
        }
    }
}

impl Default for MatcherConfig {
    fn default() -> Self {
        Self {
            n_layers: 9,
            depth_confidence: 0.95,
            width_confidence: 0.99,
            filter_threshold: 0.1,
            prune_min_points: 0,
            similarity_chunk_bytes: 64 << 20,
            batch_buffer_bytes: 256 << 20,
            kernels: KernelChoice::Auto,
            precision: Precision::F32,
        }
    }
}

impl MatcherConfig {
    /// The official settings with early exit and pruning off: every layer, every point.
    pub fn full() -> Self {
        Self {
            depth_confidence: -1.0,
            width_confidence: -1.0,
            ..Self::default()
        }
    }

    /// With at most `n` layers.
    pub fn with_n_layers(mut self, n: usize) -> Self {
        self.n_layers = n;
        self
    }

    /// With early exit at confidence `alpha` (negative: off).
    pub fn with_depth_confidence(mut self, alpha: f32) -> Self {
        self.depth_confidence = alpha;
        self
    }

    /// With pruning at `confidence` (negative: off).
    pub fn with_width_confidence(mut self, confidence: f32) -> Self {
        self.width_confidence = confidence;
        self
    }

    /// With the match threshold `tau`.
    pub fn with_filter_threshold(mut self, tau: f32) -> Self {
        self.filter_threshold = tau;
        self
    }

    /// Pruning only while an image has at least `n` points.
    pub fn with_prune_min_points(mut self, n: usize) -> Self {
        self.prune_min_points = n;
        self
    }

    /// With similarity chunks of at most `bytes`.
    pub fn with_similarity_chunk_bytes(mut self, bytes: u64) -> Self {
        self.similarity_chunk_bytes = bytes;
        self
    }

    /// With the kernel variant `kernels`.
    pub fn with_kernels(mut self, kernels: KernelChoice) -> Self {
        self.kernels = kernels;
        self
    }

    /// With the activations stored at `precision` (see [`Precision`]).
    pub fn with_precision(mut self, precision: Precision) -> Self {
        self.precision = precision;
        self
    }

    /// Whether early exit is on (official `do_early_stop`).
    pub fn early_exit(&self) -> bool {
        self.depth_confidence > 0.0
    }

    /// Whether pruning is on (official `do_point_pruning`).
    pub fn pruning(&self) -> bool {
        self.width_confidence > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::{KernelChoice, Precision};

    #[test]
    fn precisions_parse() {
        assert_eq!("f16".parse(), Ok(Precision::F16));
        assert_eq!(" FP32".parse(), Ok(Precision::F32));
        let e = "bf16".parse::<Precision>().unwrap_err();
        assert!(e.contains("f32 or f16"), "{e}");
        for p in [Precision::F32, Precision::F16] {
            assert_eq!(p.name().parse(), Ok(p));
        }
        assert_eq!(super::MatcherConfig::default().precision, Precision::F32);
    }

    #[test]
    fn kernel_choices_parse_as_the_environment_spells_them() {
        assert_eq!("gpu".parse(), Ok(KernelChoice::Tiled));
        assert_eq!(" CPU ".parse(), Ok(KernelChoice::PerPoint));
        assert_eq!("per-point".parse(), Ok(KernelChoice::PerPoint));
        assert_eq!("auto".parse(), Ok(KernelChoice::Auto));
        let e = "fast".parse::<KernelChoice>().unwrap_err();
        assert!(e.contains("(alias cpu) or auto"), "{e}");
        for k in [
            KernelChoice::Auto,
            KernelChoice::Tiled,
            KernelChoice::PerPoint,
        ] {
            assert_eq!(k.name().parse(), Ok(k));
        }
    }
}
