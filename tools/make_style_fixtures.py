#!/usr/bin/env python3
"""PyTorch fixtures for the style network (kernels_tests/style_ops.rs, kernels_tests/style_net.rs).

Needs `pip install torch safetensors numpy` (optional for users: the fixtures are committed).

  style_ops.safetensors        InstanceNorm2d (affine), ReflectionPad2d, nearest interpolate
                               x2 and x3, ConvTranspose2d (k3 s2 p1 op1 with bias; k4 s3 p2
                               op2 without) on seeded random inputs at odd sizes.
  style_net.safetensors        both fast-neural-style layouts (weights/convert_fast_neural_style.py
                               defines them) on one 1x3x27x37 input in [0, 255]: the raw
                               network output (28x40, before any crop). The weights are not
                               stored: every tensor is filled from `fixture_value` below (the
                               splitmix64 hash of make_model_fixtures.py, by the tensor's index
                               in state_dict order), which the Rust test reproduces.
  style_net_state_dict.txt     both layouts' state_dict names and shapes, for the naming test.

    python3 tools/make_style_fixtures.py [--out kernels_tests/fixtures]
"""

import argparse
import math
import os
import sys

import numpy as np
import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "weights"))
from convert_fast_neural_style import LAYOUTS  # noqa: E402
from make_model_fixtures import uniform  # noqa: E402


def fixture_value(index, name, shape):
    u = uniform(index, int(np.prod(shape)))
    if len(shape) == 4:  # conv weight: unit-variance propagation over shape[1]·k²
        v = u * math.sqrt(3.0 / (shape[1] * shape[2] * shape[3]))
    elif name.endswith("weight"):  # instance-norm γ
        v = 1.0 + 0.2 * u
    else:  # conv and instance-norm biases
        v = 0.1 * u
    return torch.from_numpy(v.astype(np.float32)).reshape(shape)


def build(layout):
    net = LAYOUTS[layout][0]()
    with torch.no_grad():
        for index, (name, tensor) in enumerate(net.state_dict().items()):
            tensor.copy_(fixture_value(index, name, tuple(tensor.shape)))
    return net.eval()


def op_fixtures():
    g = torch.Generator().manual_seed(19)
    F = torch.nn.functional
    out = {}
    x = torch.rand(2, 3, 11, 13, generator=g) * 4 + 20
    w, b = torch.rand(3, generator=g) + 0.5, torch.rand(3, generator=g) - 0.5
    out.update({"in.input": x, "in.weight": w, "in.bias": b})
    out["in.output"] = F.instance_norm(x, weight=w, bias=b, eps=1e-5)
    x = torch.randn(2, 3, 5, 7, generator=g)
    out.update({"pad.input": x, "pad.output": torch.nn.ReflectionPad2d(3)(x)})
    x = torch.randn(1, 2, 4, 5, generator=g)
    out["up.input"] = x
    for s in (2, 3):
        out[f"up.output{s}"] = F.interpolate(x, mode="nearest", scale_factor=s)
    for tag, (cin, cout, k, s, p, op, bias) in {"ct1": (5, 3, 3, 2, 1, 1, True), "ct2": (4, 6, 4, 3, 2, 2, False)}.items():
        m = torch.nn.ConvTranspose2d(cin, cout, k, s, p, op, bias=bias)
        x = torch.randn(2, cin, 7, 9, generator=g)
        with torch.no_grad():
            m.weight.copy_(torch.randn(m.weight.shape, generator=g))
            if bias:
                m.bias.copy_(torch.randn(cout, generator=g))
            out[f"{tag}.output"] = m(x)
        out.update({f"{tag}.input": x, f"{tag}.weight": m.weight.detach()})
        if bias:
            out[f"{tag}.bias"] = m.bias.detach()
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(HERE, "..", "kernels_tests", "fixtures"))
    args = ap.parse_args()
    meta = {"torch": torch.__version__, "generator": "tools/make_style_fixtures.py"}
    ops = {k: v.detach().contiguous().float() for k, v in op_fixtures().items()}
    save_file(ops, os.path.join(args.out, "style_ops.safetensors"), metadata=meta)
    x = torch.rand(1, 3, 27, 37, generator=torch.Generator().manual_seed(2737)) * 255
    net = {"input": x}
    lines = []
    for layout in LAYOUTS:
        model = build(layout)
        with torch.no_grad():
            net[f"{layout}.output"] = model(x)
        lines += [f"{layout} {n} {list(t.shape)}\n" for n, t in model.state_dict().items()]
    save_file({k: v.contiguous() for k, v in net.items()}, os.path.join(args.out, "style_net.safetensors"), metadata=meta)
    with open(os.path.join(args.out, "style_net_state_dict.txt"), "w") as f:
        f.writelines(lines)
    print(f"wrote style fixtures with torch {torch.__version__}")


if __name__ == "__main__":
    main()
