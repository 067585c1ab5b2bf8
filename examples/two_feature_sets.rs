//! Two feature sets matched with LightGlue: keypoints and descriptors of your own in, matches
//! out.
//!
//! ```sh
//! cargo run --release --example two_feature_sets -- A.safetensors B.safetensors
//! ```
//!
//! Each file holds `keypoints` (f32 [N, 2], pixels), `descriptors` (f32 [N, 128], DISK) and
//! `image_size` (f32 [2]), as `lightglue pairs --features DIR` writes them. Features from
//! elsewhere need only slices: `Features::new(&keypoints, &descriptors, [width, height])`.

use lightglue_wgpu::{GpuContext, ImageFeatures, Matcher, MatcherConfig, Weights};

fn main() -> lightglue_wgpu::Result<()> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    let [a, b] = paths.as_slice() else {
        eprintln!("usage: two_feature_sets A.safetensors B.safetensors");
        std::process::exit(2);
    };
    let (a, b) = (ImageFeatures::read(a)?, ImageFeatures::read(b)?);

    let gpu = GpuContext::new()?;
    // The released DISK LightGlue, from the weights cache (downloaded once).
    let matcher = Matcher::new(&gpu, &Weights::disk()?, MatcherConfig::default())?;
    let m = matcher.match_features(&a.features(), &b.features())?;

    println!(
        "{} matches between {} and {} keypoints, stopped after layer {}",
        m.matches.len(),
        a.keypoints.len(),
        b.keypoints.len(),
        m.stop_layer
    );
    for (&[i, j], score) in m.matches.iter().zip(&m.scores).take(5) {
        println!(
            "  {:?} -> {:?} ({score:.2})",
            a.keypoints[i as usize], b.keypoints[j as usize]
        );
    }
    Ok(())
}
