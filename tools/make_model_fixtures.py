#!/usr/bin/env python3
"""Parity fixtures for RelMobNet against torchvision's MobileNetV3-Large (model tests).

Needs `pip install torch torchvision safetensors numpy` (optional for users: the fixtures are
committed). Builds torchvision's `mobilenet_v3_large().features` with the two pose heads,
fills every parameter and buffer from `fixture_value` below (a splitmix64 hash of the tensor's
index in state_dict order and the element index, which the Rust test reproduces, so the
weights need not be stored), and records:

  relmobnet_64x96.safetensors   batch 2 at 3×64×96: eval-mode outputs and pooled features,
                                train-mode outputs, loss, the gradient of every parameter and
                                of both inputs, and the BatchNorm running statistics after
                                the training step.
  relmobnet_65x97.safetensors   the same at the odd size 3×65×97, without parameter gradients.

Gradients are discontinuous at the activations' kinks (ReLU at 0, hard-swish and hard-sigmoid
at ±3): an input within rounding of one gives a gradient that a change in f32 summation order
flips (measured: 3e-3 of the input gradient for one flip). So the inputs are drawn until every
train-mode activation input lies at least MIN_KINK_MARGIN from a kink; the seed attempt and the
margin are in the metadata.

Convention (as in the Rust model): both images go through the backbone as one batch of 2B,
image-1s first, then image-2s; features = cat([f(image1), f(image2)], dim=1).
Loss: sum_i ||t_hat_i - t_i||_2 + ||q_hat_i - q_i||_2.

    python3 tools/make_model_fixtures.py [--out kernels_tests/fixtures]
"""

import argparse
import copy
import math
import os

import numpy as np
import torch
import torchvision
from safetensors.torch import save_file

MASK = (1 << 64) - 1


def splitmix64(z):
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(MASK)
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(MASK)
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(MASK)
    return z ^ (z >> np.uint64(31))


def uniform(tensor_index, n):
    """n values in [-1, 1) for tensor number tensor_index (state_dict order)."""
    i = np.arange(n, dtype=np.uint64)
    z = splitmix64(i ^ (np.uint64(tensor_index) << np.uint64(32)))
    return ((z >> np.uint64(11)).astype(np.float64) / float(1 << 53)) * 2.0 - 1.0


def fixture_value(index, name, shape):
    n = int(np.prod(shape)) if len(shape) else 1
    u = uniform(index, n)
    if name.endswith("running_mean"):
        v = 0.1 * u
    elif name.endswith("running_var"):
        v = 1.0 + 0.5 * u
    elif name.endswith("num_batches_tracked"):
        return None
    elif len(shape) == 4:  # conv weight: the variance of Kaiming-normal fan-out
        fan_out = shape[0] * shape[2] * shape[3]
        v = u * math.sqrt(3.0) * math.sqrt(2.0 / fan_out)
    elif len(shape) == 2:  # linear weight: PyTorch's default bound
        v = u / math.sqrt(shape[1])
    elif name.startswith(("t_head", "q_head")):  # linear bias
        v = 0.05 * u
    elif ".fc" in name:  # squeeze-excite conv bias
        v = 0.1 * u
    elif name.endswith("weight"):  # BatchNorm weight
        v = 1.0 + 0.2 * u
    else:  # BatchNorm bias
        v = 0.1 * u
    return torch.from_numpy(v.astype(np.float32)).reshape(shape)


class RelMobNet(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.features = torchvision.models.mobilenet_v3_large().features
        self.pool = torch.nn.AdaptiveAvgPool2d(1)
        self.t_head = torch.nn.Sequential(torch.nn.Linear(1920, 128), torch.nn.ReLU(), torch.nn.Linear(128, 3))
        self.q_head = torch.nn.Sequential(torch.nn.Linear(1920, 128), torch.nn.ReLU(), torch.nn.Linear(128, 4))

    def forward(self, x1, x2):
        b = x1.shape[0]
        f = self.pool(self.features(torch.cat([x1, x2]))).flatten(1)
        feat = torch.cat([f[:b], f[b:]], dim=1)
        return self.t_head(feat), self.q_head(feat), feat


def pose_loss(t_hat, q_hat, t, q):
    return (torch.linalg.vector_norm(t_hat - t, dim=1) + torch.linalg.vector_norm(q_hat - q, dim=1)).sum()


def build():
    model = RelMobNet()
    state = model.state_dict()
    with torch.no_grad():
        for index, (name, tensor) in enumerate(state.items()):
            v = fixture_value(index, name, tuple(tensor.shape))
            if v is not None:
                tensor.copy_(v)
    return model


# Each activation module type and the inputs where its derivative jumps.
KINKS = {torch.nn.ReLU: (0.0,), torch.nn.Hardswish: (-3.0, 3.0), torch.nn.Hardsigmoid: (-3.0, 3.0)}
# f32 summation order moves an activation input by ~1e-7 of its scale: a margin 20× that.
MIN_KINK_MARGIN = 2e-6


def kink_margin(model, x1, x2):
    """The smallest distance of any train-mode activation input from its function's kinks
    (the model's state restored afterwards: training updates the running statistics)."""
    margins = []

    def hook(module, inputs):  # before the module: torchvision's ReLUs work in place
        z = inputs[0].detach()
        margins.extend((z - k).abs().min().item() for k in KINKS[type(module)])

    handles = [m.register_forward_pre_hook(hook) for m in model.modules() if type(m) in KINKS]
    state = copy.deepcopy(model.state_dict())
    model.train()
    with torch.no_grad():
        model(x1, x2)
    model.load_state_dict(state)
    for handle in handles:
        handle.remove()
    return min(margins)


def draw_inputs(model, h, w):
    """Inputs and targets from the first seed whose activations keep MIN_KINK_MARGIN."""
    for attempt in range(200):
        g = torch.Generator().manual_seed(h * 1000 + w + 7919 * attempt)
        x1 = torch.randn(2, 3, h, w, generator=g)
        x2 = torch.randn(2, 3, h, w, generator=g)
        margin = kink_margin(model, x1, x2)
        if margin >= MIN_KINK_MARGIN:
            t = torch.randn(2, 3, generator=g)
            q = torch.nn.functional.normalize(torch.randn(2, 4, generator=g), dim=1)
            return (x1, x2, t, q), attempt, margin
    raise SystemExit(f"no inputs at {h}x{w} keep every activation {MIN_KINK_MARGIN} from a kink")


def record(model, h, w, with_param_grads):
    (x1, x2, t, q), attempt, margin = draw_inputs(model, h, w)
    print(f"{h}x{w}: seed attempt {attempt}, kink margin {margin:.3g}")
    out = {"input1": x1, "input2": x2, "target_t": t, "target_q": q}
    model.eval()
    with torch.no_grad():
        te, qe, fe = model(x1, x2)
    out.update({"eval.t": te, "eval.q": qe, "eval.features": fe})
    model.train()
    x1g, x2g = x1.clone().requires_grad_(True), x2.clone().requires_grad_(True)
    model.zero_grad()
    tt, qt, _ = model(x1g, x2g)
    loss = pose_loss(tt, qt, t, q)
    loss.backward()
    out.update({"train.t": tt, "train.q": qt, "train.loss": loss.reshape(1), "grad.input1": x1g.grad, "grad.input2": x2g.grad})
    for name, p in model.named_parameters():
        if with_param_grads:
            out[f"grad.{name}"] = p.grad
    for name, b in model.named_buffers():
        out[f"after.{name}"] = b.to(torch.float32)
    tensors = {k: v.detach().contiguous().to(torch.float32) for k, v in out.items()}
    return tensors, {"seed_attempt": str(attempt), "kink_margin": f"{margin:.3g}"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "kernels_tests", "fixtures"))
    args = ap.parse_args()
    meta = {"torch": torch.__version__, "torchvision": torchvision.__version__, "generator": "tools/make_model_fixtures.py"}
    for (h, w, grads) in [(64, 96, True), (65, 97, False)]:
        tensors, inputs = record(build(), h, w, grads)
        save_file(tensors, os.path.join(args.out, f"relmobnet_{h}x{w}.safetensors"), metadata={**meta, **inputs})
    # The state_dict names and shapes, for the naming test.
    names = build().state_dict()
    with open(os.path.join(args.out, "relmobnet_state_dict.txt"), "w") as f:
        for name, t in names.items():
            f.write(f"{name} {list(t.shape)} {str(t.dtype).replace('torch.', '')}\n")
    print(f"wrote model fixtures with torch {torch.__version__}, torchvision {torchvision.__version__}")


if __name__ == "__main__":
    main()
