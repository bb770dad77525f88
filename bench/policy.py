"""`make bench-policy`: Push-T policies trained by dpdata and by PyTorch, rolled out in gym-pusht.

    .venv/bin/python bench/policy.py --dpdata target/release/dpdata --torch-python .venv-torch/bin/python

1. Ingests diffusion_policy's Push-T replay buffer with bench/pusht_lowdim.toml (the low-dim chunks).
2. The recipe alone: the chunks mirrored across x + y = 512 (`dpdata augment` with
   bench/pusht_lowdim_mirror.toml, the low-dim presets/pusht-mirror.toml), then
   `dpdata train --config presets/pusht-train.toml` for its wall-clock budget.
3. Equal steps, same network: `dpdata train` and bench/train_policy_torch.py (the network of
   train/python/unet_torch.py) with the same preset, steps, batch, lr schedule, EMA and validation
   episodes, side by side on one thread each.
4. Every run is rolled out by `dpdata eval --env pusht` from the same 50 seeded resets
   (diffusion_policy's test seeds, 100000..) once per sampling seed, with the run's own inference.

Prints, per run: steps, wall minutes, CPU minutes (the process's user + system time), mean max
reward (diffusion_policy's score, LeRobot's avg_max_reward: clip(coverage / 0.95, 0, 1)), mean max
coverage and success rate for each sampling seed, their means, and mean coverage per CPU-minute;
then the bars: dpdata within 0.05 of PyTorch at equal steps (coverage), and the recipe at >= 0.95
(reward, and coverage) with >= 60 % success. A benchmark: nothing here is asserted in `make test`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
ZARR = os.path.join(ROOT, "..", "shared", "fixtures", "pusht", "pusht_cchi_v7_replay.zarr")
FIRST_RESET = 100000


def start(cmd: list[str], log: str, threads: int) -> tuple[subprocess.Popen, float]:
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
    return proc, time.perf_counter()


def finish(proc: subprocess.Popen, began: float, log: str) -> dict:
    """Waits for `proc`: its wall and CPU seconds (from its own rusage)."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - began
    if proc.returncode != 0:
        sys.exit(f"{' '.join(map(str, proc.args))} failed ({proc.returncode}); see {log}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime}


def evaluate(dpdata: str, run: str, episodes: int, sample_seeds: list[int]) -> list[dict]:
    results = []
    for seed in sample_seeds:
        out = subprocess.run(
            [dpdata, "eval", run, "--env", "pusht", "--episodes", str(episodes), "--seed",
             str(FIRST_RESET), "--sample-seed", str(seed), "--json"],
            check=True, capture_output=True, text=True,
        ).stdout
        e = json.loads(out)["evaluation"]
        results.append({"seed": seed, "reward": e["mean_max_reward"], "coverage": e["mean_max_coverage"],
                        "success": e["success_rate"]})
    return results


def steps_of(run: str) -> int:
    return json.load(open(os.path.join(run, "run.json")))["step"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dpdata", required=True)
    ap.add_argument("--torch-python", required=True)
    ap.add_argument("--work", default=os.path.join(ROOT, "bench-out", "policy"))
    ap.add_argument("--recipe", default=os.path.join(ROOT, "presets", "pusht-train.toml"))
    ap.add_argument("--preset", default="small", help="the network of the equal-steps comparison")
    ap.add_argument("--steps", type=int, default=3000, help="steps of the equal-steps comparison")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--minutes", type=float, help="replace the recipe's budget")
    ap.add_argument("--recipe-augment", default=os.path.join(ROOT, "bench", "pusht_lowdim_mirror.toml"),
                    help="the augment config the recipe's data goes through first, or `none`")
    ap.add_argument("--recipe-threads", type=int, default=2, help="the recipe runs alone: both cores")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--sample-seeds", default="0,1,2")
    ap.add_argument("--skip-equal-steps", action="store_true")
    ap.add_argument("--skip-recipe", action="store_true")
    args = ap.parse_args()
    seeds = [int(s) for s in args.sample_seeds.split(",")]
    os.makedirs(args.work, exist_ok=True)
    dataset = os.path.join(args.work, "pusht")
    subprocess.run([args.dpdata, "ingest", ZARR, "--config", os.path.join(ROOT, "bench", "pusht_lowdim.toml"),
                    "--out", dataset, "--overwrite"], check=True, capture_output=True)

    written = ([] if args.skip_recipe else ["recipe"]) + ([] if args.skip_equal_steps else ["template", "dpdata-steps", "torch-steps"])
    for old in written:
        shutil.rmtree(os.path.join(args.work, old), ignore_errors=True)
    runs: dict[str, dict] = {}
    if not args.skip_recipe:
        recipe_data = dataset
        if args.recipe_augment != "none":
            recipe_data = os.path.join(args.work, "pusht-augmented")
            subprocess.run([args.dpdata, "augment", dataset, "--out", recipe_data, "--config", args.recipe_augment,
                            "--overwrite"], check=True, capture_output=True)
        recipe = os.path.join(args.work, "recipe")
        cmd = [args.dpdata, "train", recipe_data, "--out", recipe, "--config", args.recipe, "--log-every", "500"]
        if args.minutes:
            cmd += ["--minutes", str(args.minutes)]
        log = recipe + ".log"
        proc, began = start(cmd, log, args.recipe_threads)
        runs["dpdata recipe"] = {"path": recipe, **finish(proc, began, log)}

    if not args.skip_equal_steps:
        ours, theirs = os.path.join(args.work, "dpdata-steps"), os.path.join(args.work, "torch-steps")
        common = ["--preset", args.preset, "--steps", str(args.steps), "--lr", str(args.lr),
                  "--warmup", str(args.warmup), "--log-every", "500"]
        # The torch side takes the run's settings and validation episodes from a dpdata run.json:
        # the same run stopped after its first step.
        template = os.path.join(args.work, "template")
        subprocess.run([args.dpdata, "train", dataset, "--out", template, *common, "--stop-at", "1"],
                       check=True, capture_output=True)
        log = ours + ".log"
        proc, began = start([args.dpdata, "train", dataset, "--out", ours, *common], log, 1)
        tlog = theirs + ".log"
        tproc, tbegan = start([args.torch_python, os.path.join(ROOT, "bench", "train_policy_torch.py"),
                               "--dataset", dataset, "--like", template, "--out", theirs, "--threads", "1"],
                              tlog, 1)
        runs[f"dpdata {args.preset}"] = {"path": ours, **finish(proc, began, log)}
        runs[f"torch {args.preset}"] = {"path": theirs, **finish(tproc, tbegan, tlog)}

    print(f"Push-T, {args.episodes} seeded resets from {FIRST_RESET}, sampling seeds {seeds}")
    print("| run | steps | wall min | CPU min | max reward per seed | mean | max coverage per seed | mean | "
          "success per seed | mean | coverage / CPU-min |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, run in runs.items():
        run["steps"] = steps_of(run["path"])
        run["eval"] = evaluate(args.dpdata, run["path"], args.episodes, seeds)
        per_seed = {k: [e[k] for e in run["eval"]] for k in ("reward", "coverage", "success")}
        for k, values in per_seed.items():
            run[k] = sum(values) / len(values)
        cpu_min = run["cpu_s"] / 60
        print(f"| {name} | {run['steps']} | {run['wall_s'] / 60:.1f} | {cpu_min:.1f} | "
              f"{', '.join(f'{v:.3f}' for v in per_seed['reward'])} | {run['reward']:.3f} | "
              f"{', '.join(f'{v:.3f}' for v in per_seed['coverage'])} | {run['coverage']:.3f} | "
              f"{', '.join(f'{100 * v:.0f}%' for v in per_seed['success'])} | {100 * run['success']:.0f}% | "
              f"{run['coverage'] / cpu_min:.4f} |", flush=True)
    if not args.skip_equal_steps:
        gap = runs[f"dpdata {args.preset}"]["coverage"] - runs[f"torch {args.preset}"]["coverage"]
        verdict = "within" if abs(gap) <= 0.05 else "NOT within"
        print(f"equal steps ({args.steps}, {args.preset}): dpdata - torch = {gap:+.3f} mean coverage, {verdict} 0.05")
    if "dpdata recipe" in runs:
        r = runs["dpdata recipe"]
        # diffusion_policy's score and LeRobot's avg_max_reward are the mean max reward,
        # clip(coverage / 0.95, 0, 1); raw coverage is printed beside it.
        for metric in ("reward", "coverage"):
            met = r[metric] >= 0.95 and r["success"] >= 0.60
            print(f"recipe: mean max {metric} {r[metric]:.3f} (bar 0.95), success {100 * r['success']:.0f}% "
                  f"(bar 60%) in {r['wall_s'] / 60:.1f} wall minutes: {'met' if met else 'NOT met'}")
    with open(os.path.join(args.work, "policy.json"), "w") as f:
        json.dump(runs, f, indent=2)


if __name__ == "__main__":
    main()
