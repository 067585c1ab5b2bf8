// What the page test and the browser bench share: a static server of the repository's root
// (any static server serves the page; this one is the scripts' own) and Debian's Chromium
// driven by playwright-core.
import http from "node:http";
import fs from "node:fs";
import path from "node:path";
import { fileURLToPath, pathToFileURL } from "node:url";

export const root = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "../..");
// npm's playwright-core, installed by tools/web_test.sh under target/ (built things live
// there, not beside the tests).
const playwright = process.env.PLAYWRIGHT_CORE ||
  path.join(root, "target/web/node/node_modules/playwright-core/index.mjs");
const { chromium } = await import(pathToFileURL(playwright).href);
const types = { ".html": "text/html", ".js": "text/javascript", ".wasm": "application/wasm",
  ".JPG": "image/jpeg", ".jpg": "image/jpeg", ".png": "image/png" };

/// Serves the repository's root on a free port; resolves to [server, base URL].
export async function serve() {
  const server = http.createServer((req, res) => {
    let file = path.join(root, decodeURIComponent(new URL(req.url, "http://x").pathname));
    if (fs.existsSync(file) && fs.statSync(file).isDirectory()) file = path.join(file, "index.html");
    if (!file.startsWith(root) || !fs.existsSync(file)) {
      res.statusCode = 404;
      return res.end("not found");
    }
    res.setHeader("Content-Type", types[path.extname(file)] || "application/octet-stream");
    fs.createReadStream(file).pipe(res);
  });
  await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
  return [server, `http://127.0.0.1:${server.address().port}`];
}

// Without the background-networking flags Chromium's connections to Google's hosts are
// refused, many at a time, on machines without a network.
export const quiet = ["--no-sandbox", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync"];

/// Headless Chromium, with WebGPU (SwiftShader where there is no GPU) unless `webgpu` is false.
export function launch(webgpu = true) {
  const executablePath = process.env.CHROMIUM || "/usr/bin/chromium";
  const args = [...quiet, webgpu ? "--enable-unsafe-webgpu" : "--disable-webgpu"];
  return chromium.launch({ executablePath, args, headless: true });
}

/// Loads `url` and waits for the demo page to finish (its `data-state`); its result.
export async function load(page, url, timeout = 600000) {
  const t = Date.now();
  await page.goto(url);
  await page.waitForFunction(() => document.body.dataset.state, null, { timeout });
  return { r: await page.evaluate(() => window.lightglue), seconds: (Date.now() - t) / 1e3 };
}
