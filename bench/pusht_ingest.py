"""Benchmark: `dpdata ingest` of the Push-T zarr against the same job in Python (zarr + numpy with
diffusion_policy's sampler logic + pyarrow), low-dim and with the camera. Prints the times and ratios.

usage: pusht_ingest.py --dpdata PATH [--zarr PATH] [--repeat N]
"""
import argparse
import hashlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr

from peak_rss import run_measured

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def create_indices(episode_ends, horizon, pad_before, pad_after):
    """diffusion_policy.common.sampler.create_indices (its numba kernel, in plain Python)."""
    indices = []
    start = 0
    for end in episode_ends:
        length = end - start
        for idx in range(-pad_before, length - horizon + pad_after + 1):
            buffer_start = max(idx, 0) + start
            buffer_end = min(idx + horizon, length) + start
            sample_start = buffer_start - (idx + start)
            sample_end = horizon - ((idx + horizon + start) - buffer_end)
            indices.append((buffer_start, buffer_end, sample_start, sample_end))
        start = end
    return np.array(indices, dtype=np.int64)


def window_rows(indices, horizon):
    """Buffer row of every window row, edge frames repeated (SequenceSampler.sample_sequence)."""
    k = np.arange(horizon)[None, :]
    bs, be, ss, se = (indices[:, i : i + 1] for i in range(4))
    rows = bs + np.clip(k - ss, 0, None)
    rows = np.where(k >= se, be - 1, rows)
    return rows, (k < ss) | (k >= se)


def limits(x):
    lo, hi = x.min(axis=0), x.max(axis=0)
    rng = hi - lo
    ignore = rng < 1e-4
    rng[ignore] = 2
    scale = 2 / rng
    offset = -1 - scale * lo
    offset[ignore] = -lo[ignore]
    return scale, offset


def python_pipeline(zarr_path, out, images):
    group = zarr.open_group(zarr_path, mode="r")
    ends = group["meta"]["episode_ends"][:]
    keypoint = group["data"]["keypoint"][:]
    state = group["data"]["state"][:]
    action = group["data"]["action"][:]
    obs = np.concatenate([keypoint.reshape(len(keypoint), -1), state[:, :2]], axis=1).astype(np.float32)
    n = len(obs)
    episode = np.repeat(np.arange(len(ends)), np.diff(np.concatenate([[0], ends])))
    starts = np.concatenate([[0], ends[:-1]])
    frame = np.arange(n) - starts[episode]
    columns = {
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(obs.reshape(-1)), 20),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), 2),
        "timestamp": pa.array((frame / 10).astype(np.float32)),
        "frame_index": pa.array(frame),
        "episode_index": pa.array(episode),
        "index": pa.array(np.arange(n)),
        "task_index": pa.array(np.zeros(n, dtype=np.int64)),
    }
    if images:
        from PIL import Image

        img = group["data"]["img"][:]
        pngs = []
        for f in np.clip(np.round(img), 0, 255).astype(np.uint8):
            buffer = io.BytesIO()
            Image.fromarray(f).save(buffer, format="PNG", compress_level=1)
            pngs.append({"bytes": buffer.getvalue(), "path": None})
        columns["observation.image"] = pa.array(pngs, type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
    table = pa.table(columns)
    os.makedirs(f"{out}/data", exist_ok=True)
    writer = pq.ParquetWriter(f"{out}/data/file-000.parquet", table.schema, compression="snappy")
    for s, e in zip(starts, ends):
        writer.write_table(table.slice(s, e - s))
    writer.close()
    # Chunks: To=2, Tp=16, Ta=8; relative actions against the agent position; limits normalizer.
    indices = create_indices(ends, 16, 1, 7)
    rows, pad = window_rows(indices, 16)
    current = rows[:, 1]
    obs_w = obs[rows[:, :2]]
    act_w = action[rows] - obs[current][:, None, 18:20]
    o_scale, o_offset = limits(obs_w.reshape(-1, 20))
    a_scale, a_offset = limits(act_w.reshape(-1, 2))
    obs_n = (obs_w * o_scale + o_offset).astype(np.float32)
    act_n = (act_w * a_scale + a_offset).astype(np.float32)
    chunks = pa.table({
        "episode_index": pa.array(episode[current]),
        "frame_index": pa.array(frame[current]),
        "obs": pa.FixedSizeListArray.from_arrays(pa.array(obs_n.reshape(-1)), 40),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(act_n.reshape(-1)), 32),
        "action_is_pad": pa.FixedSizeListArray.from_arrays(pa.array(pad.reshape(-1)), 16),
    })
    pq.write_table(chunks, f"{out}/chunks.parquet")
    return len(indices)


def floor_parts(dpdata, zarr_path, ours, work, repeat):
    """What no ingest of the low-dim job can skip, each part best of `repeat`: starting a process
    (`dpdata --version`: exec and dynamic linking), reading and decompressing the arrays it maps
    (zarr + numcodecs, C), and writing the bytes of dpdata's output files, each fsynced and the
    folder renamed into place, as dpdata writes them. Also the provenance sha256 of every file of
    the input, which dpdata hashes on a thread of its own beside the rest."""

    def start():
        subprocess.run([dpdata, "--version"], check=True, stdout=subprocess.DEVNULL)

    def read():
        group = zarr.open_group(zarr_path, mode="r")
        return [group["meta"]["episode_ends"][:], group["data"]["keypoint"][:], group["data"]["state"][:], group["data"]["action"][:]]

    files = []
    for folder, _, names in os.walk(ours):
        for name in names:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                files.append((os.path.relpath(path, ours), f.read()))

    def write():
        staged, final = f"{work}/floor.partial", f"{work}/floor"
        shutil.rmtree(final, ignore_errors=True)
        for rel, data in files:
            path = os.path.join(staged, rel)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        fd = os.open(staged, os.O_RDONLY)
        os.fsync(fd)
        os.close(fd)
        os.rename(staged, final)

    def hash_input():
        for folder, _, names in sorted(os.walk(zarr_path)):
            for name in sorted(names):
                with open(os.path.join(folder, name), "rb") as f:
                    hashlib.sha256(f.read()).digest()

    parts = {name: best_of(repeat, job)[0] for name, job in [("start", start), ("read", read), ("write", write), ("hash", hash_input)]}
    return parts, sum(len(d) for _, d in files)


def best_of(repeat, job):
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        result = job()
        times.append(time.perf_counter() - started)
    return min(times), result


def pusht_arguments(repeat, extra=None):
    """--dpdata, --zarr (the fixtures' Push-T replay buffer) and --repeat, and `extra(parser)`'s own;
    exits naming the zarr when it is not there."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--zarr", default=os.environ.get("DPDATA_FIXTURES", os.path.join(ROOT, "../shared/fixtures")) + "/pusht/pusht_cchi_v7_replay.zarr")
    parser.add_argument("--repeat", type=int, default=repeat)
    if extra:
        extra(parser)
    args = parser.parse_args()
    if not os.path.isdir(args.zarr):
        sys.exit(f"no Push-T zarr at {args.zarr} (set DPDATA_FIXTURES)")
    return args


def main():
    args = pusht_arguments(repeat=3)
    work = tempfile.mkdtemp(prefix="dpdata-bench-")
    print(f"Push-T zarr: {args.zarr}; best of {args.repeat}; {os.cpu_count()} cores")
    print(f"{'job':<28}{'dpdata s':>10}{'python s':>10}{'ratio':>8}{'dpdata peak RSS':>18}")
    try:
        for label, config, images in [("low-dim (obs 20, action 2)", f"{HERE}/pusht_lowdim.toml", False), ("with 96x96 camera (PNG)", f"{ROOT}/presets/pusht.toml", True)]:
            peaks = []

            def ours():
                out = f"{work}/ours"
                code, stderr, peak = run_measured([args.dpdata, "ingest", args.zarr, "--config", config, "--out", out, "--overwrite"])
                if code != 0:
                    sys.exit(f"dpdata ingest failed:\n{stderr}")
                peaks.append(peak)
                return out

            def theirs():
                out = f"{work}/theirs"
                shutil.rmtree(out, ignore_errors=True)
                return python_pipeline(args.zarr, out, images)

            t_ours, out = best_of(args.repeat, ours)
            t_py, windows = best_of(args.repeat, theirs)
            assert windows == 24208, windows
            print(f"{label:<28}{t_ours:>10.3f}{t_py:>10.3f}{t_py / t_ours:>7.1f}x{max(peaks):>15.0f} MB")
            if not images:
                parts, size = floor_parts(args.dpdata, args.zarr, out, work, max(args.repeat, 5))
                floor = parts["start"] + parts["read"] + parts["write"]
                print(f"  floor {floor:.3f} s: start a process {parts['start']:.3f} s, read and decompress the arrays "
                      f"{parts['read']:.3f} s, write dpdata's {size / 1e6:.1f} MB of output with fsync {parts['write']:.3f} s; "
                      f"dpdata / floor {t_ours / floor:.2f}x (besides: the input's sha256, {parts['hash']:.3f} s on one core)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
