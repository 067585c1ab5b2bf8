// The demo page in headless Chromium (Debian's, driven by playwright-core): it loads on the
// bundled pair at a small size, reports keypoints, matches and a stop layer, draws every match
// it reports, and a second load takes the weights from the browser's cache; a browser without
// WebGPU gets a message, not a hang. Saves target/web/page.png.
//
//   node tests/web/page.mjs          (tools/web_test.sh installs playwright-core and runs it)
import fs from "node:fs";
import path from "node:path";
import { launch, load as loadPage, root, serve } from "./serve.mjs";

const [server, base] = await serve();
const url = `${base}/web/?size=320&keypoints=256`;

const fail = (msg) => { console.error(`page test: ${msg}`); process.exitCode = 1; };
const browser = await launch();
try {
  const context = await browser.newContext({ viewport: { width: 900, height: 700 } });
  const page = await context.newPage();
  page.on("console", (m) => console.log(`  [page] ${m.text()}`));
  const load = () => loadPage(page, url);
  const first = await load();
  const r = first.r;
  if (r.error) throw new Error(`the page reported: ${r.error}`);
  const [n0, n1] = r.keypoints.map((k) => k.length);
  console.log(`first load ${first.seconds.toFixed(1)} s: ${n0} + ${n1} keypoints, ` +
    `${r.matches.length} matches, stop ${r.stop_layer}, extract ${r.ms.extract0.toFixed(0)} + ` +
    `${r.ms.extract1.toFixed(0)} ms, match ${r.ms.match.toFixed(0)} ms, on ${r.adapter} ` +
    `(${r.device_type}, ${r.kernels}); load to first match ${r.load_to_first_match_ms.toFixed(0)} ms`);
  if (n0 !== 256 || n1 !== 256) fail(`expected 256 keypoints per image, got ${n0} and ${n1}`);
  // The bundled pair is an easy one: most keypoints match.
  if (r.matches.length < 100) fail(`only ${r.matches.length} matches`);
  if (!(r.stop_layer >= 1 && r.stop_layer <= 9)) fail(`stop layer ${r.stop_layer}`);
  if (r.drawn !== r.matches.length) fail(`${r.drawn} lines drawn for ${r.matches.length} matches`);
  const text = await page.textContent("#status");
  if (!text.includes(`${r.matches.length} matches`) || !text.includes(`stop layer ${r.stop_layer}`))
    fail(`the status line does not report them: ${text}`);
  // Matches are drawn: the canvas has the match colours along the first match's line.
  const hit = await page.evaluate(() => {
    const r = window.lightglue, c = document.getElementById("view"), g = c.getContext("2d");
    const [i, j] = r.matches[0], [x0, y0] = r.keypoints[0][i], [x1, y1] = r.keypoints[1][j];
    const dx = r.sizes[0][0] + 8, t = 0.5;
    const p = g.getImageData(Math.round(x0 + (dx + x1 - x0) * t), Math.round(y0 + (y1 - y0) * t), 1, 1).data;
    return p[1] > 100 && p[2] < 60; // green or yellow-green, no blue
  });
  if (!hit) fail("no match line where the first match is");
  fs.mkdirSync(path.join(root, "target/web"), { recursive: true });
  await page.screenshot({ path: path.join(root, "target/web/page.png") });
  fs.writeFileSync(path.join(root, "target/web/page.json"), JSON.stringify({
    first_load_s: first.seconds, ...r, keypoints: undefined, matches: r.matches.length,
    scores: undefined }, null, 1));
  const second = await load();
  console.log(`second load ${second.seconds.toFixed(1)} s, weights from the cache: ` +
    `${second.r.weights_from_cache}; ${second.r.matches.length} matches`);
  if (!second.r.weights_from_cache) fail("the weights were fetched again");
  if (second.r.matches.length !== r.matches.length) fail("a second load matched differently");
  await context.close();

  // ALIKED-n16 and its LightGlue, the page's other extractor.
  const ctx2 = await browser.newContext();
  const { r: a, seconds } = await loadPage(await ctx2.newPage(), url + "&extractor=aliked-n16");
  if (a.error) throw new Error(`the page reported, with ALIKED: ${a.error}`);
  console.log(`aliked-n16 load ${seconds.toFixed(1)} s: ${a.keypoints.map((k) => k.length).join(" + ")} ` +
    `keypoints, ${a.matches.length} matches, stop ${a.stop_layer}`);
  if (a.extractor !== "aliked-n16") fail(`extractor ${a.extractor}`);
  if (a.matches.length < 100 || a.drawn !== a.matches.length) fail(`ALIKED: ${a.matches.length} matches, ${a.drawn} drawn`);
  await ctx2.close();

  // Without WebGPU: a message, not a hang.
  const plain = await launch(false);
  const p2 = await plain.newPage();
  await p2.goto(url);
  await p2.waitForFunction(() => document.body.dataset.state, null, { timeout: 60000 });
  const msg = await p2.textContent("#status");
  console.log(`without WebGPU: ${msg}`);
  if (!/WebGPU/.test(msg) || (await p2.evaluate(() => document.body.dataset.state)) !== "error")
    fail(`without WebGPU the page said: ${msg}`);
  await plain.close();
} catch (e) {
  fail(e.stack || String(e));
} finally {
  await browser.close();
  server.close();
}
