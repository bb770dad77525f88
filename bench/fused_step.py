"""Benchmark: one training step of a policy that reads an instruction, `--fusion pooled` and
`cross` against the same network without the instruction (`none`), dpdata's trainer
(train/benches/fused_step.rs) beside the same networks in PyTorch CPU (bench/fused_step_torch.py)
on the same thread count. Batch 256, Push-T low-dim shapes, a 384-d MiniLM vector per row, fusion
width 256, 4 heads, 1 layer. Prints each side and the ratio (torch time / ours: above 1 means
we are faster), and each fusion's cost over `none`.

usage: fused_step.py --ours PATH [--torch-python PATH] [--presets small] [--threads 1,2]
"""
import os

from train_step import ROOT, run_json, step_arguments, torch_present


def main():
    ap = step_arguments(__doc__)
    ap.add_argument("--presets", default="small")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--steps", default="10")
    args = ap.parse_args()
    have_torch = torch_present(args)
    for preset in args.presets.split(","):
        for threads in args.threads.split(","):
            env = dict(os.environ, RAYON_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
            base = {}
            for fusion in ["none", "pooled", "cross"]:
                ours = run_json([args.ours, "--preset", preset, "--fusion", fusion, "--steps", args.steps], env)
                line = (f"{preset} {fusion:6} {threads} threads: {ours['params']:,} params | dpdata "
                        f"{ours['train_step_s']:.3f} s (forward {ours['forward_s']:.3f}, backward "
                        f"{ours['backward_s']:.3f}, AdamW {ours['optimizer_s']:.3f})")
                base.setdefault("ours", ours["train_step_s"])
                line += f", {ours['train_step_s'] / base['ours']:.2f}x none"
                if have_torch:
                    theirs = run_json([args.torch_python, os.path.join(ROOT, "bench", "fused_step_torch.py"),
                                       "--preset", preset, "--fusion", fusion, "--threads", threads,
                                       "--steps", args.steps], env)
                    base.setdefault("torch", theirs["train_step_s"])
                    assert theirs["params"] == ours["params"], (theirs["params"], ours["params"])
                    line += (f" | torch {theirs['torch']} {theirs['train_step_s']:.3f} s "
                             f"({theirs['train_step_s'] / base['torch']:.2f}x none) | torch / ours "
                             f"{theirs['train_step_s'] / ours['train_step_s']:.2f}")
                print(line, flush=True)


if __name__ == "__main__":
    main()
