"""`make bench-policy`: Push-T policies trained by dpdata and by PyTorch, rolled out in gym-pusht.

    .venv/bin/python bench/policy.py --dpdata target/release/dpdata --torch-python .venv-torch/bin/python

1. Ingests diffusion_policy's Push-T replay buffer with bench/pusht_lowdim.toml (the low-dim chunks).
2. The recipe alone: `dpdata train --config presets/pusht-train.toml` for its wall-clock budget.
3. Equal steps, same network: `dpdata train` and bench/train_policy_torch.py (the network of
   train/python/unet_torch.py) with the same preset, steps, batch, lr schedule, EMA and validation
   episodes, side by side on one thread each.
4. Every run is rolled out by `dpdata eval --env pusht` from the same 50 seeded resets
   (diffusion_policy's test seeds, 100000..) once per sampling seed, with the run's own inference.

Prints, per run: steps, wall minutes, CPU minutes (the process's user + system time), mean max
coverage and success rate for each sampling seed, their means, and mean coverage per CPU-minute;
then the two bars: dpdata within 0.05 of PyTorch at equal steps, and the recipe at >= 0.95 coverage
and >= 60 % success. A benchmark: nothing here is asserted in `make test`.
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
        results.append({"seed": seed, "coverage": e["mean_max_coverage"], "success": e["success_rate"]})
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
    ap.add_argument("--recipe-threads", type=int, default=1)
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

    for old in ("dpdata-steps", "torch-steps", "recipe"):
        shutil.rmtree(os.path.join(args.work, old), ignore_errors=True)
    runs: dict[str, dict] = {}
    if not args.skip_recipe:
        recipe = os.path.join(args.work, "recipe")
        cmd = [args.dpdata, "train", dataset, "--out", recipe, "--config", args.recipe, "--log-every", "500"]
        if args.minutes:
            cmd += ["--minutes", str(args.minutes)]
        log = recipe + ".log"
        proc, began = start(cmd, log, args.recipe_threads)
        runs["dpdata recipe"] = {"path": recipe, **finish(proc, began, log)}

    if not args.skip_equal_steps:
        ours, theirs = os.path.join(args.work, "dpdata-steps"), os.path.join(args.work, "torch-steps")
        common = ["--preset", args.preset, "--steps", str(args.steps), "--lr", str(args.lr),
                  "--warmup", str(args.warmup), "--log-every", "500"]
        log = ours + ".log"
        proc, began = start([args.dpdata, "train", dataset, "--out", ours, *common], log, 1)
        # The torch side needs the dpdata run's run.json (its validation episodes): wait for it.
        while not os.path.exists(os.path.join(ours, "run.json")) and proc.poll() is None:
            time.sleep(1)
        tlog = theirs + ".log"
        tproc, tbegan = start([args.torch_python, os.path.join(ROOT, "bench", "train_policy_torch.py"),
                               "--dataset", dataset, "--like", ours, "--out", theirs, "--threads", "1"], tlog, 1)
        runs[f"dpdata {args.preset}"] = {"path": ours, **finish(proc, began, log)}
        runs[f"torch {args.preset}"] = {"path": theirs, **finish(tproc, tbegan, tlog)}

    print(f"Push-T, {args.episodes} seeded resets from {FIRST_RESET}, sampling seeds {seeds}")
    print(f"| run | steps | wall min | CPU min | coverage per seed | mean coverage | success per seed | mean success | coverage / CPU-min |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, run in runs.items():
        run["steps"] = steps_of(run["path"])
        run["eval"] = evaluate(args.dpdata, run["path"], args.episodes, seeds)
        cov = [e["coverage"] for e in run["eval"]]
        suc = [e["success"] for e in run["eval"]]
        run["coverage"], run["success"] = sum(cov) / len(cov), sum(suc) / len(suc)
        cpu_min = run["cpu_s"] / 60
        print(f"| {name} | {run['steps']} | {run['wall_s'] / 60:.1f} | {cpu_min:.1f} | "
              f"{', '.join(f'{c:.3f}' for c in cov)} | {run['coverage']:.3f} | "
              f"{', '.join(f'{100 * s:.0f}%' for s in suc)} | {100 * run['success']:.0f}% | "
              f"{run['coverage'] / cpu_min:.4f} |", flush=True)
    if not args.skip_equal_steps:
        gap = runs[f"dpdata {args.preset}"]["coverage"] - runs[f"torch {args.preset}"]["coverage"]
        verdict = "within" if abs(gap) <= 0.05 else "NOT within"
        print(f"equal steps ({args.steps}, {args.preset}): dpdata - torch = {gap:+.3f} mean coverage, {verdict} 0.05")
    if "dpdata recipe" in runs:
        r = runs["dpdata recipe"]
        met = r["coverage"] >= 0.95 and r["success"] >= 0.60
        print(f"recipe: mean coverage {r['coverage']:.3f} (bar 0.95), success {100 * r['success']:.0f}% (bar 60%) "
              f"in {r['wall_s'] / 60:.1f} wall minutes: {'met' if met else 'NOT met'}")
    with open(os.path.join(args.work, "policy.json"), "w") as f:
        json.dump(runs, f, indent=2)


if __name__ == "__main__":
    main()
