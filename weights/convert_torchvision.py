#!/usr/bin/env python3
"""Converts torchvision's pretrained MobileNetV3-Large weights to safetensors.

    python3 weights/convert_torchvision.py --out mobilenet_v3_large.safetensors            # download (V1)
    python3 weights/convert_torchvision.py --variant V2 --out mbv3_v2.safetensors
    python3 weights/convert_torchvision.py --pth mobilenet_v3_large-8738ca79.pth --out mbv3.safetensors

Needs torch, torchvision and safetensors. Downloading needs internet access (torchvision's
model hub); on a machine without it, download the .pth elsewhere and pass --pth. The output
keeps torchvision's state_dict names (features.*, classifier.*); `relmobnet train --weights`
loads the features and ignores the classifier.
"""

import argparse

import torch
import torchvision
from safetensors.torch import save_file


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output .safetensors path")
    ap.add_argument("--pth", help="a torchvision .pth state dict already on disk")
    ap.add_argument("--variant", choices=["V1", "V2"], default="V1", help="IMAGENET1K_V1 (default) or IMAGENET1K_V2")
    args = ap.parse_args()
    if args.pth:
        state = torch.load(args.pth, map_location="cpu", weights_only=True)
        source = args.pth
    else:
        weights = getattr(torchvision.models.MobileNet_V3_Large_Weights, f"IMAGENET1K_{args.variant}")
        state = torchvision.models.mobilenet_v3_large(weights=weights).state_dict()
        source = str(weights)
    model = torchvision.models.mobilenet_v3_large()
    model.load_state_dict(state, strict=True)  # proves the file is a MobileNetV3-Large
    tensors = {k: v.contiguous() for k, v in model.state_dict().items()}
    meta = {"format": "pt", "source": source, "torch": torch.__version__, "torchvision": torchvision.__version__}
    save_file(tensors, args.out, metadata=meta)
    print(f"wrote {len(tensors)} tensors from {source} to {args.out}")


if __name__ == "__main__":
    main()
