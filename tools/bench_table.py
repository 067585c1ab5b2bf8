#!/usr/bin/env python3
"""Joins the crate's bench (target/bench/matcher.json) and the official one
(target/bench/reference.json, tools/bench_reference.py) into one Markdown table, ours/theirs
per case and official variant. Ratios come only from runs on the same machine.

    python tools/bench_table.py [OURS.json] [THEIRS.json]
"""
import json
import sys

ours_path = sys.argv[1] if len(sys.argv) > 1 else "target/bench/matcher.json"
ref_path = sys.argv[2] if len(sys.argv) > 2 else "target/bench/reference.json"
ours = json.load(open(ours_path))
ref = json.load(open(ref_path))
print(f"ours: {ours['adapter']} ({ours['backend']}, {ours['driver']})")
print(f"theirs: PyTorch {ref['torch']} on {ref['device']} ({ref.get('gpu') or ref['cpu']}), "
      f"{ref['threads']} threads")
print()
print("| case | points | adaptive | our kernels | dispatches/passes per layer | ours ms | ours GFLOP/s "
      "| stop (ours/theirs) | matches (ours/theirs) | theirs | theirs ms | ours/theirs |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for o in ours["cases"]:
    for r in ref["cases"]:
        if r["case"] == o["case"] and r["adaptive"] == o["adaptive"]:
            work = f"{o.get('dispatches_per_layer', '?')}/{o.get('passes_per_layer', '?')}"
            print(f"| {o['case']} | {o['points'][0]}×{o['points'][1]} | {o['adaptive']} | "
                  f"{o.get('kernels', 'cpu')} {o.get('precision', 'f32')} | {work} | {o['median_ms']:.1f} | "
                  f"{o['gflops']:.2f} | {o['stop_layer']}/{r['stop_layer']} | {o['matches']}/{r['matches']} | "
                  f"{r['variant']} | {r['median_ms']:.1f} | {o['median_ms'] / r['median_ms']:.2f} |")
print()
for s in ours.get("sgemm_gflops", []):
    print(f"sgemm ceiling {s['shape']}: {s['gflops']:.2f} GFLOP/s")
