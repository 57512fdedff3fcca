#!/usr/bin/env python3
"""Writes the backbone (`features.*`) of a RelMobNet state_dict saved by `tools/train_pytorch.py
--save` as an f16 safetensors file in torchvision's names, with the run that made it in its
metadata, for `relmobnet train --weights`.

    python3 weights/export_backbone.py RUN.pt --out weights/FILE.safetensors \
        --meta command="..." --meta steps=1000 ...
"""

import argparse

import torch
from safetensors.torch import save_file


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("state_dict")
    ap.add_argument("--out", required=True)
    ap.add_argument("--meta", action="append", default=[], help="KEY=VALUE, repeatable")
    a = ap.parse_args()
    state = torch.load(a.state_dict)
    backbone = {}
    for k, v in state.items():
        if not k.startswith("features."):
            continue
        # Counters stay integers; every float tensor goes to f16 (the engine converts on load).
        backbone[k] = v.contiguous() if not v.is_floating_point() else v.to(torch.float16).contiguous()
    meta = {"format": "pt"}
    for kv in a.meta:
        k, _, v = kv.partition("=")
        meta[f"relmobnet.pretraining.{k}"] = v
    save_file(backbone, a.out, metadata=meta)
    print(f"{len(backbone)} tensors to {a.out}")


if __name__ == "__main__":
    main()
