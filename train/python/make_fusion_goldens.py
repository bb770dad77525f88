"""Write the torch goldens for the fusion's gradient-parity test (train/tests/fusion_parity.rs).

Run by hand with the torch venv (not part of `make test`; the outputs are checked in):

    make torch-venv && .venv-torch/bin/python train/python/make_fusion_goldens.py

The fusion of three inputs of widths 10, 6 and 12 (a camera's features, a state window, an
instruction), d 16, 4 heads, 2 layers, over 5 rows. It writes
``train/tests/goldens/fusion.weights.safetensors`` (every parameter) and ``fusion.io.safetensors``:
``input.{i}``, ``out`` (the pooled condition), ``dout`` (the loss is ``sum(out * dout)``),
``grad.input.{i}`` and ``grad.<name>`` for every parameter.

Recipe: torch.manual_seed(0); build (torch default init); add 0.1*randn to every parameter in
``named_parameters()`` order (so LayerNorm scales and the attention's zero biases matter); inputs
from randn, then dout. float32 on one CPU thread; the float64 run prints the noise floor.
"""

from __future__ import annotations

import copy
import os
import sys

import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fusion_torch import Fusion  # noqa: E402

OUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "goldens")
INPUTS, WIDTH, HEADS, LAYERS, ROWS = [10, 6, 12], 16, 4, 2, 5


def run(net, inputs, dout):
    net.zero_grad(set_to_none=True)
    inputs = [i.detach().clone().requires_grad_(True) for i in inputs]
    out = net(inputs)
    (out * dout).sum().backward()
    grads = {f"grad.{n}": p.grad.detach().clone() for n, p in net.named_parameters()}
    grads.update({f"grad.input.{k}": i.grad.detach().clone() for k, i in enumerate(inputs)})
    return out.detach(), grads


def rel_l2(a: torch.Tensor, ref: torch.Tensor) -> float:
    a, ref = a.double(), ref.double()
    return ((a - ref).norm() / ref.norm().clamp_min(1e-300)).item()


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = Fusion(INPUTS, WIDTH, HEADS, LAYERS)
    with torch.no_grad():
        for _, p in net.named_parameters():
            p.add_(0.1 * torch.randn_like(p))
    inputs = [torch.randn(ROWS, w) for w in INPUTS]
    out = net(inputs)
    dout = torch.randn_like(out)
    out, grads = run(net, inputs, dout)
    wide = copy.deepcopy(net).double()
    out64, grads64 = run(wide, [i.double() for i in inputs], dout.double())
    print(f"float32 against float64: out {rel_l2(out, out64):.2e}, worst gradient "
          f"{max(rel_l2(grads[k], grads64[k]) for k in grads):.2e}")
    os.makedirs(OUT_DIR, exist_ok=True)
    save_file({n: p.detach().contiguous() for n, p in net.named_parameters()},
              os.path.join(OUT_DIR, "fusion.weights.safetensors"))
    io = {f"input.{k}": i.contiguous() for k, i in enumerate(inputs)}
    io.update({"out": out.contiguous(), "dout": dout.contiguous()})
    io.update({k: v.contiguous() for k, v in grads.items()})
    save_file(io, os.path.join(OUT_DIR, "fusion.io.safetensors"))


if __name__ == "__main__":
    main()
