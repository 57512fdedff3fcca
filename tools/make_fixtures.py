#!/usr/bin/env python3
"""Writes the PyTorch fixtures the kernel tests compare against (kernels_tests/fixtures/).

Needs `pip install torch torchvision safetensors` (optional for users: the fixtures are
committed, so the tests never need PyTorch). Every file records the torch and torchvision
versions in its safetensors metadata; a test checks they are there.

    python3 tools/make_fixtures.py [--out kernels_tests/fixtures]

Each fixture holds the inputs, parameters, outputs and the gradients of the scalar loss
sum(output * grad_output) with respect to every input and parameter, in float32, all
computed in float64 by PyTorch and rounded once (so the fixtures are exact references).
"""

import argparse
import os

import torch
import torchvision
from safetensors.torch import save_file
from torchvision.ops import SqueezeExcitation

torch.manual_seed(20221)
META = {"torch": torch.__version__, "torchvision": torchvision.__version__, "generator": "tools/make_fixtures.py"}


def f32(tensors):
    return {k: v.detach().to(torch.float32).contiguous() for k, v in tensors.items()}


def save(out, name, tensors):
    save_file(f32(tensors), os.path.join(out, f"{name}.safetensors"), metadata=META)


def module_fixture(module, x, params):
    """Runs module on x (float64), returns outputs and gradients."""
    x = x.clone().requires_grad_(True)
    y = module(x)
    gy = torch.randn_like(y)
    (y * gy).sum().backward()
    t = {"input": x, "output": y, "grad_output": gy, "grad_input": x.grad}
    for name, p in params.items():
        t[name] = p
        t[f"grad_{name}"] = p.grad
    return t


def conv_fixtures(out):
    cases = {
        "conv_dense_stem": dict(cin=3, cout=16, k=3, stride=2, groups=1, hw=(13, 17), bias=False),
        "conv_dense_bias": dict(cin=5, cout=7, k=3, stride=1, groups=1, hw=(9, 8), bias=True),
        "conv_depthwise_k3_s1": dict(cin=7, cout=7, k=3, stride=1, groups=7, hw=(11, 13), bias=False),
        "conv_depthwise_k3_s2": dict(cin=7, cout=7, k=3, stride=2, groups=7, hw=(11, 13), bias=False),
        "conv_depthwise_k5_s1": dict(cin=6, cout=6, k=5, stride=1, groups=6, hw=(9, 10), bias=False),
        "conv_depthwise_k5_s2": dict(cin=6, cout=6, k=5, stride=2, groups=6, hw=(9, 10), bias=False),
        "conv_pointwise": dict(cin=12, cout=8, k=1, stride=1, groups=1, hw=(5, 7), bias=True),
    }
    for name, c in cases.items():
        conv = torch.nn.Conv2d(c["cin"], c["cout"], c["k"], stride=c["stride"], padding=c["k"] // 2, groups=c["groups"], bias=c["bias"]).double()
        x = torch.randn(3, c["cin"], *c["hw"], dtype=torch.float64)
        params = {"weight": conv.weight}
        if c["bias"]:
            params["bias"] = conv.bias
        t = module_fixture(conv, x, params)
        t["config"] = torch.tensor([c["stride"], c["k"] // 2, c["groups"]], dtype=torch.float64)
        save(out, name, t)


def batchnorm_fixtures(out):
    bn = torch.nn.BatchNorm2d(5, eps=0.001, momentum=0.01).double()
    with torch.no_grad():
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.uniform_(-0.5, 0.5)
        bn.running_mean.uniform_(-0.1, 0.1)
        bn.running_var.uniform_(0.5, 1.5)
    before = {"running_mean_before": bn.running_mean.clone(), "running_var_before": bn.running_var.clone()}
    x = torch.randn(3, 5, 7, 9, dtype=torch.float64) * 2 + 3
    bn.train()
    t = module_fixture(bn, x, {"weight": bn.weight, "bias": bn.bias})
    t.update(before)
    t["running_mean_after"] = bn.running_mean.clone()
    t["running_var_after"] = bn.running_var.clone()
    t["num_batches_tracked"] = bn.num_batches_tracked.to(torch.float64)
    save(out, "batchnorm_train", t)

    bn.eval()
    bn.weight.grad = None
    bn.bias.grad = None
    t = module_fixture(bn, x, {"weight": bn.weight, "bias": bn.bias})
    t["running_mean"] = bn.running_mean.clone()
    t["running_var"] = bn.running_var.clone()
    save(out, "batchnorm_eval", t)


def pool_fixtures(out):
    for name, size in {"adaptive_avg_pool_1": (1, 1), "adaptive_avg_pool_3x5": (3, 5)}.items():
        pool = torch.nn.AdaptiveAvgPool2d(size)
        x = torch.randn(2, 3, 7, 11, dtype=torch.float64)
        save(out, name, module_fixture(pool, x, {}))


def squeeze_excite_fixture(out):
    se = SqueezeExcitation(24, 8, activation=torch.nn.ReLU, scale_activation=torch.nn.Hardsigmoid).double()
    x = torch.randn(2, 24, 5, 6, dtype=torch.float64)
    params = {"fc1.weight": se.fc1.weight, "fc1.bias": se.fc1.bias, "fc2.weight": se.fc2.weight, "fc2.bias": se.fc2.bias}
    save(out, "squeeze_excite", module_fixture(se, x, params))


def activation_fixtures(out):
    x = torch.linspace(-5, 5, 41, dtype=torch.float64)  # contains -3, 0 and 3 exactly
    for name, act in {"relu": torch.nn.ReLU(), "hardswish": torch.nn.Hardswish(), "hardsigmoid": torch.nn.Hardsigmoid()}.items():
        # float32, as the gradient at the kinks is a property of PyTorch's kernels.
        save(out, f"activation_{name}", module_fixture(act, x.float(), {}))


def adam_fixture(out):
    """PyTorch's Adam applied to given gradients for three steps, with and without weight decay."""
    t = {}
    for wd in (0.0, 0.01):
        p = torch.nn.Parameter(torch.randn(37, dtype=torch.float32))
        t[f"wd{wd}_param_0"] = p.detach().clone()
        opt = torch.optim.Adam([p], lr=1e-3, weight_decay=wd)
        for step in range(1, 4):
            g = torch.randn(37, dtype=torch.float32)
            if step == 1:
                g[:5] = torch.tensor([1e-9, -1e-9, 0.0, 1e-30, 5.0])  # tiny, zero and large gradients
            p.grad = g.clone()
            opt.step()
            t[f"wd{wd}_grad_{step}"] = g
            t[f"wd{wd}_param_{step}"] = p.detach().clone()
    save(out, "adam", t)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "kernels_tests", "fixtures"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    conv_fixtures(args.out)
    batchnorm_fixtures(args.out)
    pool_fixtures(args.out)
    squeeze_excite_fixture(args.out)
    activation_fixtures(args.out)
    adam_fixture(args.out)
    print(f"wrote fixtures to {args.out} with torch {torch.__version__}, torchvision {torchvision.__version__}")


if __name__ == "__main__":
    main()
