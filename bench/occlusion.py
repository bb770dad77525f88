"""`make bench-occlusion`: image policies on the vision sample task, clean and under occlusion.

    .venv/bin/python bench/occlusion.py --dpdata target/debug/dpdata

The seed study's question on the sample task: does random erasing make an image-conditioned policy
robust to a black patch over its camera?

1. `dpdata sample-data --variant vision`: every episode in its own scene (the obstacle and the goal
   moved, seen only by the camera; the state is the agent's position), ingested into chunks.
2. Three trainings of the same network (the `small` encoder and U-Net) for the same steps, batch and
   seed: `plain` (random crop only), `online erase` (`--augment erase:...`, drawn per sample and
   step) and `materialized erase` (`dpdata augment` with the same erasing, copies written beside the
   originals, trained with the random crop only).
   A fourth run, the same U-Net on the state alone, measures what the task gives away without a
   camera (a policy passing through the goal on its way counts as reaching it).
3. Every run rolled out from the same seeded resets in held-out scenes (`dpdata eval --variant
   vision`), clean and with a moving black patch of each size; the patch of the study is the
   smallest costing the plain policy at least 20 points of success.

Prints the table clean/occluded by training recipe (the shape of the seed study's) and the bars:
plain >= 85 % clean, and online erasing recovering at least half of the plain policy's drop. A
benchmark: nothing here is asserted in `make test`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

SCENE_SEED = 1
FIRST_ROLLOUT = 1000


def run(cmd: list[str], threads: int | None = None) -> str:
    env = dict(os.environ)
    if threads is not None:
        env["RAYON_NUM_THREADS"] = str(threads)
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stderr}")
    return out.stdout


def train_all(jobs: list[tuple[str, list[str]]], parallel: int) -> None:
    """Runs the trainings `parallel` at a time, one thread each when parallel, each logging to
    RUN.log; any failure stops the study at once."""
    pending, running = list(jobs), []
    threads = "1" if parallel > 1 else str(os.cpu_count() or 1)
    while pending or running:
        while pending and len(running) < parallel:
            name, cmd = pending.pop(0)
            env = dict(os.environ, RAYON_NUM_THREADS=threads)
            log = open(cmd[cmd.index("--out") + 1] + ".log", "w")
            running.append((name, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), time.perf_counter(), log))
        done = None
        while done is None:
            done = next((r for r in running if r[1].poll() is not None), None)
            if done is None:
                time.sleep(1)
        running.remove(done)
        name, proc, _, log = done
        log.close()
        if proc.returncode != 0:
            for _, other, _, _ in running:
                other.kill()
            sys.exit(f"training {name} failed; see {log.name}")


def finished(run_dir: str, steps: int) -> bool:
    try:
        with open(os.path.join(run_dir, "run.json")) as f:
            return json.load(f)["step"] == steps
    except (OSError, ValueError, KeyError):
        return False


def success(dpdata: str, run_dir: str, rollouts: int, occlude: str | None) -> float:
    cmd = [dpdata, "eval", run_dir, "--variant", "vision", "--episodes", str(rollouts),
           "--seed", str(FIRST_ROLLOUT), "--json"]
    if occlude:
        cmd += ["--occlude", occlude]
    return json.loads(run(cmd))["evaluation"]["success_rate"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--work", default="/tmp/dpdata-occlusion")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--rollouts", type=int, default=50)
    parser.add_argument("--sizes", default="8,12,16,20,24", help="patch sides in pixels (64x64 frames)")
    parser.add_argument("--erase", default="erase:p=0.5,scale=0.02-0.12,ratio=0.5-2,value=0")
    parser.add_argument("--parallel", type=int, default=2, help="trainings at once (one thread each)")
    parser.add_argument("--keep", action="store_true",
                        help="reuse --work: its dataset, and the runs that reached --steps")
    parser.add_argument("--train-flags", default="--batch-size 64 --lr 1e-3 --warmup 200 --seed 0 --crop 60,60")
    args = parser.parse_args()
    dpdata, work = args.dpdata, args.work
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work, exist_ok=True)

    raw, dataset, erased = (os.path.join(work, n) for n in ("raw", "dataset", "erased"))
    if not os.path.isdir(dataset):
        run([dpdata, "sample-data", "--format", "lerobot", "--variant", "vision", "--episodes",
             str(args.episodes), "--seed", str(SCENE_SEED), "--out", raw, "--overwrite"])
        chunks = os.path.join(work, "chunks.toml")
        with open(chunks, "w") as f:
            f.write("[chunks]\nstate_dims = [0, 1]\n")
        run([dpdata, "ingest", raw, "--config", chunks, "--out", dataset])
    # The materialized copies: the online recipe's erasing, two erased copies of every episode.
    fields = dict(kv.split("=") for kv in args.erase.split(":", 1)[1].split(","))
    lo_hi = lambda text: "[" + ", ".join(text.split("-")) + "]"
    augment = os.path.join(work, "erase.toml")
    with open(augment, "w") as f:
        f.write(f"seed = 0\n\n[[steps]]\nkind = \"erase\"\ncopies = 2\np = {fields['p']}\n"
                f"scale = {lo_hi(fields['scale'])}\nratio = {lo_hi(fields.get('ratio', '0.3-3.3'))}\n"
                f"value = {fields.get('value', '0')}\n")
    augment_s = None
    if not (args.keep and os.path.isdir(erased)):
        began = time.perf_counter()
        run([dpdata, "augment", dataset, "--config", augment, "--out", erased, "--overwrite"])
        augment_s = time.perf_counter() - began

    common = ["--encoder", "small", "--steps", str(args.steps), "--log-every", "500", *args.train_flags.split()]
    # The same settings without the camera's (`--crop` and the like need `--encoder`).
    flags = args.train_flags.split()
    state_flags = [f for i, f in enumerate(flags)
                   if not (f == "--crop" or (i > 0 and flags[i - 1] == "--crop"))]
    blind = [dpdata, "train", dataset, "--out", os.path.join(work, "state-only"), "--steps", str(args.steps),
             "--log-every", "500", *state_flags]
    recipes = {
        "plain": [dpdata, "train", dataset, "--out", os.path.join(work, "plain"), *common],
        "online erase": [dpdata, "train", dataset, "--out", os.path.join(work, "online"), *common,
                         "--augment", args.erase],
        "materialized erase": [dpdata, "train", erased, "--out", os.path.join(work, "materialized"), *common],
    }
    jobs = [*recipes.items(), ("state only", blind)]
    if args.keep:
        # Runs a previous invocation finished are kept (their wall time is then not known).
        jobs = [(name, cmd) for name, cmd in jobs if not finished(cmd[cmd.index("--out") + 1], args.steps)]
    train_all(jobs, args.parallel)
    # Each training's own figure ("trained RUN: ... in S s"), so kept runs report theirs too.
    seconds = {}
    for name, cmd in [*recipes.items(), ("state only", blind)]:
        with open(cmd[cmd.index("--out") + 1] + ".log") as f:
            found = re.findall(r" steps in ([0-9.]+) s ", f.read())
        seconds[name] = float(found[-1]) if found else float("nan")
    runs = {name: cmd[cmd.index("--out") + 1] for name, cmd in recipes.items()}
    # What the scene's geometry gives away without a camera: the same network on the state alone.
    blind_success = success(dpdata, blind[blind.index("--out") + 1], args.rollouts, None)

    sizes = [int(s) for s in args.sizes.split(",")]
    clean = {name: success(dpdata, r, args.rollouts, None) for name, r in runs.items()}
    study_size, occluded_plain = None, {}
    for size in sizes:
        occluded_plain[size] = success(dpdata, runs["plain"], args.rollouts, f"patch:{size}:moving")
        if clean["plain"] - occluded_plain[size] >= 0.2:
            study_size = size
            break
    size = study_size or sizes[-1]
    patch = f"patch:{size}:moving"
    occluded = {name: (occluded_plain[size] if name == "plain" else success(dpdata, r, args.rollouts, patch))
                for name, r in runs.items()}

    print(f"\nvision sample task: {args.episodes} demos, {args.steps} steps each, {args.rollouts} rollouts "
          f"from seed {FIRST_ROLLOUT} in held-out scenes; occluder {patch} on 64x64 frames")
    print(f"patch sizes tried on plain: " + ", ".join(f"{s}px {100 * v:.0f}%" for s, v in occluded_plain.items()))
    print(f"\n| recipe | clean | occluded ({patch}) | drop | train wall s |")
    print("|---|---|---|---|---|")
    for name in runs:
        print(f"| {name} | {100 * clean[name]:.0f} % | {100 * occluded[name]:.0f} % | "
              f"{100 * (clean[name] - occluded[name]):.0f} | {seconds[name]:.0f} |")
    print(f"| state only (no camera, for reference) | {100 * blind_success:.0f} % | {100 * blind_success:.0f} % | 0 | "
          f"{seconds['state only']:.0f} |")
    made = "kept from the last run" if augment_s is None else f"made by `dpdata augment` in {augment_s:.1f} s"
    print(f"\nmaterialized copies: {made} (two erased copies of every episode beside it)")
    drop = clean["plain"] - occluded["plain"]
    recovered = (occluded["online erase"] - occluded["plain"]) / drop if drop > 0 else float("nan")
    print(f"bar: plain clean >= 85 %: {'met' if clean['plain'] >= 0.85 else 'NOT met'} ({100 * clean['plain']:.0f} %)")
    print(f"bar: the patch costs >= 20 points: {'met' if study_size else 'NOT met'} ({100 * drop:.0f})")
    print(f"bar: online erasing recovers >= half the drop: {'met' if recovered >= 0.5 else 'NOT met'} "
          f"({100 * recovered:.0f} % recovered)")


if __name__ == "__main__":
    main()
