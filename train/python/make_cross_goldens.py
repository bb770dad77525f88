"""Write the torch goldens for the U-Net with cross-attention (dpdata's ``--fusion cross``):
train/tests/unet_parity.rs's cross test.

Run by hand with the torch venv (not part of `make test`; the outputs are checked in):

    make torch-venv && .venv-torch/bin/python train/python/make_cross_goldens.py

The ``tiny`` preset (down_dims [8,16,32], dsed 16) on input_dim 2, horizon 16, a global condition
of 8 (the pooled fusion) and a context of 3 tokens of 8 values, 2 heads: every residual block
attends to the tokens. It writes ``train/tests/goldens/unet_cross.weights.safetensors`` (every
parameter) and ``unet_cross.io.safetensors``: ``sample`` (4,16,2), ``timestep`` (4,),
``condition`` (4, 8 + 3*8) = the global condition then the tokens flattened (the row dpdata's
network takes), ``target``, ``out``, ``grad.<name>`` for every parameter and ``grad.condition``
(the loss is ``mse(out, target)``).

Recipe: torch.manual_seed(0); build (torch default init); add 0.1*randn to every 1-D parameter in
``named_parameters()`` order; then sample, global condition, tokens and target from randn. float32
on one CPU thread; the float64 run prints the noise floor.
"""

from __future__ import annotations

import copy
import os
import sys

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from unet_torch import PRESETS, ConditionalUnet1D, n_params  # noqa: E402

OUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "goldens")
INPUT_DIM, HORIZON, GLOBAL, TOKENS, WIDTH, HEADS, ROWS = 2, 16, 8, 3, 8, 2, 4


def rel_l2(a: torch.Tensor, ref: torch.Tensor) -> float:
    a, ref = a.double(), ref.double()
    return ((a - ref).norm() / ref.norm().clamp_min(1e-300)).item()


def run(net, sample, timestep, condition, target):
    net.zero_grad(set_to_none=True)
    condition = condition.detach().clone().requires_grad_(True)
    global_cond = condition[:, :GLOBAL]
    tokens = condition[:, GLOBAL:].reshape(condition.shape[0], TOKENS, WIDTH)
    out = net(sample, timestep, global_cond, tokens)
    F.mse_loss(out, target).backward()
    grads = {f"grad.{n}": p.grad.detach().clone() for n, p in net.named_parameters()}
    grads["grad.condition"] = condition.grad.detach().clone()
    return out.detach(), grads


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    p = PRESETS["tiny"]
    net = ConditionalUnet1D(
        INPUT_DIM,
        GLOBAL,
        diffusion_step_embed_dim=p["diffusion_step_embed_dim"],
        down_dims=p["down_dims"],
        context=(WIDTH, HEADS),
    ).float()
    with torch.no_grad():
        for param in net.parameters():
            if param.dim() == 1:
                param.add_(0.1 * torch.randn_like(param))
    sample = torch.randn(ROWS, HORIZON, INPUT_DIM)
    timestep = torch.tensor([0.0, 17.0, 50.0, 99.0])
    global_cond = torch.randn(ROWS, GLOBAL)
    tokens = torch.randn(ROWS, TOKENS, WIDTH)
    target = torch.randn(ROWS, HORIZON, INPUT_DIM)
    condition = torch.cat([global_cond, tokens.flatten(1)], dim=1)

    out, grads = run(net, sample, timestep, condition, target)
    net64 = copy.deepcopy(net).double()
    out64, grads64 = run(net64, sample.double(), timestep.double(), condition.double(), target.double())

    os.makedirs(OUT_DIR, exist_ok=True)
    meta = {"generator": "train/python/make_cross_goldens.py preset=tiny context=3x8 heads=2"}
    weights = os.path.join(OUT_DIR, "unet_cross.weights.safetensors")
    save_file({k: v.detach().float().contiguous() for k, v in net.state_dict().items()}, weights, metadata=meta)
    io = {"sample": sample, "timestep": timestep, "condition": condition, "target": target, "out": out}
    io.update(grads)
    io_path = os.path.join(OUT_DIR, "unet_cross.io.safetensors")
    save_file({k: v.float().contiguous() for k, v in io.items()}, io_path, metadata=meta)

    total = torch.sqrt(sum(g.double().pow(2).sum() for g in grads64.values())).item()
    nonzero = [n for n in grads if grads64[n].norm().item() >= 1e-12 * total]
    worst = max(nonzero, key=lambda n: rel_l2(grads[n], grads64[n]))
    print(f"cross U-Net: {n_params(net):,} params, {len(net.state_dict())} tensors")
    print(f"noise floor fp32 vs fp64: out {rel_l2(out, out64):.3e}, worst gradient "
          f"{rel_l2(grads[worst], grads64[worst]):.3e} ({worst})")
    for path in (weights, io_path):
        print(f"wrote {os.path.relpath(path)}: {os.path.getsize(path):,} bytes")


if __name__ == "__main__":
    main()
