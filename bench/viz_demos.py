"""Benchmark: `dpdata viz demos` on every episode of a dataset against the same recording written with
the Python rerun-sdk of the same version, two ways: column-wise (`rr.send_columns`, what dpdata does)
and row-wise, one `rr.log` per frame and feature as LeRobot's `visualize_dataset.py` logs. Both Python
anchors read the dataset with pyarrow and log the stored PNG bytes as encoded images (no decoding).
Prints seconds per 1,000 frames and the ratios. Without --dataset, the Push-T zarr (206 episodes, 25,650
frames with the 96x96 camera) is first ingested with presets/pusht.toml.

usage: viz_demos.py --dpdata PATH [--dataset DIR | --zarr PATH] [--repeat N]
"""
import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import rerun as rr

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SKIP = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def short_name(feature):
    for prefix in ("observation.images.", "observation."):
        if feature.startswith(prefix):
            return feature[len(prefix):]
    return feature


def load(root):
    info = json.load(open(os.path.join(root, "meta/info.json")))
    files = sorted(glob.glob(os.path.join(root, "data/**/*.parquet"), recursive=True))
    return info, [pq.read_table(f) for f in files]


def episodes_of(tables):
    for t in tables:
        ids = t.column("episode_index").to_numpy()
        for e in np.unique(ids):
            yield int(e), t.filter(pc.equal(t.column("episode_index"), e))


def names_of(feature, dim):
    names = feature.get("names")
    return names if isinstance(names, list) and len(names) == dim else [str(i) for i in range(dim)]


def python_columns(root, out):
    info, tables = load(root)
    rec = rr.RecordingStream("dpdata-bench")
    rec.save(out)
    frames = 0
    for e, ep in episodes_of(tables):
        n = ep.num_rows
        frames += n
        times = [rr.TimeColumn("frame", sequence=np.arange(n)),
                 rr.TimeColumn("time", duration=np.arange(n) / info["fps"])]
        for name, feature in info["features"].items():
            if name in SKIP:
                continue
            if feature["dtype"] == "image":
                blobs = [s["bytes"] for s in ep.column(name).to_pylist()]
                rec.send_columns(f"episodes/{e}/images/{short_name(name)}", indexes=times,
                                 columns=rr.EncodedImage.columns(blob=blobs, media_type=["image/png"] * n))
            elif feature["dtype"] in ("float32", "float64"):
                dim = int(np.prod(feature["shape"]))
                values = np.array(ep.column(name).to_pylist(), dtype=np.float64).reshape(n, dim)
                for d, dim_name in enumerate(names_of(feature, dim)):
                    entity = f"episodes/{e}/{short_name(name)}/{dim_name}"
                    rec.log(entity, rr.SeriesLines(names=dim_name), static=True)
                    rec.send_columns(entity, indexes=times, columns=rr.Scalars.columns(scalars=values[:, d]))
    rec.flush()
    del rec
    return frames


def python_rows(root, out):
    info, tables = load(root)
    rec = rr.RecordingStream("dpdata-bench")
    rec.save(out)
    frames = 0
    for e, ep in episodes_of(tables):
        columns = {name: ep.column(name).to_pylist() for name in ep.column_names}
        for f in range(ep.num_rows):
            frames += 1
            rec.set_time("frame", sequence=f)
            rec.set_time("time", duration=f / info["fps"])
            for name, feature in info["features"].items():
                if name in SKIP:
                    continue
                if feature["dtype"] == "image":
                    rec.log(f"episodes/{e}/images/{short_name(name)}",
                            rr.EncodedImage(contents=columns[name][f]["bytes"], media_type="image/png"))
                elif feature["dtype"] in ("float32", "float64"):
                    value = columns[name][f]
                    value = value if isinstance(value, list) else [value]
                    for d, dim_name in enumerate(names_of(feature, len(value))):
                        rec.log(f"episodes/{e}/{short_name(name)}/{dim_name}", rr.Scalars(value[d]))
    rec.flush()
    del rec
    return frames


def best(repeat, job):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = job()
        times.append(time.perf_counter() - start)
    return min(times), result


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--dataset")
    parser.add_argument("--zarr", default=os.environ.get("DPDATA_FIXTURES", os.path.join(ROOT, "../shared/fixtures"))
                        + "/pusht/pusht_cchi_v7_replay.zarr")
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.dataset is None:
            args.dataset = os.path.join(tmp, "pusht")
            subprocess.run([args.dpdata, "ingest", args.zarr, "--config", os.path.join(ROOT, "presets/pusht.toml"),
                            "--out", args.dataset], check=True, capture_output=True)
        ours_rrd = os.path.join(tmp, "ours.rrd")

        def ours():
            out = subprocess.run([args.dpdata, "viz", "demos", args.dataset, "--save", ours_rrd, "--json"],
                                 check=True, capture_output=True, text=True)
            return json.loads(out.stdout)["demos"]["frames"]

        t_ours, frames = best(args.repeat, ours)
        t_cols, frames_cols = best(args.repeat, lambda: python_columns(args.dataset, os.path.join(tmp, "cols.rrd")))
        t_rows, frames_rows = best(1, lambda: python_rows(args.dataset, os.path.join(tmp, "rows.rrd")))
        if not frames == frames_cols == frames_rows:
            sys.exit(f"frame counts differ: {frames} {frames_cols} {frames_rows}")
        sizes = {k: os.path.getsize(os.path.join(tmp, f"{k}.rrd")) for k in ("ours", "cols", "rows")}
    per = lambda t: 1000 * t / frames
    print(f"viz demos, {frames} frames of {args.dataset} (best of {args.repeat}; rows once):")
    print(f"  dpdata viz demos        {t_ours:7.2f} s  {per(t_ours):6.3f} s per 1,000 frames  ({sizes['ours'] / 1e6:.1f} MB)")
    print(f"  python send_columns     {t_cols:7.2f} s  {per(t_cols):6.3f} s per 1,000 frames  ({sizes['cols'] / 1e6:.1f} MB)"
          f"  ratio {t_cols / t_ours:.2f}x")
    print(f"  python rr.log per frame {t_rows:7.2f} s  {per(t_rows):6.3f} s per 1,000 frames  ({sizes['rows'] / 1e6:.1f} MB)"
          f"  ratio {t_rows / t_ours:.2f}x")


if __name__ == "__main__":
    main()
