"""Benchmark: `dpdata modes` (every Push-T episode's agent path resampled to 32 points, k-means with
k = 2..4 by silhouette, 4 restarts, written to dpdata/modes.parquet) and `dpdata episodes --where`
(the episode table from the metadata joined with the modes, filtered by SQL) on the 206 Push-T episodes,
against numpy + pyarrow doing the same work; then the clean compile time of polars with the features
dpdata uses (the crate only the CLI depends on). Prints the times and the ratios.

usage: modes.py --dpdata PATH [--zarr PATH] [--repeat N] [--skip-compile]
"""
import glob
import json
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pusht_ingest import best_of, pusht_arguments

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def kmeans(points, k, rng, iterations=50):
    """k-means++ seeding then Lloyd, as modes/src/kmeans.rs."""
    centers = [points[rng.integers(len(points))]]
    while len(centers) < k:
        d = np.min(((points[:, None, :] - np.array(centers)[None]) ** 2).sum(2), 1)
        centers.append(points[rng.choice(len(points), p=d / d.sum())])
    centers = np.array(centers)
    labels = np.zeros(len(points), int)
    for _ in range(iterations):
        new = ((points[:, None, :] - centers[None]) ** 2).sum(2).argmin(1)
        if (new == labels).all() and _ > 0:
            break
        labels = new
        for c in range(k):
            if (labels == c).any():
                centers[c] = points[labels == c].mean(0)
    return labels, ((points - centers[labels]) ** 2).sum()


def silhouette(points, labels, k):
    d = np.sqrt(((points[:, None, :] - points[None]) ** 2).sum(2))
    total = 0.0
    for i in range(len(points)):
        own = labels == labels[i]
        own[i] = False
        if not own.any():
            continue
        a = d[i, own].mean()
        b = min(d[i, labels == c].mean() for c in range(k) if c != labels[i] and (labels == c).any())
        total += (b - a) / max(a, b)
    return total / len(points)


def numpy_modes(dataset):
    files = sorted(glob.glob(f"{dataset}/data/*/*.parquet"))
    table = pa.concat_tables([pq.read_table(f, columns=["episode_index", "observation.state"]) for f in files])
    episodes = table["episode_index"].to_numpy()
    state = np.array(table["observation.state"].to_pylist(), dtype=np.float64)
    paths = []
    for e in np.unique(episodes):
        p = state[episodes == e][:, :2]
        t = np.linspace(0, len(p) - 1, 32)
        paths.append(np.stack([np.interp(t, np.arange(len(p)), p[:, d]) for d in range(2)], 1).ravel())
    paths = np.array(paths)
    rng = np.random.default_rng(0)
    best = None
    for k in range(2, 5):
        labels, _ = min((kmeans(paths, k, rng) for _ in range(4)), key=lambda r: r[1])
        score = silhouette(paths, labels, k)
        if best is None or score > best[0]:
            best = (score, labels)
    labels = best[1] if best[0] >= 0.5 else np.zeros(len(paths), int)
    out = os.path.join(tempfile.mkdtemp(), "modes.parquet")
    pq.write_table(pa.table({"episode_index": np.unique(episodes), "mode": labels}), out)
    return len(paths)


def pyarrow_episodes(dataset, length):
    files = sorted(glob.glob(f"{dataset}/meta/episodes/*/*.parquet"))
    meta = pa.concat_tables([pq.read_table(f, columns=["episode_index", "length", "dataset_from_index"]) for f in files])
    modes = pq.read_table(f"{dataset}/dpdata/modes.parquet")
    joined = meta.join(modes, "episode_index", join_type="left outer")
    return joined.filter(pc.greater(joined["length"], length)).num_rows


def main():
    args = pusht_arguments(repeat=3, extra=lambda p: p.add_argument("--skip-compile", action="store_true"))
    work = tempfile.mkdtemp()
    try:
        dataset = os.path.join(work, "pusht")
        subprocess.run([args.dpdata, "ingest", args.zarr, "--config", f"{ROOT}/presets/pusht.toml", "--out", dataset], check=True, stdout=subprocess.DEVNULL)
        run = lambda *a: json.loads(subprocess.run([args.dpdata, *a, "--json"], check=True, capture_output=True, text=True).stdout)
        t_ours, report = best_of(args.repeat, lambda: run("modes", dataset))
        t_np, count = best_of(args.repeat, lambda: numpy_modes(dataset))
        print(f"modes of {count} Push-T paths: dpdata {t_ours:.3f} s (a process), numpy {t_np:.3f} s (in this process) ({t_np / t_ours:.1f}x); {report['modes']} modes, shares {report['shares']}")
        t_ours, table = best_of(args.repeat, lambda: run("episodes", dataset, "--where", "length > 100"))
        t_pa, rows = best_of(args.repeat, lambda: pyarrow_episodes(dataset, 100))
        assert rows == len(table["rows"]), (rows, len(table["rows"]))
        print(f"episodes --where 'length > 100' ({rows} rows): dpdata {t_ours:.3f} s (a process: start, manifest, stats, modes, "
              f"polars SQL), pyarrow {t_pa:.3f} s (in this process: the episode list joined with the modes) ({t_pa / t_ours:.2f}x)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if not args.skip_compile:
        target = tempfile.mkdtemp()
        try:
            started = time.perf_counter()
            subprocess.run(["cargo", "build", "--release", "-p", "polars"], cwd=ROOT, check=True,
                           env={**os.environ, "CARGO_TARGET_DIR": target}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            print(f"clean release build of polars (lazy, sql) and its dependencies: {time.perf_counter() - started:.0f} s")
        finally:
            shutil.rmtree(target, ignore_errors=True)


if __name__ == "__main__":
    main()
