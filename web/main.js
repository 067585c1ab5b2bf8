// The demo page: fetch the module and the weights (kept in the browser's Cache Storage after
// the first visit), extract and match two images on the page's WebGPU device, draw the
// matches. URL parameters: size (long side the images are scaled to, default 640),
// keypoints (default 1024), extractor (disk, aliked-n16, aliked-n32, superpoint, ...), kernels (auto,
// tiled or per_point), image0 / image1 (URLs; default the bundled pair).
import init, { Demo } from "./pkg/lightglue_web.js";

const params = new URLSearchParams(location.search);
const SIZE = Number(params.get("size") || 640);
const KEYPOINTS = Number(params.get("keypoints") || 1024);
const KERNELS = params.get("kernels") || "auto";
const EXTRACTOR = params.get("extractor") || "disk";
const IMAGES = [
  params.get("image0") || "../assets/DSC_0410.JPG",
  params.get("image1") || "../assets/DSC_0411.JPG",
];
// The extractor's weights and its matcher's, as web/build.sh writes them: DISK's as F16 (the
// same matches at half the download), ALIKED's and SuperPoint's as F32 (F16 moves some of
// ALIKED's keypoints; SuperPoint's are there when the weights cache had them).
const WEIGHTS = EXTRACTOR === "disk"
  ? ["weights/disk_depth.f16.safetensors", "weights/disk_lightglue.f16.safetensors"]
  : EXTRACTOR === "superpoint"
  ? ["weights/superpoint.f32.safetensors", "weights/superpoint_lightglue.f32.safetensors"]
  : [`weights/${EXTRACTOR.replace("-", "_")}.f32.safetensors`, "weights/aliked_lightglue.f32.safetensors"];

const status = document.getElementById("status");
const canvas = document.getElementById("view");
const say = (text, error = false) => {
  status.textContent = text;
  status.className = error ? "error" : "";
};
// For the page test (tests/web/page.mjs) and anyone scripting the page.
const finish = (state, result) => {
  window.lightglue = result;
  document.body.dataset.state = state;
};

async function cached(url) {
  const cache = "caches" in self ? await caches.open("lightglue-wgpu-weights") : null;
  let response = cache && (await cache.match(url));
  const fromCache = !!response;
  if (!response) {
    response = await fetch(url);
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status} (run web/build.sh)`);
    if (cache) await cache.put(url, response.clone());
  }
  return { bytes: new Uint8Array(await response.arrayBuffer()), fromCache };
}

// RGBA pixels of an image scaled so that its long side is SIZE.
async function pixels(blob) {
  const bitmap = await createImageBitmap(blob);
  const scale = SIZE / Math.max(bitmap.width, bitmap.height);
  const w = Math.round(bitmap.width * scale), h = Math.round(bitmap.height * scale);
  const c = new OffscreenCanvas(w, h);
  const g = c.getContext("2d");
  g.drawImage(bitmap, 0, 0, w, h);
  return { bitmap, w, h, rgba: g.getImageData(0, 0, w, h).data };
}

function draw(images, r) {
  const gap = 8;
  canvas.width = images[0].w + gap + images[1].w;
  canvas.height = Math.max(images[0].h, images[1].h);
  const g = canvas.getContext("2d");
  g.fillStyle = "#000";
  g.fillRect(0, 0, canvas.width, canvas.height);
  const dx = [0, images[0].w + gap];
  images.forEach((im, i) => g.drawImage(im.bitmap, dx[i], 0, im.w, im.h));
  g.fillStyle = "rgba(0, 200, 255, 0.8)";
  r.keypoints.forEach((kps, i) => kps.forEach(([x, y]) => g.fillRect(dx[i] + x - 1, y - 1, 2, 2)));
  g.lineWidth = 1;
  let drawn = 0;
  r.matches.forEach(([i, j], k) => {
    const [x0, y0] = r.keypoints[0][i], [x1, y1] = r.keypoints[1][j];
    // Green for confident matches, towards red for weaker ones.
    const s = Math.min(1, Math.max(0, r.scores[k]));
    g.strokeStyle = `rgb(${Math.round(255 * (1 - s))}, ${Math.round(255 * s)}, 0)`;
    g.beginPath();
    g.moveTo(x0, y0);
    g.lineTo(dx[1] + x1, y1);
    g.stroke();
    drawn++;
  });
  return drawn;
}

let demo = null;
async function match(blobs, loaded) {
  say("Extracting and matching…");
  const images = await Promise.all(blobs.map(pixels));
  const t = performance.now();
  const r = JSON.parse(await demo.run(images[0].rgba, images[0].w, images[0].h,
                                      images[1].rgba, images[1].w, images[1].h, KEYPOINTS));
  r.wall_ms = performance.now() - t;
  r.drawn = draw(images, r);
  r.sizes = images.map((im) => [im.w, im.h]);
  r.load_to_first_match_ms = loaded ? performance.now() - loaded : null;
  const info = JSON.parse(demo.describe());
  say(`${info.extractor}: ${r.keypoints[0].length} + ${r.keypoints[1].length} keypoints, ${r.matches.length} matches, ` +
      `stop layer ${r.stop_layer} of 9\n` +
      `extract ${r.ms.extract0.toFixed(0)} + ${r.ms.extract1.toFixed(0)} ms, match ${r.ms.match.toFixed(0)} ms ` +
      `(${r.sizes.map((s) => s.join("×")).join(", ")}) on ${info.adapter || "the browser's adapter"} ` +
      `(${info.device_type}, ${info.kernels} kernels)`);
  return { ...r, ...info };
}

async function main() {
  const started = performance.now();
  if (!("gpu" in navigator)) {
    throw new Error("This browser has no WebGPU (navigator.gpu is missing). Use a recent " +
      "Chrome, Edge or Safari; in Chromium without a GPU, start it with --enable-unsafe-webgpu.");
  }
  const adapter = await navigator.gpu.requestAdapter();
  if (!adapter) throw new Error("WebGPU is there but offers no adapter (a blocklisted GPU or driver?).");
  say("Loading the module and the weights…");
  const [, disk, lightglue] = await Promise.all([init(), cached(WEIGHTS[0]), cached(WEIGHTS[1])]);
  say("Compiling the GPU kernels…");
  demo = await Demo.create(EXTRACTOR, disk.bytes, lightglue.bytes, KERNELS);
  window.lightglueDemo = demo; // for tests/web/bench.mjs
  const blobs = await Promise.all(IMAGES.map(async (u) => {
    const r = await fetch(u);
    if (!r.ok) throw new Error(`${u}: HTTP ${r.status}`);
    return r.blob();
  }));
  const result = await match(blobs, started);
  result.weights_from_cache = disk.fromCache && lightglue.fromCache;
  result.weights_bytes = disk.bytes.length + lightglue.bytes.length;
  finish("done", result);
  document.getElementById("run").onclick = async () => {
    const files = [0, 1].map((i) => document.getElementById(`file${i}`).files[0]);
    if (!files[0] || !files[1]) return say("Pick two images first.", true);
    try {
      finish("done", await match(files, null));
    } catch (e) {
      say(String(e.message || e), true);
    }
  };
}

main().catch((e) => {
  say(String(e.message || e), true);
  finish("error", { error: String(e.message || e) });
});
