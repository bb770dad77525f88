"""Benchmark: embedding 1,000 distinct instructions with the frozen MiniLM and WordLlama encoders,
dpdata's Rust forward pass (text/benches/embed.rs, a release build, on every core) against the
independent numpy reference (text/python/reference.py, the one the parity goldens come from), on
the same instructions, each side's weights loaded before its clock starts. Both sides also agree:
the smallest cosine between the two vectors of one instruction is printed.

usage: text.py --ours PATH [--encoders DIR] [-n 1000]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
import json

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "text", "python"))
import reference  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ours", required=True, help="the binary of text/benches/embed.rs")
    ap.add_argument("--encoders", default=os.environ.get("DPDATA_TEXT_ENCODERS", os.path.expanduser("~/.local/share/dpdata/text-encoders")))
    ap.add_argument("-n", type=int, default=1000)
    args = ap.parse_args()
    texts = reference.instructions(args.n)
    folders = {"minilm": "all-minilm-l6-v2", "wordllama": "wordllama-l2-256"}
    loaders = {"minilm": reference.load_minilm, "wordllama": reference.load_wordllama}
    with tempfile.TemporaryDirectory(prefix="dpdata-text-") as work:
        listing = os.path.join(work, "texts.txt")
        with open(listing, "w") as f:
            f.write("\n".join(texts) + "\n")
        for encoder, folder in folders.items():
            path = os.path.join(args.encoders, folder)
            if not os.path.isdir(path):
                print(f"text {encoder}: skipped, no encoder at {path} (make text-encoders)")
                continue
            vectors = os.path.join(work, f"{encoder}.f32")
            env = dict(os.environ, DPDATA_TEXT_ENCODER=args.encoders)
            out = subprocess.run([args.ours, "--encoder", encoder, "--texts", listing, "--out", vectors],
                                 check=True, capture_output=True, text=True, env=env).stdout
            report = json.loads(out.strip().splitlines()[-1])
            ours = np.fromfile(vectors, dtype="<f4").reshape(args.n, -1)
            model = loaders[encoder](path)
            times = []
            for _ in range(3):
                started = time.perf_counter()
                theirs = reference.embed(model, texts)
                times.append(time.perf_counter() - started)
            numpy_s = sorted(times)[1]
            agree = float(np.min(np.sum(ours * theirs, axis=1)))
            dpdata_s = report["embed_s"]
            print(f"text {encoder}: {args.n} instructions | dpdata {dpdata_s:.3f} s = {args.n / dpdata_s:,.0f}/s "
                  f"({report['threads']} threads, weights loaded in {report['load_s']:.3f} s) | numpy {numpy_s:.3f} s = "
                  f"{args.n / numpy_s:,.0f}/s | numpy / dpdata {numpy_s / dpdata_s:.2f}x | smallest cosine "
                  f"between the two {agree:.6f}", flush=True)


if __name__ == "__main__":
    main()
