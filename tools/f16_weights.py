#!/usr/bin/env python3
"""Writes a safetensors file with every F32 tensor stored as F16 (half the bytes), for the web
page's download; the crate widens F16 back to f32 when it loads them. Python's standard
library only (struct's 'e' format), so it runs where the weights were fetched.

    python3 tools/f16_weights.py IN.safetensors OUT.safetensors
"""

import json
import struct
import sys


def main(src: str, dst: str) -> None:
    with open(src, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out_header, chunks, offset = {}, [], 0
    for name, t in header.items():
        if name == "__metadata__":
            out_header[name] = t
            continue
        begin, end = t["data_offsets"]
        raw = data[begin:end]
        if t["dtype"] == "F32":
            count = len(raw) // 4
            values = struct.unpack(f"<{count}f", raw)
            # Out-of-range values would become inf: refuse rather than change the model.
            if any(abs(v) > 65504.0 for v in values):
                raise SystemExit(f"{name}: a value beyond f16's range")
            raw = struct.pack(f"<{count}e", *values)
            dtype = "F16"
        else:
            dtype = t["dtype"]
        out_header[name] = {"dtype": dtype, "shape": t["shape"], "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    meta = out_header.setdefault("__metadata__", {})
    meta["stored_as"] = "f16 (tools/f16_weights.py)"
    text = json.dumps(out_header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(dst, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for c in chunks:
            f.write(c)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2])
