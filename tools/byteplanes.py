#!/usr/bin/env python3
"""Byte planes of a safetensors file: a lossless rearrangement that xz compresses better.

A trained f32 weight's high byte (sign and exponent) takes few values and its three mantissa
bytes look random; interleaved, xz can exploit neither. Here every tensor's bytes are split
into planes by position in the element (byte 0 of every f32, then byte 1, ...), the planes of
all tensors of one element size concatenated, so that the compressible plane is one long
stream: the LightGlue weights (47.6 MB) take 38.2 MiB after xz instead of 41.5 MiB.

The header (length and JSON) is kept as it is and comes first: it alone says where each byte
goes back, so `unshuffle(shuffle(x)) == x` byte for byte. Standard library only: the GPU
machine unpacks with its own python3.

    python3 tools/byteplanes.py pack IN.safetensors OUT.bp.xz
    python3 tools/byteplanes.py unpack IN.bp.xz OUT.safetensors
"""

from __future__ import annotations

import json
import lzma
import os
import struct
import sys

# Bytes per element of each safetensors dtype; anything else is bytes (size 1, not split).
ELEMENT_SIZE = {"F64": 8, "I64": 8, "U64": 8, "F32": 4, "I32": 4, "U32": 4,
                "F16": 2, "BF16": 2, "I16": 2, "U16": 2}
# xz's strongest preset: the planes are compressed once and cached (tools/gpu_check.sh).
PRESET = 9 | lzma.PRESET_EXTREME


def _layout(blob: bytes) -> tuple[int, list[tuple[int, int, int]]]:
    """(start of the data, [(begin, end, element size)] in file order), or ValueError."""
    if len(blob) < 8:
        raise ValueError("not a safetensors file: shorter than its header length")
    n = struct.unpack("<Q", blob[:8])[0]
    if 8 + n > len(blob):
        raise ValueError("not a safetensors file: header longer than the file")
    header = json.loads(blob[8:8 + n])
    spans = sorted((v["data_offsets"][0], v["data_offsets"][1], ELEMENT_SIZE.get(v["dtype"], 1))
                   for k, v in header.items() if k != "__metadata__")
    size = len(blob) - 8 - n
    at = 0
    for begin, end, e in spans:
        if begin != at or end < begin or (end - begin) % e:
            raise ValueError(f"tensor data at {begin}..{end} is not contiguous from {at}")
        at = end
    if at != size:
        raise ValueError(f"{size - at} bytes after the last tensor")
    return 8 + n, spans


def _sizes(spans: list[tuple[int, int, int]]) -> list[int]:
    """The element sizes in the order their planes are written: largest first."""
    return sorted({e for _, _, e in spans}, reverse=True)


def shuffle(blob: bytes) -> bytes:
    """The header, then per element size (largest first) its planes, byte 0 first."""
    start, spans = _layout(blob)
    data = memoryview(blob)[start:]
    out = [blob[:start]]
    for e in _sizes(spans):
        for j in range(e):
            out.extend(bytes(data[b:end])[j::e] for b, end, size in spans if size == e)
    return b"".join(out)


def unshuffle(blob: bytes) -> bytes:
    """Inverse of `shuffle`."""
    start, spans = _layout(blob)
    out = bytearray(blob)
    at = start
    for e in _sizes(spans):
        for j in range(e):
            for b, end, size in spans:
                if size == e:
                    n = (end - b) // e
                    out[start + b + j:start + end:e] = blob[at:at + n]
                    at += n
    return bytes(out)


def pack(blob: bytes) -> bytes:
    """xz of the byte planes; checks that they unpack to the same bytes."""
    packed = lzma.compress(shuffle(blob), format=lzma.FORMAT_XZ, preset=PRESET)
    if unpack(packed) != blob:
        raise AssertionError("byte planes do not unpack to the input")
    return packed


def unpack(packed: bytes) -> bytes:
    """The safetensors file from `pack`'s output."""
    return unshuffle(lzma.decompress(packed, format=lzma.FORMAT_XZ))


def main(argv: list[str]) -> int:
    if len(argv) != 4 or argv[1] not in ("pack", "unpack"):
        print("usage: byteplanes.py pack|unpack IN OUT", file=sys.stderr)
        return 2
    op, src, dst = argv[1:]
    with open(src, "rb") as f:
        blob = f.read()
    try:
        out = pack(blob) if op == "pack" else unpack(blob)
    except (ValueError, KeyError, TypeError, lzma.LZMAError) as e:
        print(f"byteplanes: {src}: {e}", file=sys.stderr)
        return 1
    with open(dst + ".tmp", "wb") as f:
        f.write(out)
    os.replace(dst + ".tmp", dst)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
