#!/usr/bin/env python3
"""Compares `relmobnet stylize`'s images with PyTorch's on the same .pth and the same scene.

    python3 weights/convert_fast_neural_style.py STYLE.pth --out STYLE.safetensors
    relmobnet stylize --weights STYLE.safetensors --data SCENE --out STYLED
    python3 tools/check_stylize.py STYLE.pth SCENE STYLED

Runs the .pth through the PyTorch network of weights/convert_fast_neural_style.py on every
test image of SCENE (as stylize feeds it: RGB8 in the layout's channel order, [0, 255], output
cropped to the input size, rounded and clamped) and prints the largest difference in grey
levels and the share of values that differ. Only lossless (PNG) styled images compare exactly.
Needs torch, numpy and Pillow.
"""

import argparse
import os
import sys

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "weights"))
from convert_fast_neural_style import LAYOUTS, layout_of, read_state  # noqa: E402


def test_images(scene):
    with open(os.path.join(scene, "dataset_test.txt")) as f:
        lines = f.read().splitlines()[3:]
    return sorted({line.split()[0] for line in lines if line.strip()})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pth")
    ap.add_argument("scene")
    ap.add_argument("styled")
    ap.add_argument("--channel-order", choices=["rgb", "bgr"], help="as given to the converter")
    args = ap.parse_args()
    state, _ = read_state(args.pth)
    layout = layout_of(state)
    net = LAYOUTS[layout][0]()
    net.load_state_dict(state, strict=True)
    net.eval()
    order = args.channel_order or LAYOUTS[layout][1]
    worst, differ, total = 0, 0, 0
    for name in test_images(args.scene):
        rgb = np.asarray(Image.open(os.path.join(args.scene, name)).convert("RGB"))
        h, w, _ = rgb.shape
        x = rgb[..., ::-1] if order == "bgr" else rgb
        x = torch.from_numpy(np.array(x)).permute(2, 0, 1)[None].float()
        with torch.no_grad():
            y = net(x)[0, :, :h, :w].round().clamp(0, 255).byte().permute(1, 2, 0).numpy()
        want = y[..., ::-1] if order == "bgr" else y
        got = np.asarray(Image.open(os.path.join(args.styled, name)).convert("RGB"))
        if got.shape != want.shape:
            raise SystemExit(f"{name}: styled image is {got.shape}, PyTorch's {want.shape}")
        d = np.abs(got.astype(int) - want.astype(int))
        worst, differ, total = max(worst, int(d.max())), differ + int((d > 0).sum()), total + d.size
    print(f"{layout} layout, {order}: {len(test_images(args.scene))} images, max difference {worst} grey levels, "
          f"{100.0 * differ / total:.3f} % of values differ")


if __name__ == "__main__":
    main()
