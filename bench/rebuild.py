"""Benchmark: `dpdata rebuild` over the sample task's logs (presets/sample.toml): a full build of N
logs; a rebuild after one log was touched (new modification time, same bytes: read again, not
ingested) and one added; one after a log's content changed and another was added (both ingested);
a rebuild with nothing changed; and one after the last added log is removed again, which ingests
nothing: the fixed cost of a build (the merge of every cached input, its read-back, the report and
the swap). Issue 20 asks the rebuild after 1 touched and 1 added to take at most 2/N of the full
build plus that fixed cost; that bound is printed for both incremental rebuilds.

usage: rebuild.py --dpdata PATH [--logs 50] [--repeat 3]
"""

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def timed(args):
    started = time.perf_counter()
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - started, json.loads(out)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--logs", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    runs = [scenario(args.dpdata, args.logs) for _ in range(args.repeat)]
    best = [min(run[i][0] for run in runs) for i in range(5)]
    full, touched, changed, unchanged, fixed = best
    print(f"best of {args.repeat} runs, {os.cpu_count()} cores")
    print(f"{'rebuild':<40}{'wall s':>8}{'read':>6}{'ingested':>10}")
    names = [f"full, {args.logs} logs", "1 touched + 1 added", "1 changed + 1 added", "nothing changed",
             "1 removed (a build, no ingest: fixed)"]
    for name, seconds, (_, report) in zip(names, best, runs[0]):
        print(f"{name:<40}{seconds:>8.3f}{len(report['read']):>6}{len(report['ingested']):>10}")
    bound = 2 / args.logs * full + fixed
    for name, seconds in [("1 touched + 1 added", touched), ("1 changed + 1 added", changed)]:
        print(f"{name}: {seconds:.3f} s against 2/{args.logs} of the full build plus the fixed cost, {bound:.3f} s "
              f"({'within' if seconds <= bound else 'over'}); {full / seconds:.1f}x faster than the full build")


def scenario(dpdata, count):
    """One full build, then the three rebuilds; gives (seconds, report) of each."""
    work = tempfile.mkdtemp(prefix="dpdata-rebuild-")
    try:
        logs, other = f"{work}/logs", f"{work}/other"
        subprocess.run([dpdata, "sample-data", "--out", logs, "--episodes", str(count)], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([dpdata, "sample-data", "--out", other, "--episodes", "2", "--seed", "7"], check=True, stdout=subprocess.DEVNULL)
        pipeline = f"{work}/pipeline.toml"
        with open(pipeline, "w") as f:
            f.write(f'inputs = ["logs/*.mcap"]\nconfig = "{ROOT}/presets/sample.toml"\nroot = "out"\n')
        rebuild = [dpdata, "rebuild", pipeline, "--json"]
        full = timed(rebuild)
        os.utime(f"{logs}/episode_000005.mcap", ns=(time.time_ns(), time.time_ns() + 1_000_000_000))
        shutil.copy(f"{other}/episode_000000.mcap", f"{logs}/episode_{count:06d}.mcap")
        touched = timed(rebuild)
        shutil.copy(f"{other}/episode_000001.mcap", f"{logs}/episode_000003.mcap")
        shutil.copy(f"{other}/episode_000000.mcap", f"{logs}/episode_{count + 1:06d}.mcap")
        changed = timed(rebuild)
        unchanged = timed(rebuild)
        os.remove(f"{logs}/episode_{count + 1:06d}.mcap")
        fixed = timed(rebuild)
        return [full, touched, changed, unchanged, fixed]
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
