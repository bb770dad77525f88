"""Benchmark: `dpdata augment` (the Push-T mirror across x + y = 512, then 2 randomly erased copies of
every original episode, 206 -> 824 episodes with their 96x96 camera) against numpy + PIL doing the same work on
the same dataset: read the frames (pyarrow), mirror agent and targets as points, refit the block pose
from its keypoints and recompute them, anti-transpose every image, erase (torchvision's algorithm)
and re-encode as PNG, write the frames parquet with stats and the relative-action chunks. Prints the
times and the ratio.

usage: augment.py --dpdata PATH [--zarr PATH] [--repeat N]
"""
import io
import math
import os
import random
import shutil
import subprocess
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pusht_ingest import best_of, create_indices, limits, pusht_arguments, window_rows

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
LOCAL = np.array([
    [9.27, 90.04], [-60.98, -1.19], [60.91, -1.39], [-0.27, 25.54], [-14.07, 122.82],
    [39.00, 32.86], [-39.97, 32.73], [-16.82, 62.86], [23.54, -1.70],
])


def mirror_keypoints(kp):
    """Rows of 9 keypoints: fit the pose, mirror it (theta' = pi/2 - theta), recompute."""
    world = kp.reshape(-1, 9, 2)
    lc = LOCAL.mean(0)
    wc = world.mean(1)
    l = LOCAL - lc
    w = world - wc[:, None, :]
    angle = np.arctan2((l[None, :, 0] * w[:, :, 1] - l[None, :, 1] * w[:, :, 0]).sum(1), (l[None] * w).sum((1, 2)))
    c, s = np.cos(angle), np.sin(angle)
    position = wc - np.stack([c * lc[0] - s * lc[1], s * lc[0] + c * lc[1]], 1)
    mirrored = np.stack([512 - position[:, 1], 512 - position[:, 0]], 1)
    angle = np.pi / 2 - angle
    c, s = np.cos(angle), np.sin(angle)
    rotated = np.stack([c[:, None] * LOCAL[None, :, 0] - s[:, None] * LOCAL[None, :, 1],
                        s[:, None] * LOCAL[None, :, 0] + c[:, None] * LOCAL[None, :, 1]], 2)
    return (rotated + mirrored[:, None, :]).reshape(-1, 18)


def erase(pixels, rng, scale=(0.005, 0.05), ratio=(0.5, 2.0), p=0.5):
    """torchvision RandomErasing on an HWC uint8 image, value 0."""
    if rng.random() >= p:
        return pixels
    h, w = pixels.shape[:2]
    for _ in range(10):
        area = h * w * rng.uniform(*scale)
        aspect = math.exp(rng.uniform(math.log(ratio[0]), math.log(ratio[1])))
        eh, ew = int(round(math.sqrt(area * aspect))), int(round(math.sqrt(area / aspect)))
        if eh < h and ew < w:
            i, j = rng.randrange(h - eh + 1), rng.randrange(w - ew + 1)
            out = pixels.copy()
            out[i:i + eh, j:j + ew] = 0
            return out
    return pixels


def png(pixels):
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def python_pipeline(dataset, out):
    table = pq.read_table(f"{dataset}/data/chunk-000/file-000.parquet")
    episode = table["episode_index"].to_numpy()
    state = np.asarray(table["observation.state"].combine_chunks().flatten()).reshape(-1, 20).astype(np.float64)
    action = np.asarray(table["action"].combine_chunks().flatten()).reshape(-1, 2).astype(np.float64)
    images = [np.asarray(Image.open(io.BytesIO(b["bytes"]))) for b in table["observation.image"].to_pylist()]
    mirrored_state = np.concatenate([mirror_keypoints(state[:, :18]), 512 - state[:, [19, 18]]], 1)
    mirrored_action = 512 - action[:, [1, 0]]
    mirrored_images = [f.transpose(1, 0, 2)[::-1, ::-1] for f in images]
    states, actions, pngs, episodes = [state, mirrored_state], [action, mirrored_action], [[png(f) for f in images], [png(f) for f in mirrored_images]], [episode, episode + 206]
    rng = random.Random(0)
    for copy in range(2):
        states.append(state)
        actions.append(action)
        pngs.append([png(erase(f, rng)) for f in images])
        episodes.append(episode + 412 + 206 * copy)
    obs = np.concatenate(states).astype(np.float32)
    act = np.concatenate(actions).astype(np.float32)
    ep = np.concatenate(episodes)
    order = np.argsort(ep, kind="stable")
    obs, act, ep = obs[order], act[order], ep[order]
    flat_png = [p for group in pngs for p in group]
    flat_png = [flat_png[i] for i in order]
    ends = np.cumsum(np.bincount(ep))
    starts = np.concatenate([[0], ends[:-1]])
    frame = np.arange(len(obs)) - starts[ep]
    columns = {
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(obs.reshape(-1)), 20),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(act.reshape(-1)), 2),
        "observation.image": pa.array([{"bytes": b, "path": None} for b in flat_png], type=pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
        "frame_index": pa.array(frame),
        "episode_index": pa.array(ep),
    }
    out_table = pa.table(columns)
    os.makedirs(f"{out}/data", exist_ok=True)
    writer = pq.ParquetWriter(f"{out}/data/file-000.parquet", out_table.schema, compression="snappy")
    for s, e in zip(starts, ends):
        writer.write_table(out_table.slice(s, e - s))
    writer.close()
    stats = {name: (values.min(0), values.max(0), values.mean(0), values.std(0)) for name, values in (("state", obs), ("action", act))}
    indices = create_indices(ends, 16, 1, 7)
    rows, pad = window_rows(indices, 16)
    current = rows[:, 1]
    act_w = act[rows] - obs[current][:, None, 18:20]
    a_scale, a_offset = limits(act_w.reshape(-1, 2))
    o_scale, o_offset = limits(obs[rows[:, :2]].reshape(-1, 20))
    chunks = pa.table({
        "obs": pa.FixedSizeListArray.from_arrays(pa.array((obs[rows[:, :2]] * o_scale + o_offset).astype(np.float32).reshape(-1)), 40),
        "action": pa.FixedSizeListArray.from_arrays(pa.array((act_w * a_scale + a_offset).astype(np.float32).reshape(-1)), 32),
    })
    pq.write_table(chunks, f"{out}/chunks.parquet")
    return len(ends), stats


def main():
    args = pusht_arguments(repeat=1)
    work = tempfile.mkdtemp(prefix="dpdata-bench-")
    try:
        dataset = f"{work}/pusht"
        subprocess.run([args.dpdata, "ingest", args.zarr, "--config", f"{ROOT}/presets/pusht.toml", "--out", dataset], check=True, stdout=subprocess.DEVNULL)
        config = f"{work}/augment.toml"
        with open(config, "w") as f:
            f.write(open(f"{ROOT}/presets/pusht-mirror.toml").read())
            f.write("\n[[steps]]\nkind = \"erase\"\nepisodes = \"0-205\"\ncopies = 2\np = 0.5\nscale = [0.005, 0.05]\nratio = [0.5, 2.0]\nvalue = 0\n")

        def ours():
            subprocess.run([args.dpdata, "augment", dataset, "--config", config, "--out", f"{work}/ours", "--overwrite"], check=True, stdout=subprocess.DEVNULL)

        def theirs():
            shutil.rmtree(f"{work}/theirs", ignore_errors=True)
            return python_pipeline(dataset, f"{work}/theirs")

        t_ours, _ = best_of(args.repeat, ours)
        t_py, (episodes, _) = best_of(args.repeat, theirs)
        assert episodes == 824, episodes
        print(f"augment Push-T (mirror + 2 erased copies, 206 -> 824 episodes with images); best of {args.repeat}; {os.cpu_count()} cores")
        print(f"{'job':<28}{'dpdata s':>10}{'python s':>10}{'ratio':>8}")
        print(f"{'mirror + erase x2':<28}{t_ours:>10.2f}{t_py:>10.2f}{t_py / t_ours:>7.1f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
