#!/usr/bin/env python3
"""The GPU check's pack, cut into device calls that each fit what travels, and put back
together on the GPU machine.

Every call to the device sends the tracked tree and what it carries, at most 64 MiB. The pack
(binaries, the exact released weights as byte planes, the official sources) is larger than
one call can hold, so `split` cuts it, in order, into as few calls as keep each call (the
tracked tree + its parts) within LIMIT MiB while the tracked tree is within its BUDGET, and
at most MAX (the device time holds so many), balanced so every call has the same room; a file
may be cut across two calls. The calls run
back to back on one warm machine: `unpack` there adds a call's parts to a work folder and puts
together each file whose parts have all arrived, checking every sha256. Standard library only.

    python3 tools/gpu_pack.py split OUT --limit-mib 60 --budget-mib 20 --max-calls 3 PIECE...
    python3 tools/gpu_pack.py unpack OUT/callK WORK      # on the GPU machine
    python3 tools/gpu_pack.py tree                       # what travels, in bytes

Pieces: `NAME.bp.xz` (tools/byteplanes.py) unpack to WORK/weights/NAME.safetensors, `*.tar.xz`
into WORK, anything else is copied to WORK/NAME.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import byteplanes  # noqa: E402

MIB = 1 << 20
MANIFEST = "manifest.json"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def mib(n: int) -> str:
    return f"{n / MIB:.1f}"


def tree() -> tuple[int, int]:
    """(tracked bytes, untracked-but-not-ignored bytes): what every device call sends."""
    def total(*args: str) -> int:
        out = subprocess.run(["git", "ls-files", "-z", *args], check=True,
                             capture_output=True).stdout
        return sum(os.path.getsize(p) for p in out.decode().split("\0")
                   if p and os.path.isfile(p) and not os.path.islink(p))
    return total("--cached"), total("--others", "--exclude-standard")


def split(out: Path, limit: int, budget: int, max_calls: int, pieces: list[Path]) -> int:
    tracked, untracked = tree()
    sizes = [p.stat().st_size for p in pieces]
    total = sum(sizes)
    room = limit - budget
    if room <= 0:
        print(f"gpu_pack: the tracked tree's budget {mib(budget)} MiB leaves no room under "
              f"{mib(limit)} MiB", file=sys.stderr)
        return 1
    calls = max(1, math.ceil(total / room))
    if calls > max_calls:
        print(f"gpu_pack: the pack ({mib(total)} MiB) needs {calls} calls of at most "
              f"{mib(room)} MiB beside the tracked tree's budget; the device time has room for "
              f"{max_calls}", file=sys.stderr)
        return 1
    share = math.ceil(total / calls)

    # The build's root: benches/frame.rs finds its image and output folder by the path
    # compiled in (env!("CARGO_MANIFEST_DIR")), so gpu_run.sh links it to the copy there.
    manifest = {"calls": calls, "limit": limit, "budget": budget, "tracked": tracked,
                "build_root": os.getcwd(), "pieces": []}
    for old in out.glob("call*"):
        shutil.rmtree(old)
    dirs = [out / f"call{k + 1}" for k in range(calls)]
    for d in dirs:
        d.mkdir(parents=True)
    at = 0  # bytes of the pack placed so far
    for p, size in zip(pieces, sizes):
        data = p.read_bytes()
        entry = {"name": p.name, "size": size, "sha256": sha256(data), "parts": []}
        if p.name.endswith(".bp.xz"):
            entry["unpacked_sha256"] = sha256(byteplanes.unpack(data))
        offset = 0
        while offset < size or not entry["parts"]:
            call = min(at // share, calls - 1)
            n = min(size - offset, (call + 1) * share - at) if call < calls - 1 else size - offset
            part = data[offset:offset + n]
            name = f"{p.name}.{len(entry['parts'])}"
            (dirs[call] / name).write_bytes(part)
            entry["parts"].append({"call": call + 1, "file": name, "size": n,
                                   "sha256": sha256(part)})
            offset += n
            at += n
        manifest["pieces"].append(entry)
    for d in dirs:
        (d / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")

    print("pack (each piece, compressed, and the calls holding it):")
    for e in manifest["pieces"]:
        where = ",".join(str(q["call"]) for q in e["parts"])
        print(f"  {e['name']:<36} {mib(e['size']):>6} MiB  call {where}")
    print(f"  {'all':<36} {mib(total):>6} MiB in {calls} calls")
    ok = True
    sent = tracked + untracked
    for k, d in enumerate(dirs, 1):
        n = sum(f.stat().st_size for f in d.iterdir())
        over = sent + n > limit
        if over:
            ok = False
            print(f"gpu_pack: call {k} would send {mib(sent + n)} MiB, over {mib(limit)} MiB",
                  file=sys.stderr)
        print(f"call {k}: tracked tree {mib(tracked)} MiB + untracked {mib(untracked)} MiB "
              f"+ parts {mib(n)} MiB = {mib(sent + n)} MiB (limit {mib(limit)} MiB)"
              f"{'  OVER' if over else ''}")
    print(f"tracked tree: {tracked / MIB:.2f} MiB of its {mib(budget)} MiB budget")
    if tracked > budget:
        print(f"gpu_pack: the tracked tree is {tracked / MIB:.2f} MiB, over its budget of "
              f"{mib(budget)} MiB: large files belong outside git", file=sys.stderr)
        ok = False
    return 0 if ok else 1


def unpack(call_dir: Path, work: Path) -> int:
    manifest = json.loads((call_dir / MANIFEST).read_text())
    parts = work / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    for f in call_dir.iterdir():
        if f.name != MANIFEST:
            shutil.copyfile(f, parts / f.name)
    (work / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    done = work / "unpacked"
    done.mkdir(exist_ok=True)
    missing_calls: set[int] = set()
    status = 0
    for e in manifest["pieces"]:
        mark = done / e["sha256"]
        if mark.exists():
            continue
        absent = [q for q in e["parts"] if not (parts / q["file"]).is_file()]
        if absent:
            missing_calls.update(q["call"] for q in absent)
            continue
        data = b"".join((parts / q["file"]).read_bytes() for q in e["parts"])
        if sha256(data) != e["sha256"]:
            print(f"gpu_pack: {e['name']}: sha256 differs from the manifest's", file=sys.stderr)
            status = 1
            continue
        name = e["name"]
        if name.endswith(".bp.xz"):
            out = byteplanes.unpack(data)
            if sha256(out) != e["unpacked_sha256"]:
                print(f"gpu_pack: {name}: unpacked sha256 differs", file=sys.stderr)
                status = 1
                continue
            (work / "weights").mkdir(exist_ok=True)
            (work / "weights" / (name.removesuffix(".bp.xz") + ".safetensors")).write_bytes(out)
        elif name.endswith(".tar.xz"):
            tmp = work / name
            tmp.write_bytes(data)
            with tarfile.open(tmp) as t:
                t.extractall(work, filter="data")
            tmp.unlink()
        else:
            (work / name).write_bytes(data)
        for q in e["parts"]:
            (parts / q["file"]).unlink()
        mark.touch()
        print(f"unpacked {name}")
    here = sorted({q["call"] for e in manifest["pieces"] for q in e["parts"]
                   if (call_dir / q["file"]).is_file()})
    earlier = sorted(c for c in missing_calls if here and c < here[0])
    if earlier:
        print(f"gpu_pack: the parts of call {', '.join(map(str, earlier))} are not here: the "
              "machine was given back between calls (it stays warm about 30 s after one). Run "
              f"call {earlier[0]} again, then the next ones at once.", file=sys.stderr)
    later = sorted(c for c in missing_calls if c not in earlier)
    if later:
        print(f"waiting for call {', '.join(map(str, later))}")
    return status


def main(argv: list[str]) -> int:
    if len(argv) >= 2 and argv[1] == "tree":
        tracked, untracked = tree()
        print(tracked, untracked)
        return 0
    if len(argv) == 4 and argv[1] == "unpack":
        return unpack(Path(argv[2]), Path(argv[3]))
    if (len(argv) >= 9 and argv[1] == "split" and argv[3] == "--limit-mib"
            and argv[5] == "--budget-mib" and argv[7] == "--max-calls"):
        return split(Path(argv[2]), int(float(argv[4]) * MIB), int(float(argv[6]) * MIB),
                     int(argv[8]), [Path(p) for p in argv[9:]])
    print(__doc__.strip().split("\n\n")[2], file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
