#!/usr/bin/env python3
"""Joins the crate's bench (target/bench/matcher.json) and the official one
(target/bench/reference.json, tools/bench_reference.py) into one Markdown table, ours/theirs
per case and official variant. Ratios come only from runs on the same machine.

    python tools/bench_table.py [OURS.json] [THEIRS.json]
    python tools/bench_table.py --dir RESULTS [DONE]     # the GPU check's report (gpu_run.sh)

With --dir, RESULTS holds what tools/gpu_run.sh's steps wrote (logs and JSON), DONE each
step's outcome; the report has the device and driver, each step's outcome, the parity tests'
summaries, then the matcher table (ours beside the official on CUDA) and, where measured,
batches, frames, first-use compile times and the pipeline cache across two processes. Parts
whose results are missing are left out.
"""
import json
import re
import sys
from pathlib import Path


def load(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def matcher_table(ours, ref):
    """The ours/theirs rows; without the official run, ours alone."""
    print(f"ours: {ours['adapter']} ({ours['backend']}, {ours['driver']})")
    if ref is None:
        print("theirs: not measured")
        ref = {"cases": []}
    else:
        print(f"theirs: PyTorch {ref['torch']} on {ref['device']} ({ref.get('gpu') or ref['cpu']}), "
              f"{ref['threads']} threads")
    print()
    print("| case | points | adaptive | our kernels | dispatches/passes per layer | ours ms | ours GFLOP/s "
          "| stop (ours/theirs) | matches (ours/theirs) | theirs | theirs ms | ours/theirs |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for o in ours["cases"]:
        work = f"{o.get('dispatches_per_layer', '?')}/{o.get('passes_per_layer', '?')}"
        head = (f"| {o['case']} | {o['points'][0]}×{o['points'][1]} | {o['adaptive']} | "
                f"{o.get('kernels', 'cpu')} {o.get('precision', 'f32')} | {work} | {o['median_ms']:.1f} | "
                f"{o['gflops']:.2f} | ")
        theirs = [r for r in ref["cases"] if r["case"] == o["case"] and r["adaptive"] == o["adaptive"]]
        for r in theirs:
            print(f"{head}{o['stop_layer']}/{r['stop_layer']} | {o['matches']}/{r['matches']} | "
                  f"{r['variant']} | {r['median_ms']:.1f} | {o['median_ms'] / r['median_ms']:.2f} |")
        if not theirs:
            print(f"{head}{o['stop_layer']}/– | {o['matches']}/– | – | – | – |")
    print()
    for s in ours.get("sgemm_gflops", []):
        print(f"sgemm ceiling {s['shape']}: {s['gflops']:.2f} GFLOP/s")


def report(res: Path, done: Path | None):
    print("# GPU check (tools/gpu_run.sh)")
    print()
    gpu = (res / "gpu.log").read_text().strip() if (res / "gpu.log").is_file() else "not read"
    print("GPU (nvidia-smi):")
    print()
    print("```")
    print(gpu)
    print("```")
    for name in ("matcher.json", "first_use.json", "frame_disk.json", "matcher_batch.json"):
        j = load(res / name)
        if j and j.get("adapter"):
            print(f"\nVulkan adapter: {j['adapter']}, driver {j.get('driver', '?')}")
            break
    if done is not None and done.is_dir():
        print("\n| step | outcome |\n|---|---|")
        for f in sorted(done.iterdir(), key=lambda f: f.stat().st_mtime):
            print(f"| {f.name} | {f.read_text().strip()} |")

    print("\n## Parity on the GPU\n")
    for step in ("aliked_extract", "parity", "aliked_match"):
        log = res / f"{step}.log"
        if not log.is_file():
            continue
        text = log.read_text(errors="replace")
        lines = re.findall(r"^test result: .*$", text, re.M)
        lines += re.findall(r"^.*(?:the same; stop|FAILED|panicked).*$", text, re.M)
        print(f"- {step}: " + ("; ".join(dict.fromkeys(lines)) or "no summary (see its log)"))

    f16 = res / "f16_table.log"
    if f16.is_file():
        rows = re.findall(r"^\|.*\|$", f16.read_text(errors="replace"), re.M)
        # The test prints each row as it goes (stderr), then the table (stdout): the table.
        head = [i for i, r in enumerate(rows) if r.startswith("| fixture")]
        if head:
            print("\n## f16 activations against the official matches (tests/matcher.rs f16_agreement_table)\n")
            print("\n".join(rows[head[-1]:]))

    ours, ref = load(res / "matcher.json"), load(res / "reference.json")
    if ours:
        print("\n## Matcher: ours (Vulkan) beside the official PyTorch on CUDA\n")
        matcher_table(ours, ref)

    batch = load(res / "matcher_batch.json")
    if batch:
        print("\n## Batches (match_batch)\n")
        print("| case | points | kernels | B | pairs/s batched | pairs/s one at a time | identical pairs |")
        print("|---|---|---|---|---|---|---|")
        for b in batch["batches"]:
            print(f"| {b['case']} | {b['points']} | {b['kernels']} | {b['batch']} | "
                  f"{b['pairs_per_s']:.1f} | {b['pairs_per_s_one_at_a_time']:.1f} | {b.get('identical_pairs', '?')} |")

    frames = [(n, load(res / f"frame_{n}.json")) for n in ("disk", "aliked")]
    if any(f for _, f in frames):
        print("\n## Frames (benches/frame.rs), median / p95 ms\n")
        print("| extractor | keypoints | extract | match | draw | total | GPU busy | loop frames/s | stops |")
        print("|---|---|---|---|---|---|---|---|---|")
        for _, f in frames:
            for c in (f or {}).get("cases", []):
                st = c["stages"]

                def mp(k, st=st):
                    return f"{st[k]['median_ms']:.1f} / {st[k]['p95_ms']:.1f}" if k in st else "–"
                busy = c.get("gpu_busy_median_ms")
                print(f"| {c['extractor']} | {c['max_keypoints']} | {mp('extract')} | {mp('match')} | "
                      f"{mp('draw')} | {mp('total')} | {busy if busy is None else f'{busy:.1f}'} | "
                      f"{c['loop_fps']:.1f} | {c.get('stop_layers')} |")

    first = load(res / "first_use.json")
    if first:
        print("\n## First use: pipelines built and compiled, driver caches off\n")
        print("| what | pipelines | built in s | creating + compiling s |")
        print("|---|---|---|---|")
        for r in first["rows"]:
            n = sum(f["pipelines"] for f in r["families"])
            print(f"| {r['what']} | {n} | {r['built_s']:.2f} | {r['compile_s']:.2f} |")

    second = load(res / "second_process.json")
    if second:
        files = ", ".join(f"{k} ({v} bytes)" for k, v in second["cache_files"].items()) or "none"
        print("\n## Pipeline cache across processes (NVIDIA's shader cache off)\n")
        print(f"{second['test']}: first process {second['first_s']:.2f} s (empty cache folder), "
              f"second {second['second_s']:.2f} s (reading it); cache file: {files}")


def main(argv):
    if len(argv) >= 3 and argv[1] == "--dir":
        report(Path(argv[2]), Path(argv[3]) if len(argv) > 3 else None)
        return 0
    ours = load(argv[1] if len(argv) > 1 else "target/bench/matcher.json")
    ref = load(argv[2] if len(argv) > 2 else "target/bench/reference.json")
    if ours is None:
        print("bench_table: no matcher.json (run cargo bench --bench matcher)", file=sys.stderr)
        return 1
    matcher_table(ours, ref)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
