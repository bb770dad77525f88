"""PyTorch baseline for dpdata's fused policy step (train/benches/fused_step.rs): the state window
(2 x 20) and a frozen 384-d instruction vector projected to 256-wide tokens, one pre-norm
self-attention layer of 4 heads and a LayerNorm (train/python/fusion_torch.py), their mean into
ConditionalUnet1D's FiLM, and under ``cross`` the tokens attended to by every residual block
(train/python/unet_torch.py's ``context``); ``none`` is the same network without the instruction.

    .venv-torch/bin/python bench/fused_step_torch.py --preset small --fusion cross --threads 2

One step (batch 256, action 16 x 2): noise and integer timesteps in [0, 100), add_noise with the
squaredcos_cap_v2 schedule, forward, mse vs noise, backward, AdamW(lr 1e-4, betas (0.95, 0.999),
eps 1e-8, wd 1e-6), zero_grad. Prints one JSON line: the median of --steps steps after 2 warm-ups.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "train", "python"))
from fusion_torch import Fusion  # noqa: E402
from train_step_torch import NUM_TRAIN_TIMESTEPS, add_noise, squaredcos_cap_v2_alphas_cumprod  # noqa: E402
from unet_torch import PRESETS, ConditionalUnet1D  # noqa: E402

BATCH, HORIZON, ACTION_DIM, OBS_HORIZON, LOW_DIM, TEXT_DIM = 256, 16, 2, 2, 20, 384
WIDTH, HEADS, LAYERS = 256, 4, 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="small")
    ap.add_argument("--fusion", choices=["none", "pooled", "cross"], default="pooled")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    text = args.fusion != "none"
    inputs = [OBS_HORIZON * LOW_DIM] + ([TEXT_DIM] if text else [])
    fusion = Fusion(inputs, WIDTH, HEADS, LAYERS)
    p = PRESETS[args.preset]
    unet = ConditionalUnet1D(
        ACTION_DIM,
        WIDTH,
        diffusion_step_embed_dim=p["diffusion_step_embed_dim"],
        down_dims=p["down_dims"],
        context=(WIDTH, HEADS) if args.fusion == "cross" else None,
    )
    params = list(unet.parameters()) + list(fusion.parameters())
    opt = torch.optim.AdamW(params, lr=1e-4, betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6)
    ac = squaredcos_cap_v2_alphas_cumprod(NUM_TRAIN_TIMESTEPS)
    traj = torch.rand(BATCH, HORIZON, ACTION_DIM) * 2 - 1
    obs = torch.rand(BATCH, OBS_HORIZON * LOW_DIM) * 2 - 1
    vectors = torch.rand(BATCH, TEXT_DIM) * 2 - 1

    def step() -> float:
        t0 = time.perf_counter()
        noise = torch.randn_like(traj)
        ts = torch.randint(0, NUM_TRAIN_TIMESTEPS, (BATCH,))
        noisy = add_noise(traj, noise, ts, ac)
        tokens = fusion.tokens([obs, vectors] if text else [obs])
        pred = unet(noisy, ts, tokens.mean(dim=1), tokens if args.fusion == "cross" else None)
        F.mse_loss(pred, noise).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return time.perf_counter() - t0

    times = [step() for _ in range(2 + args.steps)][2:]
    print(json.dumps({
        "preset": args.preset,
        "fusion": args.fusion,
        "threads": args.threads,
        "params": sum(p.numel() for p in params),
        "train_step_s": round(statistics.median(times), 5),
        "torch": torch.__version__,
    }))


if __name__ == "__main__":
    main()
