"""Benchmark: one Diffusion Policy training step (batch 256, Push-T low-dim shapes: action 16 x 2,
condition 2 x 20; noise, forward, MSE, backward, AdamW) and DDIM-16 inference for one observation,
dpdata's trainer (plain buffers, OpenBLAS when installed) against the same network in PyTorch CPU with the
same thread count.
Prints both sides and the ratios (torch time / ours: above 1 means we are faster).

usage: train_step.py --ours PATH [--torch-python PATH] [--presets small,paper] [--threads 1,2]

  --ours          the binary of train/benches/train_step.rs, built by `cargo build --workspace --benches`
                  (the dev profile, which compiles dpdata-train and every dependency at opt-level 3)
  --torch-python  an interpreter with torch (default .venv-torch/bin/python; `make torch-venv`)
"""
import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_json(cmd, env):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def step_arguments(doc):
    """The parser of the flags every step benchmark takes (`--ours`, `--torch-python`)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ours", required=True)
    ap.add_argument("--torch-python", default=os.path.join(ROOT, ".venv-torch/bin/python"))
    return ap


def torch_present(args):
    """Whether `--torch-python` exists; says so when it does not."""
    if os.path.exists(args.torch_python):
        return True
    print(f"torch side skipped: {args.torch_python} is missing (make torch-venv)")
    return False


def versus_torch(theirs, ours):
    """The torch side of a train-step line (same network: the parameter counts must agree) and the
    ratios, torch time / ours."""
    assert theirs["params"] == ours["params"], (theirs["params"], ours["params"])
    return (f" | torch {theirs['torch']} train step {theirs['train_step_s']:.3f} s, DDIM-16 "
            f"{1000 * theirs['ddim16_s']:.1f} ms | ratio (torch/ours): train "
            f"{theirs['train_step_s'] / ours['train_step_s']:.2f}x, DDIM-16 "
            f"{theirs['ddim16_s'] / ours['ddim16_s']:.2f}x")


def main():
    ap = step_arguments(__doc__)
    ap.add_argument("--presets", default="small,paper")
    ap.add_argument("--threads", default="1,2", help="thread counts to run, comma-separated")
    args = ap.parse_args()
    have_torch = torch_present(args)
    for preset in args.presets.split(","):
        for threads in args.threads.split(","):
            run_preset(args, preset, int(threads), have_torch)
    return 0


def run_preset(args, preset, threads, have_torch):
    """Times one preset at one thread count on both sides and prints a line."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    steps = "5" if preset == "paper" else "10"
    ours = run_json([args.ours, "--preset", preset, "--steps", steps], env)
    line = (f"{preset}: {ours['params']:,} params, {threads} threads | dpdata train step "
            f"{ours['train_step_s']:.3f} s (forward {ours['forward_s']:.3f}, backward "
            f"{ours['backward_s']:.3f}, AdamW {ours['optimizer_s']:.3f}), DDIM-16 "
            f"{1000 * ours['ddim16_s']:.1f} ms")
    if have_torch:
        theirs = run_json([args.torch_python, os.path.join(ROOT, "bench/train_step_torch.py"),
                           "--preset", preset, "--threads", str(threads), "--steps", steps,
                           "--json"], env)
        line += versus_torch(theirs, ours)
    print(line, flush=True)


if __name__ == "__main__":
    sys.exit(main())
