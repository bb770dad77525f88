"""The fusion of a policy's inputs in torch: the module dpdata's hand-written pass (train/src/nn/fusion)
is checked against, parameter for parameter under the same ``state_dict`` names.

Each input is projected by ``proj.{i}`` (Linear) to one width d; the tokens pass through pre-norm
self-attention layers (``x = x + attn(norm(x))``, nn.MultiheadAttention with batch_first, no
dropout); a final LayerNorm; the mean over tokens is the U-Net's global condition.
"""

from __future__ import annotations

import torch
from torch import nn


class Layer(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.norm(x)
        attended, _ = self.attn(y, y, y, need_weights=False)
        return x + attended


class Fusion(nn.Module):
    def __init__(self, inputs: list[int], width: int, heads: int, layers: int):
        super().__init__()
        self.proj = nn.ModuleList(nn.Linear(w, width) for w in inputs)
        self.layers = nn.ModuleList(Layer(width, heads) for _ in range(layers))
        self.norm = nn.LayerNorm(width)

    def tokens(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        """The fused tokens (B, inputs, width), what ``--fusion cross`` U-Nets attend to."""
        x = torch.stack([p(i) for p, i in zip(self.proj, inputs)], dim=1)
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)

    def forward(self, inputs: list[torch.Tensor]) -> torch.Tensor:
        return self.tokens(inputs).mean(dim=1)
