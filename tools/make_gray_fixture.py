#!/usr/bin/env python3
"""Grey levels as OpenCV's cvtColor(RGB2GRAY) makes them, for the classical baseline's own
conversion (relmobnet::classical::gray_like_opencv) to be checked against:
kernels_tests/fixtures/gray_opencv.bin holds N RGB triples, then their N grey levels (u8).
The colours: every corner and edge of the cube, then seeded random ones.

    python3 tools/make_gray_fixture.py      # OpenCV's Python bindings (Debian: python3-opencv)
"""
import pathlib
import sys

sys.path.append("/usr/lib/python3/dist-packages")  # Debian's python3-opencv beside a pyenv python
import cv2  # noqa: E402
import numpy as np  # noqa: E402

OUT = pathlib.Path(__file__).resolve().parent.parent / "kernels_tests" / "fixtures" / "gray_opencv.bin"


def main():
    levels = [0, 1, 2, 127, 128, 254, 255]
    corners = np.array([[r, g, b] for r in levels for g in levels for b in levels], dtype=np.uint8)
    rng = np.random.default_rng(20261220)
    colours = np.concatenate([corners, rng.integers(0, 256, size=(4096, 3), dtype=np.uint8)])
    grey = cv2.cvtColor(colours.reshape(1, -1, 3), cv2.COLOR_RGB2GRAY).reshape(-1)
    OUT.write_bytes(colours.tobytes() + grey.tobytes())
    print(f"{len(colours)} colours through OpenCV {cv2.__version__} to {OUT}")


if __name__ == "__main__":
    main()
