//! The adaptive-depth and adaptive-width rules (paper 3.3, eq. 10, 12, 13), as pure functions
//! of counts and thresholds. The GPU only counts; these decide.

use super::config::MatcherConfig;

/// λ_ℓ = 0.8 + 0.1·exp(−4ℓ/L), clipped to `[0, 1]` (paper eq. 12; lightglue.py
/// `confidence_threshold`), as the f32 the official buffer holds.
pub fn confidence_threshold(layer: usize, n_layers: usize) -> f32 {
    let t = 0.8 + 0.1 * (-4.0 * layer as f64 / n_layers as f64).exp();
    t.clamp(0.0, 1.0) as f32
}

/// Whether to stop after `layer` (paper eq. 10; lightglue.py `check_if_stop`).
///
/// `unconfident` counts the surviving points with c < λ_ℓ in both images; `total` is M + N,
/// the original counts, so points pruned earlier count as confident, as in the official code.
/// Never stops after the last layer (there is nothing left to skip).
pub fn should_exit(cfg: &MatcherConfig, layer: usize, unconfident: u32, total: u32) -> bool {
    if !cfg.early_exit() || layer + 1 >= cfg.n_layers || total == 0 {
        return false;
    }
    let ratio = 1.0 - unconfident as f32 / total as f32;
    ratio > cfg.depth_confidence
}

/// Whether to prune an image of `points` survivors after `layer` (lightglue.py `_forward`:
/// pruning on, not after the last layer, and at least `prune_min_points` points).
pub fn should_prune(cfg: &MatcherConfig, layer: usize, points: u32) -> bool {
    cfg.pruning() && layer + 1 < cfg.n_layers && points as usize >= cfg.prune_min_points
}

/// σ(matchability) must exceed this for a point to be kept (1 − width_confidence), as f32.
///
/// The official code subtracts in Python doubles (1 − 0.99 = 0.010000000000000009) and
/// compares in f32 (0.01); going through the shortest decimal form of the f32 setting gives
/// the same value rather than 1 − 0.99f32 = 0.0099999905.
pub fn keep_threshold(cfg: &MatcherConfig) -> f32 {
    let w: f64 = cfg
        .width_confidence
        .to_string()
        .parse()
        .unwrap_or(cfg.width_confidence as f64);
    (1.0 - w) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_decay_as_in_the_paper() {
        let want = [
            0.9, 0.864118, 0.841111, 0.826360, 0.816901, 0.810837, 0.806948, 0.804455, 0.802857,
        ];
        for (l, w) in want.iter().enumerate() {
            assert!((confidence_threshold(l, 9) - w).abs() < 1e-6, "layer {l}");
        }
    }

    #[test]
    fn exit_counts_pruned_points_as_confident() {
        let cfg = MatcherConfig::default();
        // 100 + 100 points, 9 unconfident survivors: 95.5 % confident > 95 %.
        assert!(should_exit(&cfg, 0, 9, 200));
        // 10 unconfident: exactly 95 %, not more.
        assert!(!should_exit(&cfg, 0, 10, 200));
        // Never after the last layer, never when disabled.
        assert!(!should_exit(&cfg, 8, 0, 200));
        assert!(!should_exit(&MatcherConfig::full(), 0, 0, 200));
    }

    #[test]
    fn pruning_respects_settings() {
        let cfg = MatcherConfig::default();
        assert!(should_prune(&cfg, 0, 1));
        assert!(!should_prune(&cfg, 8, 100));
        let cuda = MatcherConfig {
            prune_min_points: 1025,
            ..cfg.clone()
        };
        assert!(!should_prune(&cuda, 0, 1024));
        assert!(should_prune(&cuda, 0, 1025));
        assert!(!should_prune(&MatcherConfig::full(), 0, 5000));
        assert_eq!(keep_threshold(&cfg), 0.01f32);
    }
}
