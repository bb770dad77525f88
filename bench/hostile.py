"""Benchmark: hostile input. The crafted MCAPs of tests/python/make_hostile_mcaps.py (a 40-level type
diamond, a 20,000-type chain, a huge fixed array, lying counts, a 2^63 ns time span), the regression
files under ingest/tests/hostile/mcap and cuts of a one-chunk log, through `dpdata inspect`, `ingest`
and `cat`, each timed with its peak resident memory, beside the reference reader (pip `mcap` with
`mcap-ros2-support` decoding every message) on the same files. Prints the slowest and largest run per
command and the time ratio; the bar is 2 s and 1 GiB for every dpdata run.

usage: hostile.py --dpdata PATH
"""
import argparse
import glob
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

REFERENCE = """
import sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
n = 0
try:
    with open(sys.argv[1], "rb") as f:
        for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n += 1
except Exception as e:
    print(type(e).__name__, file=sys.stderr)
    sys.exit(1)
"""


def measured(command):
    """Runs command under /usr/bin/time; returns (exit code, seconds, peak KiB)."""
    with tempfile.NamedTemporaryFile("r") as out:
        try:
            status = subprocess.run(
                ["/usr/bin/time", "-f", "%e %M", "-o", out.name, *command],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                timeout=120,
            ).returncode
        except subprocess.TimeoutExpired:
            return "hung", 120.0, 0
        seconds, kib = out.read().split()[-2:]
        return status, float(seconds), int(kib)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    args = parser.parse_args()
    python = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([python, os.path.join(ROOT, "tests/python/make_hostile_mcaps.py"), tmp], check=True)
        subprocess.run([args.dpdata, "sample-data", "--out", os.path.join(tmp, "logs"), "--episodes", "1"],
                       check=True, stdout=subprocess.DEVNULL)
        one = os.path.join(tmp, "one.mcap")
        subprocess.run([python, os.path.join(ROOT, "tests/python/rechunk_mcap.py"),
                        os.path.join(tmp, "logs/episode_000000.mcap"), one, "zstd", "40"], check=True)
        data = open(one, "rb").read()
        files = sorted(glob.glob(os.path.join(tmp, "*.mcap")))
        for percent in (30, 60, 90):
            cut = os.path.join(tmp, f"cut{percent}.mcap")
            open(cut, "wb").write(data[: len(data) * percent // 100])
            files.append(cut)
        files += sorted(glob.glob(os.path.join(ROOT, "ingest/tests/hostile/mcap/*")))
        config = os.path.join(ROOT, "presets/sample.toml")
        worst = {}
        print(f"{'file':40} {'command':8} {'exit':>5} {'s':>7} {'MiB':>7}")
        for path in files:
            out = os.path.join(tmp, "dataset")
            runs = {
                "inspect": [args.dpdata, "inspect", path],
                "ingest": [args.dpdata, "ingest", path, "--config", config, "--out", out, "--overwrite"],
                "cat": [args.dpdata, "cat", path],
                "anchor": [python, "-c", REFERENCE, path],
            }
            for name, command in runs.items():
                status, seconds, kib = measured(command)
                print(f"{os.path.basename(path):40} {name:8} {status!s:>5} {seconds:7.2f} {kib / 1024:7.1f}")
                was = worst.get(name, (0.0, 0))
                worst[name] = (max(was[0], seconds), max(was[1], kib))
                if name != "anchor" and status not in (0, 1):
                    print(f"  FAIL: dpdata {name} ended with {status}")
        print()
        for name, (seconds, kib) in worst.items():
            print(f"slowest {name}: {seconds:.2f} s, largest {kib / 1024:.1f} MiB")
        ours = max(worst[n][0] for n in ("inspect", "ingest", "cat"))
        print(f"slowest dpdata run / slowest anchor run: {ours / max(worst['anchor'][0], 0.01):.2f}")
        print(f"bar: every dpdata run under 2 s and 1024 MiB: {'met' if ours < 2 and max(worst[n][1] for n in ('inspect', 'ingest', 'cat')) < 1 << 20 else 'NOT met'}")


if __name__ == "__main__":
    main()
