#!/usr/bin/env python3
"""Converts a fast-neural-style transformer network (.pth) to safetensors for `relmobnet stylize`.

    python3 weights/convert_fast_neural_style.py mosaic.pth --out mosaic.safetensors
    python3 weights/convert_fast_neural_style.py udnie.pth --out udnie.safetensors --channel-order rgb

Two layouts are recognised by their state_dict names (and checked by loading them, strict, into
the PyTorch network defined below):

  transposed  rrmina (iamRusty)/fast-neural-style-pytorch, the paper's styles (mosaic, starry,
              udnie, ...): ConvTranspose2d upsampling. Its scripts read and write images with
              OpenCV, so the network sees BGR: the default channel order is "bgr".
  nearest     pytorch/examples' fast_neural_style (candy, mosaic, rain_princess, udnie):
              nearest x2 upsampling + convolution, RGB (the default "rgb"). Its old .pth files
              carry unused InstanceNorm running statistics; they are dropped, as that
              example's own loader does.

Both take and give pixels in [0, 255]. The output keeps the source's names, stores float32 and
records the layout, the channel order and the source file in the metadata. rrmina's
TransformerNetworkTanh saves the same names as its plain network but ends in tanh * 150; it is
not supported (the file cannot tell them apart). Needs torch and safetensors.
"""

import argparse
import os
import re

import torch
from torch import nn
from safetensors.torch import save_file


class ReflectConv(nn.Module):
    """Reflection padding of k // 2, then a convolution (named as in each layout)."""

    def __init__(self, cin, cout, k, stride, conv_name):
        super().__init__()
        self.pad = nn.ReflectionPad2d(k // 2)
        setattr(self, conv_name, nn.Conv2d(cin, cout, k, stride))
        self.conv_name = conv_name

    def forward(self, x):
        return getattr(self, self.conv_name)(self.pad(x))


class RustyLayer(nn.Module):
    """rrmina's ConvLayer / DeconvLayer: reflection pad + conv (or a transposed conv), then
    instance norm."""

    def __init__(self, cin, cout, k, stride, norm=True, transposed=False):
        super().__init__()
        if transposed:
            self.conv_transpose = nn.ConvTranspose2d(cin, cout, k, stride, k // 2, 1)
        else:
            self.reflection_pad = nn.ReflectionPad2d(k // 2)
            self.conv_layer = nn.Conv2d(cin, cout, k, stride)
        self.norm_layer = nn.InstanceNorm2d(cout, affine=True) if norm else None

    def forward(self, x):
        if hasattr(self, "conv_transpose"):
            y = self.conv_transpose(x)
        else:
            y = self.conv_layer(self.reflection_pad(x))
        return self.norm_layer(y) if self.norm_layer is not None else y


class RustyResidual(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = RustyLayer(128, 128, 3, 1)
        self.conv2 = RustyLayer(128, 128, 3, 1)

    def forward(self, x):
        return self.conv2(torch.relu(self.conv1(x))) + x


class TransposedNet(nn.Module):
    """rrmina/fast-neural-style-pytorch's TransformerNetwork, under its state_dict names."""

    def __init__(self):
        super().__init__()
        relu = nn.ReLU()
        self.ConvBlock = nn.Sequential(
            RustyLayer(3, 32, 9, 1), relu, RustyLayer(32, 64, 3, 2), relu, RustyLayer(64, 128, 3, 2), relu
        )
        self.ResidualBlock = nn.Sequential(*[RustyResidual() for _ in range(5)])
        self.DeconvBlock = nn.Sequential(
            RustyLayer(128, 64, 3, 2, transposed=True),
            relu,
            RustyLayer(64, 32, 3, 2, transposed=True),
            relu,
            RustyLayer(32, 3, 9, 1, norm=False),
        )

    def forward(self, x):
        return self.DeconvBlock(self.ResidualBlock(self.ConvBlock(x)))


class ExamplesResidual(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = ReflectConv(128, 128, 3, 1, "conv2d")
        self.in1 = nn.InstanceNorm2d(128, affine=True)
        self.conv2 = ReflectConv(128, 128, 3, 1, "conv2d")
        self.in2 = nn.InstanceNorm2d(128, affine=True)

    def forward(self, x):
        return self.in2(self.conv2(torch.relu(self.in1(self.conv1(x))))) + x


class NearestNet(nn.Module):
    """pytorch/examples' fast_neural_style TransformerNet, under its state_dict names."""

    def __init__(self):
        super().__init__()
        self.conv1 = ReflectConv(3, 32, 9, 1, "conv2d")
        self.in1 = nn.InstanceNorm2d(32, affine=True)
        self.conv2 = ReflectConv(32, 64, 3, 2, "conv2d")
        self.in2 = nn.InstanceNorm2d(64, affine=True)
        self.conv3 = ReflectConv(64, 128, 3, 2, "conv2d")
        self.in3 = nn.InstanceNorm2d(128, affine=True)
        for i in range(1, 6):
            setattr(self, f"res{i}", ExamplesResidual())
        self.deconv1 = ReflectConv(128, 64, 3, 1, "conv2d")
        self.in4 = nn.InstanceNorm2d(64, affine=True)
        self.deconv2 = ReflectConv(64, 32, 3, 1, "conv2d")
        self.in5 = nn.InstanceNorm2d(32, affine=True)
        self.deconv3 = ReflectConv(32, 3, 9, 1, "conv2d")

    def forward(self, x):
        y = torch.relu(self.in1(self.conv1(x)))
        y = torch.relu(self.in2(self.conv2(y)))
        y = torch.relu(self.in3(self.conv3(y)))
        for i in range(1, 6):
            y = getattr(self, f"res{i}")(y)
        up = lambda t: nn.functional.interpolate(t, mode="nearest", scale_factor=2)
        y = torch.relu(self.in4(self.deconv1(up(y))))
        y = torch.relu(self.in5(self.deconv2(up(y))))
        return self.deconv3(y)


LAYOUTS = {"transposed": (TransposedNet, "bgr"), "nearest": (NearestNet, "rgb")}


def layout_of(state):
    if "DeconvBlock.0.conv_transpose.weight" in state:
        return "transposed"
    if "deconv1.conv2d.weight" in state:
        return "nearest"
    raise SystemExit(
        "not a fast-neural-style transformer network: neither DeconvBlock.0.conv_transpose.weight "
        "(rrmina/fast-neural-style-pytorch) nor deconv1.conv2d.weight (pytorch/examples) is in it"
    )


def read_state(path):
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise SystemExit(f"{path}: expected a state_dict, got {type(state).__name__}")
    stale = [k for k in state if re.search(r"(^|\.)in\d+\.(running_mean|running_var|num_batches_tracked)$", k)]
    for k in stale:
        del state[k]
    return state, len(stale)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pth", help="the style's .pth state_dict")
    ap.add_argument("--out", required=True, help="output .safetensors path")
    ap.add_argument("--channel-order", choices=["rgb", "bgr"], help="override the layout's default channel order")
    args = ap.parse_args()
    state, dropped = read_state(args.pth)
    layout = layout_of(state)
    net_class, default_order = LAYOUTS[layout]
    net = net_class()
    net.load_state_dict(state, strict=True)  # names and shapes, or a clear error
    tensors = {k: v.detach().to(torch.float32).contiguous() for k, v in net.state_dict().items()}
    order = args.channel_order or default_order
    meta = {"format": "fast-neural-style", "layout": layout, "channel_order": order, "source": os.path.basename(args.pth)}
    tmp = args.out + ".partial"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, args.out)
    note = f", dropped {dropped} unused running statistics" if dropped else ""
    print(f"wrote {args.out}: {layout} layout, {len(tensors)} tensors, channel order {order}{note}")


if __name__ == "__main__":
    main()
