"""Benchmark: does ingest memory grow with the dataset? `dpdata ingest` of the sample task's logs at
two sizes (one MCAP file per episode, 64x64 camera, presets/sample.toml), with each run's wall time
and peak resident memory, and the ratio of the peaks (issue 22 asks for at most 1.5x at 8x the
episodes).

usage: ingest_memory.py --dpdata PATH [--episodes 1600,12800]
"""

import argparse
import os
import shutil
import subprocess
import tempfile
import time

from peak_rss import run_measured

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--episodes", default="1600,12800")
    args = parser.parse_args()
    sizes = [int(n) for n in args.episodes.split(",")]
    work = tempfile.mkdtemp(prefix="dpdata-bench-")
    peaks = []
    print(f"{'episodes':>9}{'input MB':>10}{'wall s':>8}{'peak RSS MB':>13}")
    try:
        for episodes in sizes:
            logs = f"{work}/logs-{episodes}"
            subprocess.run([args.dpdata, "sample-data", "--out", logs, "--episodes", str(episodes)], check=True, stdout=subprocess.DEVNULL)
            size = sum(os.path.getsize(os.path.join(logs, f)) for f in os.listdir(logs)) / 1e6
            started = time.perf_counter()
            code, stderr, peak = run_measured([args.dpdata, "ingest", logs, "--config", f"{ROOT}/presets/sample.toml", "--out", f"{work}/out-{episodes}"])
            wall = time.perf_counter() - started
            if code != 0:
                raise SystemExit(f"dpdata ingest failed:\n{stderr}")
            peaks.append(peak)
            print(f"{episodes:>9}{size:>10.0f}{wall:>8.1f}{peak:>13.0f}")
            shutil.rmtree(logs)
        if len(peaks) > 1:
            print(f"peak RSS ratio, {sizes[-1]} to {sizes[0]} episodes: {peaks[-1] / peaks[0]:.2f}x (issue 22's bar: 1.5x)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
