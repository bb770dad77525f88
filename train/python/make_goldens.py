"""Write the torch goldens for the candle ConditionalUnet1D gradient-parity test.

Run by hand with the torch venv (it is not part of `make test`; the outputs are checked in):

    python3 -m venv .venv-torch && .venv-torch/bin/pip install torch numpy safetensors
    .venv-torch/bin/python train/python/make_goldens.py

It writes, for the ``tiny`` preset (down_dims [8,16,32], dsed 16) with Push-T low-dim shapes
(input_dim 2, horizon 16, global_cond 40), following candle.md section 4:

    train/tests/goldens/unet_tiny.weights.safetensors
        every state_dict tensor under its diffusion_policy name, contiguous f32.
    train/tests/goldens/unet_tiny.io.safetensors
        sample (4,16,2), timestep (4,) f32 = [0,17,50,99], global_cond (4,40), target (4,16,2),
        out (4,16,2) = net(sample, timestep, global_cond), loss (1,) = mse(out, target) (mean),
        grad.<param name> for every parameter (d loss / d param).

Recipe: torch.manual_seed(0); build the net (torch default init); add 0.1*randn to every 1-D
parameter (biases, GroupNorm gamma/beta) in ``named_parameters()`` order; then draw sample,
global_cond and target with randn in that order. Everything runs in float32 on CPU. A float64
copy of the same weights and inputs is also run, and the fp32-vs-fp64 relative L2 of ``out``
and of the gradients is printed: that is the noise floor a parity threshold must sit above.
"""

from __future__ import annotations

import copy
import os
import sys

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from unet_torch import PUSHT_GLOBAL_COND_DIM, PUSHT_HORIZON, PUSHT_INPUT_DIM, build, n_params  # noqa: E402

PRESET = "tiny"
OUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "goldens")


def rel_l2(a: torch.Tensor, ref: torch.Tensor) -> float:
    a, ref = a.double(), ref.double()
    return ((a - ref).norm() / ref.norm().clamp_min(1e-300)).item()


def fwd_bwd(net, sample, timestep, global_cond, target):
    net.zero_grad(set_to_none=True)
    out = net(sample, timestep, global_cond)
    loss = F.mse_loss(out, target)
    loss.backward()
    grads = {name: p.grad.detach().clone() for name, p in net.named_parameters()}
    return out.detach(), loss.detach(), grads


def main() -> None:
    torch.set_num_threads(1)  # deterministic reduction order
    torch.manual_seed(0)
    net = build(PRESET).float()
    with torch.no_grad():
        for p in net.parameters():
            if p.dim() == 1:
                p.add_(0.1 * torch.randn_like(p))

    b = 4
    sample = torch.randn(b, PUSHT_HORIZON, PUSHT_INPUT_DIM)
    timestep = torch.tensor([0.0, 17.0, 50.0, 99.0], dtype=torch.float32)
    global_cond = torch.randn(b, PUSHT_GLOBAL_COND_DIM)
    target = torch.randn(b, PUSHT_HORIZON, PUSHT_INPUT_DIM)

    net64 = copy.deepcopy(net).double()

    out, loss, grads = fwd_bwd(net, sample, timestep, global_cond, target)
    out64, loss64, grads64 = fwd_bwd(
        net64, sample.double(), timestep.double(), global_cond.double(), target.double()
    )

    os.makedirs(OUT_DIR, exist_ok=True)
    wpath = os.path.join(OUT_DIR, f"unet_{PRESET}.weights.safetensors")
    iopath = os.path.join(OUT_DIR, f"unet_{PRESET}.io.safetensors")
    # One metadata key only: safetensors writes the metadata map in hash order, so several keys
    # would make the bytes differ from run to run.
    meta = {
        "generator": f"train/python/make_goldens.py preset={PRESET} input_dim={PUSHT_INPUT_DIM} "
        f"horizon={PUSHT_HORIZON} global_cond_dim={PUSHT_GLOBAL_COND_DIM}"
    }
    save_file(
        {k: v.detach().to(torch.float32).contiguous() for k, v in net.state_dict().items()},
        wpath,
        metadata=meta,
    )
    io = {
        "sample": sample,
        "timestep": timestep,
        "global_cond": global_cond,
        "target": target,
        "out": out,
        "loss": loss.reshape(1),
    }
    for name, g in grads.items():
        io[f"grad.{name}"] = g
    save_file({k: v.to(torch.float32).contiguous() for k, v in io.items()}, iopath, metadata=meta)

    # Conv biases feeding a GroupNorm with one channel per group (d0 = 8 = n_groups in ``tiny``)
    # have an exactly zero true gradient; fp32 leaves rounding noise there, so a relative error is
    # meaningless for them. They are listed separately with their absolute size.
    total = torch.sqrt(sum(g.double().pow(2).sum() for g in grads64.values())).item()
    zero = [n for n in grads if grads64[n].norm().item() < 1e-12 * total]
    worst_name, worst = max(
        ((n, rel_l2(grads[n], grads64[n])) for n in grads if n not in zero), key=lambda x: x[1]
    )
    print(f"preset {PRESET}: {n_params(net):,} params, {len(net.state_dict())} tensors")
    print(f"loss fp32 {loss.item():.7f}  fp64 {loss64.item():.7f}")
    print(f"noise floor fp32 vs fp64: out rel L2 {rel_l2(out, out64):.3e}, "
          f"max abs {(out.double() - out64).abs().max().item():.3e}")
    print(f"noise floor fp32 vs fp64: worst grad rel L2 {worst:.3e} ({worst_name}), "
          f"over {len(grads) - len(zero)} params with nonzero gradient")
    if zero:
        zmax = max(grads[n].abs().max().item() for n in zero)
        print(f"{len(zero)} params have an exactly-zero true gradient (bias before a 1-channel-per-group "
              f"GroupNorm); fp32 max abs there {zmax:.3e}, fp64 norm < {1e-12 * total:.1e}:")
        for n in zero:
            print(f"  {n}")
    for path in (wpath, iopath):
        print(f"wrote {os.path.relpath(path)}: {os.path.getsize(path):,} bytes")


if __name__ == "__main__":
    main()
