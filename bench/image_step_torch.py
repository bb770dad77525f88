"""PyTorch side of bench/image_step.py: one training step of an image-conditioned policy and
DDIM-16 inference for one observation, the same network as train/benches/image_step.rs.

    .venv-torch/bin/python bench/image_step_torch.py --encoder resnet18 --threads 2 --json

Shapes: batch 64, To 2, two cameras of 84x84 RGB frames, each with its encoder
(train/python/encoder_torch.py), features per step [camera0 (64), camera1 (64), state (2)], the
`small` U-Net (train/python/unet_torch.py) on 16 x 2 action chunks with that global condition.
Step: noise and integer timesteps in [0, 100), add_noise (squaredcos_cap_v2), encoders and U-Net
forward, MSE against the noise, backward, AdamW (lr 1e-4, betas (0.95, 0.999), eps 1e-8,
wd 1e-6), zero_grad. Inference: the frames encoded once, then DDIM-16 with the U-Net, no grad.
Reported: medians after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "train", "python"))
sys.path.insert(0, HERE)
from encoder_torch import VisualCore  # noqa: E402
from train_step_torch import NUM_TRAIN_TIMESTEPS, add_noise, ddim_sample, squaredcos_cap_v2_alphas_cumprod  # noqa: E402
from unet_torch import build  # noqa: E402

HORIZON, ACTION_DIM, OBS_HORIZON, LOW_DIM, CAMERAS = 16, 2, 2, 2, 2


class ImagePolicy(nn.Module):
    def __init__(self, kind: str, size: int):
        super().__init__()
        self.encoders = nn.ModuleList([VisualCore(kind, size, size) for _ in range(CAMERAS)])
        features = self.encoders[0].linear.out_features
        self.unet = build("small", ACTION_DIM, OBS_HORIZON * (CAMERAS * features + LOW_DIM))

    def condition(self, frames: list[torch.Tensor], low_dim: torch.Tensor) -> torch.Tensor:
        rows = low_dim.shape[0]
        per_step = [enc(f).reshape(rows, OBS_HORIZON, -1) for enc, f in zip(self.encoders, frames)]
        return torch.cat(per_step + [low_dim], dim=-1).reshape(rows, -1)

    def forward(self, sample, timesteps, frames, low_dim):
        return self.unet(sample, timesteps, self.condition(frames, low_dim))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--encoder", choices=["resnet18", "small"], default="resnet18")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--size", type=int, default=84)
    ap.add_argument("--json", action="store_true", help="print one JSON line only")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = ImagePolicy(args.encoder, args.size)
    ac = squaredcos_cap_v2_alphas_cumprod(NUM_TRAIN_TIMESTEPS)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6)
    b = args.batch
    frames = [torch.rand(b * OBS_HORIZON, 3, args.size, args.size) * 2 - 1 for _ in range(CAMERAS)]
    low_dim = torch.rand(b, OBS_HORIZON, LOW_DIM) * 2 - 1
    traj = torch.rand(b, HORIZON, ACTION_DIM) * 2 - 1

    def train_step() -> float:
        t0 = time.perf_counter()
        noise = torch.randn_like(traj)
        ts = torch.randint(0, NUM_TRAIN_TIMESTEPS, (b,))
        pred = net(add_noise(traj, noise, ts, ac), ts, frames, low_dim)
        F.mse_loss(pred, noise).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return time.perf_counter() - t0

    net.train()
    times = [train_step() for _ in range(1 + args.steps)][1:]
    net.eval()
    one = [f[:OBS_HORIZON] for f in frames]

    def infer() -> float:
        t0 = time.perf_counter()
        with torch.no_grad():
            cond = net.condition(one, low_dim[:1])
            ddim_sample(net.unet, cond, ac, 16)
        return time.perf_counter() - t0

    itimes = [infer() for _ in range(7)][2:]
    res = {
        "encoder": args.encoder,
        "threads": args.threads,
        "params": sum(p.numel() for p in net.parameters()),
        "train_step_s": round(statistics.median(times), 4),
        "ddim16_s": round(statistics.median(itimes), 4),
        "torch": torch.__version__,
    }
    print(json.dumps(res) if args.json else res)


if __name__ == "__main__":
    main()
