// The matcher in the browser (headless Chromium's WebGPU: SwiftShader without a GPU) on the
// small fixtures, both kernel sets, and the demo page's load-to-first-match time; beside the
// same fixtures on lavapipe from `cargo bench --bench fixtures`. Writes
// target/bench/browser.json.
//
//   bash web/build.sh && node tests/web/bench.mjs [reps]
import fs from "node:fs";
import path from "node:path";
import { launch, load, root, serve } from "./serve.mjs";

const reps = Number(process.argv[2] || 3);
const fixtures = ["disk_synth_tiny_32", "disk_synth_easy_256", "disk_synth_hard_256"];
const [server, base] = await serve();
const browser = await launch();
const out = { reps, cases: [], page: [] };
try {
  for (const kernels of ["tiled", "per_point"]) {
    const page = await (await browser.newContext()).newPage();
    const { r, seconds } = await load(page, `${base}/web/?size=320&keypoints=256&kernels=${kernels}`);
    if (r.error) throw new Error(r.error);
    out.page.push({ kernels, load_s: seconds, load_to_first_match_ms: r.load_to_first_match_ms,
      extract_ms: [r.ms.extract0, r.ms.extract1], match_ms: r.ms.match, device_type: r.device_type });
    console.log(`page, ${kernels}: load to first match ${(r.load_to_first_match_ms / 1e3).toFixed(1)} s ` +
      `(extract ${r.ms.extract0.toFixed(0)} + ${r.ms.extract1.toFixed(0)} ms, match ${r.ms.match.toFixed(0)} ms)`);
    for (const name of fixtures) {
      const got = JSON.parse(await page.evaluate(async ([name, reps]) => {
        const bytes = new Uint8Array(await (await fetch(`../tests/fixtures/${name}.safetensors`)).arrayBuffer());
        return window.lightglueDemo.bench_pair(bytes, reps);
      }, [name, reps]));
      const sorted = [...got.ms].sort((a, b) => a - b);
      const median = sorted[Math.floor(sorted.length / 2)];
      out.cases.push({ fixture: name, kernels, ...got, median_ms: median });
      console.log(`${name} ${kernels}: ${got.points.join("×")} points, stop ${got.stop_layer}, ` +
        `${got.matches} matches, median ${median.toFixed(0)} ms of ${reps} (warm-up ${got.warm_up_ms.toFixed(0)} ms)`);
    }
  }
} finally {
  await browser.close();
  server.close();
}
fs.mkdirSync(path.join(root, "target/bench"), { recursive: true });
fs.writeFileSync(path.join(root, "target/bench/browser.json"), JSON.stringify(out, null, 1));
