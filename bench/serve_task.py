"""Benchmark: one `dpdata serve` request with a new instruction, timed end to end (the request
line written, the reply line read), against a request that repeats the instruction before it (the
embedding kept) and against the numpy reference embedding the one new sentence.

It trains a short `small` run with `--text-encoder minilm` on the language sample task (the
figures are of serving, not of the policy), starts `dpdata serve RUN`, and sends --requests
requests of each kind, alternating. Prints the medians and the time to the first reply (process
start, the run's and the encoder's load, the first embedding).

usage: serve_task.py --dpdata PATH [--encoders DIR] [--requests 30]
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "text", "python"))
import reference  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dpdata", required=True)
    ap.add_argument("--encoders", default=os.environ.get("DPDATA_TEXT_ENCODERS", os.path.expanduser("~/.local/share/dpdata/text-encoders")))
    ap.add_argument("--requests", type=int, default=30)
    args = ap.parse_args()
    minilm = os.path.join(args.encoders, "all-minilm-l6-v2")
    if not os.path.isdir(minilm):
        print(f"serve_task: skipped, no encoder at {minilm} (make text-encoders)")
        return
    env = dict(os.environ, DPDATA_TEXT_ENCODER=args.encoders)
    work = tempfile.mkdtemp(prefix="dpdata-serve-task-")
    try:
        quiet = dict(check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        subprocess.run([args.dpdata, "sample-data", "--format", "lerobot", "--variant", "language",
                        "--episodes", "20", "--seed", "1", "--out", f"{work}/raw"], **quiet)
        with open(f"{work}/chunks.toml", "w") as f:
            f.write('[chunks]\nstate_dims = [0, 1]\naction = "relative"\nrelative_to = "observation.state"\n')
        subprocess.run([args.dpdata, "ingest", f"{work}/raw", "--config", f"{work}/chunks.toml", "--out", f"{work}/data"], **quiet)
        subprocess.run([args.dpdata, "train", f"{work}/data", "--out", f"{work}/run", "--text-encoder", "minilm",
                        "--preset", "small", "--steps", "20", "--json"], **quiet)
        started = time.perf_counter()
        server = subprocess.Popen([args.dpdata, "serve", f"{work}/run"], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        texts = reference.instructions(args.requests)

        def ask(task, i):
            t0 = time.perf_counter()
            server.stdin.write(json.dumps({"id": i, "obs": [[0.5, 0.12]], "seed": i, "task": task}) + "\n")
            server.stdin.flush()
            reply = json.loads(server.stdout.readline())
            assert "actions" in reply, reply
            return time.perf_counter() - t0

        ask("go around the left side of the obstacle", 0)
        first = time.perf_counter() - started
        new, same = [], []
        for i, task in enumerate(texts):
            new.append(ask(task, 2 * i + 1))
            same.append(ask(task, 2 * i + 2))
        server.stdin.close()
        server.wait()
        model = reference.load_minilm(minilm)
        numpy_one = []
        for task in texts:
            t0 = time.perf_counter()
            reference.embed(model, [task])
            numpy_one.append(time.perf_counter() - t0)
        ms = lambda v: 1000 * statistics.median(v)  # noqa: E731
        print(f"serve_task: first reply {first:.2f} s (start, load, embed) | request with a new instruction "
              f"{ms(new):.1f} ms | the same instruction again {ms(same):.1f} ms | new - same {ms(new) - ms(same):.1f} ms "
              f"| numpy reference, one sentence {ms(numpy_one):.1f} ms (medians of {args.requests})", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
