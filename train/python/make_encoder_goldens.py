"""Write the torch goldens for the image encoders' gradient-parity test (train/tests/encoder_parity.rs).

Run by hand with the torch venv (not part of `make test`; the outputs are checked in):

    make torch-venv && .venv-torch/bin/python train/python/make_encoder_goldens.py

For each encoder kind, at narrow widths so the files stay small (the shapes are repeated in the
Rust test):

    small     base width 8, groups of 4, 8 keypoints, 16 features, 3 frames of 24x20x3
    resnet18  base width 4, groups of 2, 8 keypoints, 16 features, 2 frames of 48x40x3

it writes ``train/tests/goldens/encoder_<kind>.weights.safetensors`` (every parameter, torch layout)
and ``encoder_<kind>.io.safetensors``: ``frames`` (channels-last, as dpdata takes them), ``out``
(the features), ``dout`` (the loss is ``sum(out * dout)``) and ``grad.<name>`` for every parameter.

Recipe: torch.manual_seed(0); build (torch default init); add 0.1*randn to every 1-D parameter
(biases, GroupNorm scale and shift) in ``named_parameters()`` order; frames uniform in [-1, 1], then
dout from randn. float32 on one CPU thread; the float64 run of the same weights prints the noise floor.
The keypoint convolution's bias has a zero gradient (a softmax ignores a shift of all its logits).
"""

from __future__ import annotations

import copy
import os
import sys

import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from encoder_torch import VisualCore  # noqa: E402

OUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "goldens")

CASES = {
    "small": dict(height=24, width=20, base_width=8, group_size=4, keypoints=8, features=16, batch=3),
    "resnet18": dict(height=48, width=40, base_width=4, group_size=2, keypoints=8, features=16, batch=2),
}


def rel_l2(a: torch.Tensor, ref: torch.Tensor) -> float:
    a, ref = a.double(), ref.double()
    return ((a - ref).norm() / ref.norm().clamp_min(1e-300)).item()


def run(net, frames_nchw, dout):
    net.zero_grad(set_to_none=True)
    out = net(frames_nchw)
    (out * dout).sum().backward()
    return out.detach(), {n: p.grad.detach().clone() for n, p in net.named_parameters()}


def main() -> None:
    torch.set_num_threads(1)
    os.makedirs(OUT_DIR, exist_ok=True)
    for kind, case in CASES.items():
        torch.manual_seed(0)
        batch = case["batch"]
        shape = {k: v for k, v in case.items() if k != "batch"}
        net = VisualCore(kind, **shape).float()
        with torch.no_grad():
            for p in net.parameters():
                if p.dim() == 1:
                    p.add_(0.1 * torch.randn_like(p))
        frames = torch.rand(batch, case["height"], case["width"], 3) * 2 - 1
        dout = torch.randn(batch, case["features"])
        nchw = frames.permute(0, 3, 1, 2).contiguous()
        out, grads = run(net, nchw, dout)
        net64 = copy.deepcopy(net).double()
        out64, grads64 = run(net64, nchw.double(), dout.double())
        # The keypoint convolution's bias moves every logit of a map alike, which the softmax
        # ignores: its gradient is zero up to rounding, so it is compared in absolute terms.
        floor = max(rel_l2(grads[n], grads64[n]) for n in grads if n != "pool.nets.bias")
        print(f"{kind}: {sum(p.numel() for p in net.parameters())} parameters; fp32 vs fp64: "
              f"out {rel_l2(out, out64):.2e}, worst gradient {floor:.2e}, "
              f"pool.nets.bias gradient at most {grads['pool.nets.bias'].abs().max().item():.1e}")
        weights = {n: p.detach().contiguous() for n, p in net.named_parameters()}
        save_file(weights, os.path.join(OUT_DIR, f"encoder_{kind}.weights.safetensors"))
        io = {"frames": frames.contiguous(), "out": out.contiguous(), "dout": dout.contiguous()}
        io.update({f"grad.{n}": g.contiguous() for n, g in grads.items()})
        save_file(io, os.path.join(OUT_DIR, f"encoder_{kind}.io.safetensors"))


if __name__ == "__main__":
    main()
