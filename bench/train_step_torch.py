"""PyTorch baseline for the candle ConditionalUnet1D: one training step and DDIM-16 inference.

    .venv-torch/bin/python bench/train_step_torch.py --preset small --threads 2 --json
    .venv-torch/bin/python bench/train_step_torch.py --preset paper --threads 2 --steps 5 --json

Train step (batch 256, Push-T low-dim shapes: sample (256,16,2), global_cond (256,40)):
draw noise and integer timesteps in [0,100), add_noise with the squaredcos_cap_v2 schedule of
100 steps, forward, mse vs noise, backward, AdamW(lr 1e-4, betas (0.95,0.999), eps 1e-8,
wd 1e-6) step, zero_grad. Reported: median of --steps steps after 2 warm-up steps.

Inference: batch 1, no grad, eval mode, DDIM with 16 steps (leading spacing 90,84,...,6,0),
eta 0, x0 clipped to [-1,1], final alpha_cumprod 1. Reported: median of 10 full loops after
2 warm-ups.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "train", "python"))
from unet_torch import (  # noqa: E402
    PUSHT_GLOBAL_COND_DIM,
    PUSHT_HORIZON,
    PUSHT_INPUT_DIM,
    PRESETS,
    build,
    n_params,
)

NUM_TRAIN_TIMESTEPS = 100
BATCH = 256


def squaredcos_cap_v2_alphas_cumprod(n: int, max_beta: float = 0.999) -> torch.Tensor:
    """betas_for_alpha_bar: beta_i = min(1 - abar((i+1)/n)/abar(i/n), max_beta),
    abar(t) = cos^2((t+0.008)/1.008 * pi/2); betas stored as f32, cumprod of (1-beta) in f32."""

    def abar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)]
    betas = torch.tensor(betas, dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


def add_noise(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor, ac: torch.Tensor) -> torch.Tensor:
    a = ac[t].to(x0.dtype).reshape(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def ddim_timesteps(n: int) -> list[int]:
    step = NUM_TRAIN_TIMESTEPS // n
    return [i * step for i in range(n)][::-1]


@torch.no_grad()
def ddim_sample(net, global_cond: torch.Tensor, ac: torch.Tensor, n: int = 16) -> torch.Tensor:
    x = torch.randn(global_cond.shape[0], PUSHT_HORIZON, PUSHT_INPUT_DIM)
    step = NUM_TRAIN_TIMESTEPS // n
    for t in ddim_timesteps(n):
        eps = net(x, torch.tensor(t), global_cond)
        a_t = ac[t]
        a_prev = ac[t - step] if t - step >= 0 else torch.tensor(1.0)  # set_alpha_to_one
        x0 = ((x - (1 - a_t).sqrt() * eps) / a_t.sqrt()).clamp(-1.0, 1.0)
        x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps  # eta 0: no noise term
    return x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--json", action="store_true", help="print one JSON line only")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = build(args.preset)
    ac = squaredcos_cap_v2_alphas_cumprod(NUM_TRAIN_TIMESTEPS)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6)

    traj = torch.rand(BATCH, PUSHT_HORIZON, PUSHT_INPUT_DIM) * 2 - 1
    gcond = torch.rand(BATCH, PUSHT_GLOBAL_COND_DIM) * 2 - 1

    def train_step() -> float:
        t0 = time.perf_counter()
        noise = torch.randn_like(traj)
        ts = torch.randint(0, NUM_TRAIN_TIMESTEPS, (BATCH,))
        noisy = add_noise(traj, noise, ts, ac)
        pred = net(noisy, ts, gcond)
        loss = F.mse_loss(pred, noise)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return time.perf_counter() - t0

    net.train()
    times = [train_step() for _ in range(2 + args.steps)][2:]
    train_s = statistics.median(times)

    net.eval()
    obs_cond = torch.rand(1, PUSHT_GLOBAL_COND_DIM) * 2 - 1

    def infer() -> float:
        t0 = time.perf_counter()
        ddim_sample(net, obs_cond, ac, 16)
        return time.perf_counter() - t0

    itimes = [infer() for _ in range(12)][2:]
    ddim_s = statistics.median(itimes)

    res = {
        "preset": args.preset,
        "threads": args.threads,
        "params": n_params(net),
        "train_step_s": round(train_s, 4),
        "ddim16_s": round(ddim_s, 4),
        "torch": torch.__version__,
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(f"preset {args.preset}, {res['params']:,} params, {args.threads} threads, torch {torch.__version__}")
        print(f"train step (batch {BATCH}): median {train_s:.4f} s of {args.steps} "
              f"(min {min(times):.4f}, max {max(times):.4f})")
        print(f"DDIM-16 (batch 1): median {ddim_s:.4f} s of 10 (min {min(itimes):.4f}, max {max(itimes):.4f})")


if __name__ == "__main__":
    main()
