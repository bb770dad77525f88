"""Benchmark: embedding 1,000 distinct instructions with the frozen MiniLM and WordLlama encoders,
dpdata's Rust forward pass (`dpdata embed --json`) against the independent numpy reference
(text/python/reference.py, the one the parity goldens come from), on the same instructions.

dpdata's time is that of embedding 1,000 minus that of embedding one (both in one process each),
so the process start and the weights' load (printed apart) are left out, as they are on the numpy
side, whose model is loaded before the clock starts. Both sides also agree: the smallest cosine
between the two vectors of one instruction is printed.

usage: text.py --dpdata PATH [--encoders DIR] [-n 1000]
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "text", "python"))
import reference  # noqa: E402


def timed_embed(dpdata, encoder, texts, env):
    started = time.perf_counter()
    out = subprocess.run([dpdata, "embed", "--text-encoder", encoder, "--json", *texts],
                         check=True, capture_output=True, text=True, env=env).stdout
    return time.perf_counter() - started, json.loads(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dpdata", required=True)
    ap.add_argument("--encoders", default=os.environ.get("DPDATA_TEXT_ENCODERS", os.path.expanduser("~/.local/share/dpdata/text-encoders")))
    ap.add_argument("-n", type=int, default=1000)
    args = ap.parse_args()
    texts = reference.instructions(args.n)
    folders = {"minilm": "all-minilm-l6-v2", "wordllama": "wordllama-l2-256"}
    loaders = {"minilm": reference.load_minilm, "wordllama": reference.load_wordllama}
    for encoder, folder in folders.items():
        path = os.path.join(args.encoders, folder)
        if not os.path.isdir(path):
            print(f"text {encoder}: skipped, no encoder at {path} (make text-encoders)")
            continue
        env = dict(os.environ, DPDATA_TEXT_ENCODER=args.encoders)
        one_s, _ = timed_embed(args.dpdata, encoder, texts[:1], env)
        all_s, report = timed_embed(args.dpdata, encoder, texts, env)
        ours = np.array([item["vector"] for item in report["instructions"]], dtype=np.float32)
        model = loaders[encoder](path)
        started = time.perf_counter()
        theirs = reference.embed(model, texts)
        numpy_s = time.perf_counter() - started
        agree = float(np.min(np.sum(ours * theirs, axis=1)))
        dpdata_s = max(all_s - one_s, 1e-9)
        print(f"text {encoder}: {args.n} instructions | dpdata {dpdata_s:.3f} s = {args.n / dpdata_s:,.0f}/s "
              f"(start and load {one_s:.3f} s) | numpy {numpy_s:.3f} s = {args.n / numpy_s:,.0f}/s | "
              f"numpy / dpdata {numpy_s / dpdata_s:.2f}x | smallest cosine between the two {agree:.6f}", flush=True)


if __name__ == "__main__":
    main()
