//! The extraction and matching options of `match` and `pairs`, shared.

use std::path::PathBuf;

use lightglue_wgpu::io::image::LoadOptions;
use lightglue_wgpu::io::report::ConfigReport;
use lightglue_wgpu::pipeline::PipelineConfig;
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{DiskConfig, KernelChoice, MatcherConfig, Precision};

/// The matcher's settings (`match-features` has only these).
#[derive(clap::Args, Debug)]
pub struct MatcherArgs {
    /// Early exit when this fraction of points is confident (the paper's α); negative
    /// disables early exit.
    #[arg(long, default_value_t = 0.95, allow_negative_numbers = true)]
    pub depth_confidence: f32,
    /// Point pruning confidence; negative disables pruning.
    #[arg(long, default_value_t = 0.99, allow_negative_numbers = true)]
    pub width_confidence: f32,
    /// Matches need a score above this.
    #[arg(long, default_value_t = 0.1)]
    pub filter_threshold: f32,
    /// Matcher kernels: `gpu` (tiled, for GPUs), `cpu` (tuned for software Vulkan) or `auto`
    /// (`LIGHTGLUE_KERNELS` when set, else by adapter).
    #[arg(long, default_value = "auto")]
    pub kernels: KernelChoice,
    /// Storage of the gpu kernels' activations: `f32` (the official model's results) or
    /// `f16` (half the activation traffic, close but not identical matches; needs the gpu
    /// kernels and SHADER_F16).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
}

impl MatcherArgs {
    /// The matcher's settings.
    pub fn config(&self) -> MatcherConfig {
        MatcherConfig::default()
            .with_depth_confidence(self.depth_confidence)
            .with_width_confidence(self.width_confidence)
            .with_filter_threshold(self.filter_threshold)
            .with_kernels(self.kernels)
            .with_precision(self.precision)
    }
}

/// Extraction and matching settings, and where the weights are.
#[derive(clap::Args, Debug)]
pub struct ModelArgs {
    /// DISK keypoints per image at most.
    #[arg(long, default_value_t = 2048)]
    pub max_keypoints: usize,
    /// Long side of the images as DISK sees them (kornia's antialiased resize); 0 keeps
    /// the images' size.
    #[arg(long, default_value_t = 1024)]
    pub resize: u32,
    #[command(flatten)]
    pub matcher: MatcherArgs,
    /// Use the pixels as stored, ignoring the EXIF orientation.
    #[arg(long)]
    pub ignore_exif: bool,
    /// Folder with disk_depth.safetensors and disk_lightglue.safetensors (default: the
    /// weights cache, filled by tools/fetch_weights.sh or downloaded on first use).
    #[arg(long)]
    pub weights_dir: Option<PathBuf>,
}

impl ModelArgs {
    /// The extractor's settings.
    pub fn disk(&self) -> DiskConfig {
        DiskConfig {
            max_keypoints: Some(self.max_keypoints),
            resize: (self.resize > 0).then_some(self.resize),
            ..DiskConfig::default()
        }
    }

    /// How the images are read.
    pub fn load(&self) -> LoadOptions {
        if self.ignore_exif {
            LoadOptions::ignore_exif()
        } else {
            LoadOptions::default()
        }
    }

    /// The released file `p`: in `--weights-dir` when given, else from the weights cache
    /// (downloaded first when missing there).
    pub fn weights_file(&self, p: Pretrained) -> lightglue_wgpu::Result<PathBuf> {
        match &self.weights_dir {
            Some(d) => Ok(d.join(p.cache_name())),
            None => p.path(),
        }
    }

    /// The pipeline's settings.
    pub fn pipeline(&self) -> PipelineConfig {
        PipelineConfig {
            disk: self.disk(),
            matcher: self.matcher.config(),
            load: self.load(),
        }
    }

    /// The settings as the JSON reports give them.
    pub fn report(&self, config: &PipelineConfig) -> ConfigReport {
        ConfigReport {
            max_keypoints: Some(self.max_keypoints),
            resize: Some(config.disk.resize),
            exif_orientation: Some(!self.ignore_exif),
            ..ConfigReport::from_matcher(&config.matcher)
        }
    }
}
