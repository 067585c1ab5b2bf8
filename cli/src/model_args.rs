//! The extraction and matching options of `match` and `pairs`, shared.

use std::path::PathBuf;

use lightglue_wgpu::io::image::LoadOptions;
use lightglue_wgpu::io::report::ConfigReport;
use lightglue_wgpu::pipeline::PipelineConfig;
use lightglue_wgpu::weights::pretrained::Pretrained;
use lightglue_wgpu::{ExtractOptions, ExtractorKind, KernelChoice, MatcherConfig, Precision};

use crate::BadInput;

/// A refusal of the library's as [`BadInput`] (exit status 2), without its "invalid input"
/// prefix.
pub fn bad_input(e: lightglue_wgpu::Error) -> BadInput {
    match e {
        lightglue_wgpu::Error::InvalidInput(m) => BadInput(m),
        e => BadInput(e.to_string()),
    }
}

/// `--extractor NAME`: one of [`ExtractorKind::ALL`]'s names (any case), listed in the help
/// and in the error of an unknown one.
pub fn extractor_parser() -> impl clap::builder::TypedValueParser<Value = ExtractorKind> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(ExtractorKind::ALL.map(|k| k.name()))
        .map(|name| name.parse::<ExtractorKind>().expect("a listed name"))
}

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
    /// Matcher kernels: `tiled` (for GPUs), `per_point` (tuned for software Vulkan) or `auto`
    /// (`LIGHTGLUE_KERNELS` when set, else by adapter); `gpu` and `cpu` are older names of
    /// the first two.
    #[arg(long, default_value = "auto")]
    pub kernels: KernelChoice,
    /// Storage of the tiled kernels' activations: `f32` (the official model's results) or
    /// `f16` (half the activation traffic, close but not identical matches; needs the tiled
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
    /// The extractor; the matcher follows it: disk_lightglue for DISK, aliked_lightglue for
    /// every ALIKED model (none for aliked-t16, whose descriptors are 64-D).
    #[arg(long, value_name = "NAME", default_value = "disk", ignore_case = true, value_parser = extractor_parser())]
    pub extractor: ExtractorKind,
    /// Keypoints per image at most (the strongest).
    #[arg(long, default_value_t = 2048)]
    pub max_keypoints: usize,
    /// Long side of the images as the extractor sees them (kornia's antialiased resize); 0
    /// keeps the images' size.
    #[arg(long, default_value_t = 1024)]
    pub resize: u32,
    /// Keypoints need a score above this (default: the extractor's, 0 for DISK's heatmap
    /// logits, 0.2 for ALIKED's scores).
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub detection_threshold: Option<f32>,
    #[command(flatten)]
    pub matcher: MatcherArgs,
    /// Use the pixels as stored, ignoring the EXIF orientation.
    #[arg(long)]
    pub ignore_exif: bool,
    /// Folder with the extractor's weights (disk_depth.safetensors; aliked_n16.safetensors
    /// for aliked-n16, and so on) and its matcher's (disk_lightglue.safetensors or
    /// aliked_lightglue.safetensors); default: the weights cache, filled on first use.
    #[arg(long)]
    pub weights_dir: Option<PathBuf>,
}

impl ModelArgs {
    /// The extractor's settings.
    pub fn extract(&self) -> ExtractOptions {
        ExtractOptions {
            max_keypoints: Some(self.max_keypoints),
            resize: (self.resize > 0).then_some(self.resize),
            detection_threshold: self.detection_threshold,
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

    /// The extractor's weights file and its matcher's ([`ModelArgs::weights_file`]).
    pub fn weights_files(&self) -> lightglue_wgpu::Result<(PathBuf, PathBuf)> {
        Ok((
            self.weights_file(self.extractor.weights())?,
            self.weights_file(self.extractor.matcher_weights())?,
        ))
    }

    /// The pipeline's settings, refused ([`BadInput`]: exit status 2) when the released
    /// weights cannot run them ([`PipelineConfig::check`]: aliked-t16, a bad threshold).
    pub fn pipeline(&self) -> anyhow::Result<PipelineConfig> {
        let config = PipelineConfig {
            extractor: self.extractor,
            extract: self.extract(),
            matcher: self.matcher.config(),
            load: self.load(),
        };
        config.check().map_err(bad_input)?;
        Ok(config)
    }

    /// The settings as the JSON reports give them.
    pub fn report(&self, config: &PipelineConfig) -> ConfigReport {
        ConfigReport {
            extractor: Some(config.extractor.name().to_string()),
            max_keypoints: Some(self.max_keypoints),
            resize: Some(config.extract.resize),
            detection_threshold: Some(config.detection_threshold()),
            exif_orientation: Some(!self.ignore_exif),
            ..ConfigReport::from_matcher(&config.matcher)
        }
    }
}
