#!/usr/bin/env python3
"""Proves that PyTorch loads a checkpoint written by this project.

    python3 tools/check_pytorch_load.py runs/<name>/checkpoints/last.safetensors [IMG1 IMG2]

Builds the PyTorch RelMobNet (torchvision's mobilenet_v3_large().features and the two heads,
as tools/make_model_fixtures.py), calls `load_state_dict(safetensors.torch.load_file(path))`
with strict=True, and prints the eval-mode prediction for a random pair (or two images,
resized to the checkpoint's input height and ImageNet-normalised), so it can be compared with
`relmobnet predict --json`. Needs torch, torchvision, safetensors (and pillow for images).
"""

import sys

import torch
from safetensors import safe_open
from safetensors.torch import load_file

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from make_model_fixtures import RelMobNet  # noqa: E402


def load_image(path, height):
    from PIL import Image
    import torchvision.transforms.functional as F

    img = Image.open(path).convert("RGB")
    w = int(height * img.width / img.height)
    img = img.resize((w, height), Image.BILINEAR)
    t = F.to_tensor(img)
    return F.normalize(t, [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]).unsqueeze(0)


def main():
    path = sys.argv[1]
    with safe_open(path, "pt") as f:
        meta = f.metadata() or {}
    model = RelMobNet()
    missing = model.load_state_dict(load_file(path), strict=True)
    print(f"loaded {path} strictly ({missing}); metadata: {meta}")
    model.eval()
    height = int(meta.get("relmobnet.input_height", 270))
    if len(sys.argv) >= 4:
        x1, x2 = load_image(sys.argv[2], height), load_image(sys.argv[3], height)
    else:
        g = torch.Generator().manual_seed(0)
        x1 = torch.randn(1, 3, height, height * 16 // 9, generator=g)
        x2 = torch.randn(1, 3, height, height * 16 // 9, generator=g)
    with torch.no_grad():
        t, q, _ = model(x1, x2)
    q = torch.nn.functional.normalize(q, dim=1)
    q = q * torch.sign(q[:, :1] + (q[:, :1] == 0))
    print({"translation": t[0].tolist(), "rotation": q[0].tolist()})


if __name__ == "__main__":
    main()
