"""Benchmark: one training step of an image-conditioned policy (batch 64, To 2, two cameras of 84x84
frames, each with its encoder, the `small` U-Net; noise, forward, MSE, backward, AdamW) and DDIM-16
inference with the encoders for one observation, dpdata (train/benches/image_step.rs) against the same
network in PyTorch CPU (bench/image_step_torch.py) on the same thread count. Prints both sides and
the ratio (torch time / ours: above 1 means we are faster).

usage: image_step.py --ours PATH [--torch-python PATH] [--encoders resnet18,small] [--threads 1,2]

  --ours  the binary of train/benches/image_step.rs (`cargo build --workspace --benches`)

OpenBLAS picks its kernels from OPENBLAS_CORETYPE when it is set; dpdata sets it from the CPU's
features only when it is not. When the environment pins a core type, ours also runs without it, so
the line shows what the pinned kernels cost.
"""
import os
import sys

from train_step import ROOT, run_json, step_arguments, torch_present, versus_torch


def main():
    ap = step_arguments(__doc__)
    ap.add_argument("--encoders", default="resnet18,small")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", default="3")
    args = ap.parse_args()
    have_torch = torch_present(args)
    for encoder in args.encoders.split(","):
        for threads in args.threads.split(","):
            env = dict(os.environ, RAYON_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
            ours = run_json([args.ours, "--encoder", encoder, "--steps", args.steps], env)
            line = (f"{encoder} encoders + small U-Net: {ours['params']:,} params, {threads} threads | "
                    f"dpdata train step {ours['train_step_s']:.3f} s (forward {ours['forward_s']:.3f}, "
                    f"backward {ours['backward_s']:.3f}, AdamW {ours['optimizer_s']:.3f}), DDIM-16 "
                    f"{1000 * ours['ddim16_s']:.1f} ms")
            pinned = os.environ.get("OPENBLAS_CORETYPE")
            if pinned:
                unpinned_env = {k: v for k, v in env.items() if k != "OPENBLAS_CORETYPE"}
                unpinned = run_json([args.ours, "--encoder", encoder, "--steps", args.steps], unpinned_env)
                line += (f" [OPENBLAS_CORETYPE={pinned} from the environment; without it "
                         f"{unpinned['train_step_s']:.3f} s]")
            if have_torch:
                theirs = run_json([args.torch_python, os.path.join(ROOT, "bench/image_step_torch.py"),
                                   "--encoder", encoder, "--threads", threads, "--steps", args.steps,
                                   "--json"], env)
                line += versus_torch(theirs, ours)
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
