"""ConditionalUnet1D in PyTorch, the reference side of the dpdata candle trainer.

Re-typed from the description in the shared notes (diffusion_policy.md section 2.1); the
module tree is laid out so that ``state_dict()`` names equal those of
real-stanford/diffusion_policy's ``ConditionalUnet1D`` exactly, e.g.

    diffusion_step_encoder.1.weight
    down_modules.0.0.blocks.0.block.0.weight      (Conv1dBlock: 0 conv, 1 GroupNorm, 2 Mish)
    down_modules.0.0.cond_encoder.1.weight        (Mish -> Linear(cond_dim, 2*out))
    down_modules.0.0.residual_conv.weight
    down_modules.0.2.conv.weight                  (Downsample1d)
    mid_modules.0.blocks.0.block.0.weight
    up_modules.0.2.conv.weight                    (Upsample1d)
    final_conv.0.block.0.weight, final_conv.1.weight

Fixed choices (the Push-T configs): kernel_size 5, GroupNorm(8), FiLM with
cond_predict_scale=True (``scale*h + bias``, no ``1+scale``), sin-first sinusoidal step
embedding, every up level upsamples, no local_cond path.

    python train/python/unet_torch.py     # prints parameter counts of the presets
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

# Push-T low-dim shapes: action dim 2, horizon 16, obs horizon 2 x obs dim 20.
PUSHT_INPUT_DIM = 2
PUSHT_HORIZON = 16
PUSHT_GLOBAL_COND_DIM = 40

PRESETS = {
    "tiny": {"down_dims": [8, 16, 32], "diffusion_step_embed_dim": 16},
    "small": {"down_dims": [32, 64, 128], "diffusion_step_embed_dim": 64},
    "paper": {"down_dims": [256, 512, 1024], "diffusion_step_embed_dim": 256},
}


class SinusoidalPosEmb(nn.Module):
    """[sin(t*f), cos(t*f)] with f_i = exp(-i*ln(10000)/(half-1)), i in [0, half)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        half = self.dim // 2
        step = math.log(10000.0) / (half - 1)
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=dtype) * -step)
        arg = t.to(dtype)[:, None] * freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class StepEncoder(nn.Sequential):
    """SinusoidalPosEmb(d) -> Linear(d, 4d) -> Mish -> Linear(4d, d); indices 0..3 as upstream."""

    def __init__(self, dsed: int):
        super().__init__(
            SinusoidalPosEmb(dsed),
            nn.Linear(dsed, 4 * dsed),
            nn.Mish(),
            nn.Linear(4 * dsed, dsed),
        )

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        x = self[0](t, dtype=self[1].weight.dtype)
        for m in list(self)[1:]:
            x = m(x)
        return x


class Conv1dBlock(nn.Module):
    """Conv1d(i, o, k, padding=k//2) -> GroupNorm(g, o) -> Mish, stored as ``block.{0,1,2}``."""

    def __init__(self, cin: int, cout: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, cout),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class Downsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class CrossAttention(nn.Module):
    """dpdata's ``--fusion cross``: a block's output (B, C, L) attends to tokens (B, T, W);
    ``out(softmax(q k^T / sqrt(C / heads)) v)`` per head, q from LayerNorm(C) of the output, k and
    v side by side from one Linear of each token. Returns what is added to the block's output."""

    def __init__(self, channels: int, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(channels)
        self.q = nn.Linear(channels, channels)
        self.kv = nn.Linear(width, 2 * channels)
        self.out = nn.Linear(channels, channels)

    def forward(self, x: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        b, c, length = x.shape
        h, dh = self.heads, c // self.heads
        q = self.q(self.norm(x.transpose(1, 2))).reshape(b, length, h, dh).transpose(1, 2)
        k, v = self.kv(tokens).chunk(2, dim=-1)
        k = k.reshape(b, -1, h, dh).transpose(1, 2)
        v = v.reshape(b, -1, h, dh).transpose(1, 2)
        weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh), dim=-1)
        attended = (weights @ v).transpose(1, 2).reshape(b, length, c)
        return self.out(attended).transpose(1, 2)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM (scale, bias) from the condition between them, plus a residual;
    with ``context=(width, heads)``, cross-attention to the tokens after it (dpdata's ``cross``)."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel_size: int = 5, n_groups: int = 8, context=None):
        super().__init__()
        self.out_channels = cout
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(cin, cout, kernel_size, n_groups),
                Conv1dBlock(cout, cout, kernel_size, n_groups),
            ]
        )
        # Index 1 is the Linear, so its parameters are cond_encoder.1.{weight,bias}.
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.cross = CrossAttention(cout, *context) if context else None

    def forward(self, x: torch.Tensor, cond: torch.Tensor, tokens=None) -> torch.Tensor:
        h = self.blocks[0](x)
        e = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_channels, 1)
        h = e[:, 0] * h + e[:, 1]
        h = self.blocks[1](h)
        h = h + self.residual_conv(x)
        return h + self.cross(h, tokens) if self.cross is not None else h


class ConditionalUnet1D(nn.Module):
    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 256,
        down_dims=(256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        context=None,
    ):
        super().__init__()
        all_dims = [input_dim] + list(down_dims)
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        dsed = diffusion_step_embed_dim
        cond_dim = dsed + global_cond_dim

        def crb(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups, context)

        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList([crb(mid, mid), crb(mid, mid)])
        self.diffusion_step_encoder = StepEncoder(dsed)

        self.down_modules = nn.ModuleList()
        for idx, (di, do) in enumerate(in_out):
            last = idx == len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList([crb(di, do), crb(do, do), nn.Identity() if last else Downsample1d(do)])
            )

        # Upstream's is_last test on the up path is never true: every up level upsamples.
        self.up_modules = nn.ModuleList()
        for di, do in reversed(in_out[1:]):
            self.up_modules.append(nn.ModuleList([crb(2 * do, di), crb(di, di), Upsample1d(di)]))

        d0 = down_dims[0]
        self.final_conv = nn.Sequential(
            Conv1dBlock(d0, d0, kernel_size, n_groups),
            nn.Conv1d(d0, input_dim, 1),
        )

    def forward(self, sample: torch.Tensor, timestep, global_cond: torch.Tensor, tokens=None) -> torch.Tensor:
        """sample (B,T,input_dim), timestep (B,) / scalar, global_cond (B,G), and with a context
        the tokens (B, tokens, width) every block attends to -> (B,T,input_dim)."""
        b = sample.shape[0]
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        if timestep.dim() == 0:
            timestep = timestep[None]
        timestep = timestep.to(sample.device).expand(b)

        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond, tokens), cond, tokens)
            skips.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, cond, tokens)
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, cond, tokens), cond, tokens))
        x = self.final_conv(x)
        return x.transpose(1, 2)


def build(preset: str, input_dim: int = PUSHT_INPUT_DIM, global_cond_dim: int = PUSHT_GLOBAL_COND_DIM):
    p = PRESETS[preset]
    return ConditionalUnet1D(
        input_dim,
        global_cond_dim,
        diffusion_step_embed_dim=p["diffusion_step_embed_dim"],
        down_dims=p["down_dims"],
    )


def n_params(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def _main() -> None:
    for name, p in PRESETS.items():
        net = build(name)
        print(
            f"{name:6s} down_dims={p['down_dims']} dsed={p['diffusion_step_embed_dim']}: "
            f"{n_params(net):,} params, {len(net.state_dict())} tensors"
        )
    paper = n_params(build("paper"))
    assert paper == 65_783_298, paper
    mid = n_params(ConditionalUnet1D(2, 40, 256, [64, 128, 256]))
    assert mid == 5_412_162, mid
    # Shape check with Push-T shapes.
    net = build("tiny")
    out = net(torch.randn(3, PUSHT_HORIZON, 2), torch.tensor([0, 5, 99]), torch.randn(3, 40))
    assert out.shape == (3, PUSHT_HORIZON, 2)
    print("ok: paper = 65,783,298 and [64,128,256]/dsed 256 = 5,412,162")


if __name__ == "__main__":
    _main()
