#!/usr/bin/env python3
"""Writes the weights fuzz target's seeds that reach the parser's success path and its two
value checks: fuzz/seeds/weights/{valid,nan,negative_counter}.safetensors. Each holds exactly
the tensors the harness expects (relmobnet::fuzzing::weights): features.0.0.weight [4,3,3,3],
features.0.1.running_mean [4], features.0.1.num_batches_tracked (i64 scalar),
regressor.weight [7,2]. Plain safetensors layout (8-byte little-endian header size, JSON
header, data); no third-party package needed.

    python3 tools/make_fuzz_seeds.py
"""
import json
import math
import pathlib
import struct

OUT = pathlib.Path(__file__).resolve().parent.parent / "fuzz" / "seeds" / "weights"


def safetensors(tensors):
    """tensors: list of (name, dtype, shape, bytes) in file order."""
    header, offset, data = {}, 0, b""
    for name, dtype, shape, raw in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(raw)]}
        offset += len(raw)
        data += raw
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def floats(values):
    return struct.pack(f"<{len(values)}f", *values)


def model(weight0=None, counter=12):
    weight0 = weight0 or [0.01 * i - 0.5 for i in range(4 * 3 * 3 * 3)]
    return safetensors([
        ("features.0.0.weight", "F32", [4, 3, 3, 3], floats(weight0)),
        ("features.0.1.running_mean", "F32", [4], floats([0.1, -0.2, 0.3, 0.0])),
        ("features.0.1.num_batches_tracked", "I64", [], struct.pack("<q", counter)),
        ("regressor.weight", "F32", [7, 2], floats([0.05 * i for i in range(14)])),
    ])


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    nan = [0.01 * i for i in range(4 * 3 * 3 * 3)]
    nan[5] = math.nan
    for name, data in [("valid", model()), ("nan", model(weight0=nan)), ("negative_counter", model(counter=-3))]:
        (OUT / f"{name}.safetensors").write_bytes(data)
        print(OUT / f"{name}.safetensors", len(data), "bytes")


if __name__ == "__main__":
    main()
