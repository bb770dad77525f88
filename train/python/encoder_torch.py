"""The image encoders of dpdata's image-conditioned policies in PyTorch: the reference side of
``train/src/nn/vision`` (its gradient-parity goldens, ``make_encoder_goldens.py``, and the image
training-step benchmark).

Written from the description in the shared notes (diffusion_policy's obs encoder: robomimic's
``VisualCore`` with a ``ResNet18Conv`` backbone, every BatchNorm replaced by GroupNorm(C/16),
``SpatialSoftmax`` with 32 keypoints, a linear layer to 64 features). ``state_dict()`` names are
dpdata's (``train/src/nn/vision/spec.rs``):

    backbone.nets.0.weight                   ResNet-18 stem conv (7x7, stride 2, no bias)
    backbone.nets.1.{weight,bias}            its GroupNorm
    backbone.nets.4.0.conv1.weight           layer1, block 0 (torchvision's names below nets.4..7)
    backbone.nets.5.0.downsample.0.weight    layer2's strided 1x1 shortcut
    backbone.{i}.conv.{weight,bias}          the small backbone's layers, with backbone.{i}.norm
    pool.nets.{weight,bias}                  the spatial softmax's keypoint convolution
    linear.{weight,bias}                     keypoints (x, y per keypoint) to features

Frames are NCHW here; dpdata takes them channels-last.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


def group_norm(channels: int, group_size: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // group_size, channels)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock with GroupNorm for BatchNorm."""

    def __init__(self, cin: int, cout: int, stride: int, group_size: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = group_norm(cout, group_size)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = group_norm(cout, group_size)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), group_norm(cout, group_size)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.relu(out + shortcut)


class ResNet18Conv(nn.Module):
    """resnet18 up to layer4 (no average pool, no fc), as robomimic's ``ResNet18Conv.nets``."""

    def __init__(self, channels: int, width: int, group_size: int):
        super().__init__()
        layers = [
            nn.Conv2d(channels, width, 7, 2, 3, bias=False),
            group_norm(width, group_size),
            nn.ReLU(),
            nn.MaxPool2d(3, 2, 1),
        ]
        cin = width
        for group in range(4):
            cout = width << group
            stride = 1 if group == 0 else 2
            layers.append(
                nn.Sequential(
                    BasicBlock(cin, cout, stride, group_size), BasicBlock(cout, cout, 1, group_size)
                )
            )
            cin = cout
        self.nets = nn.Sequential(*layers)
        self.out_channels = cin

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nets(x)


class ConvNormMish(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, group_size: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride, 1)
        self.norm = group_norm(cout, group_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(self.norm(self.conv(x)))


def small_backbone(channels: int, width: int, group_size: int) -> nn.Sequential:
    net = nn.Sequential(
        ConvNormMish(channels, width, 2, group_size),
        ConvNormMish(width, 2 * width, 2, group_size),
        ConvNormMish(2 * width, 2 * width, 1, group_size),
    )
    net.out_channels = 2 * width
    return net


class SpatialSoftmax(nn.Module):
    """robomimic's SpatialSoftmax (temperature 1, no noise): a 1x1 conv to ``keypoints`` maps, the
    softmax over each map's positions and the expected (x, y) in [-1, 1]."""

    def __init__(self, channels: int, height: int, width: int, keypoints: int):
        super().__init__()
        self.nets = nn.Conv2d(channels, keypoints, 1)
        self.keypoints = keypoints
        pos_x, pos_y = np.meshgrid(np.linspace(-1.0, 1.0, width), np.linspace(-1.0, 1.0, height))
        self.register_buffer("pos_x", torch.from_numpy(pos_x.reshape(1, -1)).float(), persistent=False)
        self.register_buffer("pos_y", torch.from_numpy(pos_y.reshape(1, -1)).float(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.nets(x)
        logits = logits.reshape(-1, logits.shape[2] * logits.shape[3])
        attention = F.softmax(logits, dim=-1)
        pos_x, pos_y = self.pos_x.to(attention.dtype), self.pos_y.to(attention.dtype)
        ex = (pos_x * attention).sum(dim=1, keepdim=True)
        ey = (pos_y * attention).sum(dim=1, keepdim=True)
        return torch.cat([ex, ey], dim=1).view(-1, self.keypoints * 2)


def out_size(n: int, reductions) -> int:
    for kernel, stride, pad in reductions:
        n = (n + 2 * pad - kernel) // stride + 1
    return n


REDUCTIONS = {
    "small": [(3, 2, 1), (3, 2, 1)],
    "resnet18": [(7, 2, 3), (3, 2, 1), (3, 2, 1), (3, 2, 1), (3, 2, 1)],
}


class VisualCore(nn.Module):
    """backbone -> SpatialSoftmax -> flatten -> Linear, one camera's encoder."""

    def __init__(
        self,
        kind: str,
        height: int,
        width: int,
        channels: int = 3,
        base_width: int | None = None,
        group_size: int | None = None,
        keypoints: int = 32,
        features: int = 64,
    ):
        super().__init__()
        if kind == "resnet18":
            self.backbone = ResNet18Conv(channels, base_width or 64, group_size or 16)
        elif kind == "small":
            self.backbone = small_backbone(channels, base_width or 32, group_size or 8)
        else:
            raise ValueError(f"unknown encoder {kind}")
        h, w = out_size(height, REDUCTIONS[kind]), out_size(width, REDUCTIONS[kind])
        self.pool = SpatialSoftmax(self.backbone.out_channels, h, w, keypoints)
        self.linear = nn.Linear(2 * keypoints, features)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.linear(self.pool(self.backbone(frames)))


if __name__ == "__main__":
    for kind, size in (("resnet18", 84), ("small", 64)):
        net = VisualCore(kind, size, size)
        print(kind, size, sum(p.numel() for p in net.parameters()))
