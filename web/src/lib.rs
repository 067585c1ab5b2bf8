//! The demo page's module (`web/index.html`): DISK, ALIKED or SuperPoint extraction and
//! LightGlue matching on the page's WebGPU device, with the crate's async API (a browser
//! cannot block). Built by `web/build.sh` with `wasm-bindgen --target web`.

use lightglue_wgpu::{
    extract, ContextOptions, ExtractOptions, Extractor, ExtractorKind, GpuContext, KernelChoice,
    Matcher, MatcherConfig, TensorFile, Weights,
};
use wasm_bindgen::prelude::*;
use web_time::Instant;

// The fixtures' pair loader the tests and benches share.
#[path = "../../tests/common/pair.rs"]
mod pair;

/// An extractor (DISK, ALIKED or SuperPoint) and the LightGlue trained for it on the page's
/// GPU, built once from the weights' bytes.
#[wasm_bindgen]
pub struct Demo {
    gpu: GpuContext,
    extractor: Box<dyn Extractor>,
    matcher: Matcher,
}

fn js(e: lightglue_wgpu::Error) -> JsError {
    JsError::new(&e.to_string())
}

#[wasm_bindgen]
impl Demo {
    /// Requests a WebGPU device and builds the extractor `extractor` (`disk`, `aliked-n16`,
    /// ...) and its matcher from safetensors bytes (F32 or F16). Fails with a message a person
    /// can act on when the browser has no WebGPU adapter or its limits are too small for the
    /// kernels. `kernels`: `auto` (tiled on GPUs, per-point on CPU adapters), `tiled` or
    /// `per_point`.
    pub async fn create(
        extractor: String,
        extractor_weights: Vec<u8>,
        matcher_weights: Vec<u8>,
        kernels: String,
    ) -> Result<Demo, JsError> {
        let kind: ExtractorKind = extractor.parse().map_err(js)?;
        let kernels: KernelChoice = kernels.parse().map_err(|e: String| JsError::new(&e))?;
        let gpu = GpuContext::new_async(ContextOptions::default())
            .await
            .map_err(|e| JsError::new(&format!("no WebGPU device: {e}")))?;
        let file = TensorFile::from_bytes(&extractor_weights, kind.name()).map_err(js)?;
        let extractor = extract::from_tensors(&gpu, kind, &file).map_err(js)?;
        let weights = Weights::from_bytes(&matcher_weights).map_err(js)?;
        let config = MatcherConfig::default().with_kernels(kernels);
        let matcher = Matcher::new(&gpu, &weights, config).map_err(js)?;
        // A kernel the browser's compiler rejected shows here, not at the first match.
        gpu.check_lost().map_err(js)?;
        Ok(Demo {
            gpu,
            extractor,
            matcher,
        })
    }

    /// Matches a matcher fixture's pair (`kpts0`, `desc0`, `size0`, ... of
    /// `tests/fixtures/*.safetensors`) `reps` times after one warm-up (`tests/web/bench.mjs`):
    /// JSON with the points, stop layer, matches and milliseconds of each run.
    pub async fn bench_pair(&self, fixture: Vec<u8>, reps: u32) -> Result<String, JsError> {
        let f = TensorFile::from_bytes(&fixture, "fixture").map_err(js)?;
        let p = pair::Pair::try_load(&f).map_err(js)?;
        let (f0, f1) = (p.features(0), p.features(1));
        let mut ms = Vec::new();
        let mut last = None;
        for _ in 0..=reps {
            let t = Instant::now();
            last = Some(
                self.matcher
                    .match_features_async(&f0, &f1)
                    .await
                    .map_err(js)?,
            );
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let m = last.expect("one run at least");
        Ok(serde_json::json!({
            "points": [p.kpts[0].len(), p.kpts[1].len()], "stop_layer": m.stop_layer,
            "matches": m.matches.len(), "warm_up_ms": ms[0], "ms": ms[1..],
        })
        .to_string())
    }

    /// What runs: the adapter and the matcher's kernel set, as JSON.
    pub fn describe(&self) -> String {
        let a = self.gpu.adapter();
        serde_json::json!({
            "adapter": a.name, "backend": format!("{:?}", a.backend),
            "device_type": format!("{:?}", a.device_type),
            "kernels": format!("{:?}", self.matcher.kernels()),
            "extractor": self.extractor.kind().name(),
            "max_storage_binding": self.gpu.limits().max_storage_buffer_binding_size,
        })
        .to_string()
    }

    /// Extracts up to `max_keypoints` from each image (row-major RGBA, as a canvas gives it)
    /// and matches them. JSON: keypoints of both images, matches (index pairs), scores, stop
    /// layer, and milliseconds per step.
    #[allow(clippy::too_many_arguments)]
    pub async fn run(
        &self,
        rgba0: Vec<u8>,
        w0: u32,
        h0: u32,
        rgba1: Vec<u8>,
        w1: u32,
        h1: u32,
        max_keypoints: u32,
    ) -> Result<String, JsError> {
        let options = ExtractOptions {
            max_keypoints: Some(max_keypoints as usize),
            resize: None,
            detection_threshold: None,
        };
        let mut ms = Vec::new();
        let mut features = Vec::new();
        for (rgba, w, h) in [(rgba0, w0, h0), (rgba1, w1, h1)] {
            let expected = w as usize * h as usize * 4;
            if rgba.len() != expected {
                return Err(JsError::new(&format!(
                    "an image of {w} × {h} needs {expected} RGBA bytes, got {}",
                    rgba.len()
                )));
            }
            let rgb: Vec<u8> = rgba
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect();
            let t = Instant::now();
            let f = self
                .extractor
                .extract_gpu_rgb8_async(&rgb, w, h, &options)
                .await
                .map_err(js)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            features.push(f);
        }
        // The features go to the matcher where they are; only the keypoints come back, for
        // the drawing.
        let t = Instant::now();
        let m = self
            .matcher
            .match_gpu_features_async(&features[0], &features[1])
            .await
            .map_err(js)?;
        let match_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut keypoints = Vec::new();
        for f in &features {
            keypoints.push(f.download_async(&self.gpu).await.map_err(js)?.keypoints);
        }
        Ok(serde_json::json!({
            "keypoints": keypoints,
            "matches": m.matches, "scores": m.scores, "stop_layer": m.stop_layer,
            "ms": {"extract0": ms[0], "extract1": ms[1], "match": match_ms},
        })
        .to_string())
    }
}
