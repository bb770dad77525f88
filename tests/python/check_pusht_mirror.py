"""Renders gym-pusht at the states of a dpdata Push-T dataset (presets/pusht.toml layout) and compares
the render with the dataset's own 96x96 camera frames. The state of a frame is the agent (dims 18, 19)
and the block pose fitted from its 9 keypoints (dims 0-17; least squares, diffusion_policy's block-frame
keypoints), restored angle first as the data was recorded.

usage: check_pusht_mirror.py DATASET EPISODES
EPISODES: comma-separated episode indices; frame 0 and the last frame of each are compared.
Prints one JSON object: per episode the mean absolute pixel difference (0-255) and the share of pixels
that differ by more than 64 in some channel.
"""
import glob
import io
import json
import sys

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame greets on stdout otherwise

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from gym_pusht.envs.pusht import PushTEnv

LOCAL = np.array([
    [9.27, 90.04], [-60.98, -1.19], [60.91, -1.39], [-0.27, 25.54], [-14.07, 122.82],
    [39.00, 32.86], [-39.97, 32.73], [-16.82, 62.86], [23.54, -1.70],
])


def fit(keypoints):
    """(x, y, angle) with keypoints = R(angle) LOCAL + (x, y)."""
    world = keypoints.reshape(9, 2)
    lc, wc = LOCAL.mean(0), world.mean(0)
    l, w = LOCAL - lc, world - wc
    angle = np.arctan2((l[:, 0] * w[:, 1] - l[:, 1] * w[:, 0]).sum(), (l * w).sum())
    c, s = np.cos(angle), np.sin(angle)
    position = wc - np.array([c * lc[0] - s * lc[1], s * lc[0] + c * lc[1]])
    return position[0], position[1], angle


def render(env, state):
    env.reset(seed=0)
    env.agent.position = [float(state[0]), float(state[1])]
    env.block.angle = float(state[4])
    env.block.position = [float(state[2]), float(state[3])]
    env.space.step(env.dt)
    return np.asarray(env.get_obs(), dtype=np.uint8)


def main(root, episodes):
    table = pa.concat_tables([pq.read_table(f) for f in sorted(glob.glob(f"{root}/data/*/*.parquet"))])
    episode_index = table["episode_index"].to_numpy()
    env = PushTEnv(obs_type="pixels")
    out = {}
    for e in episodes:
        rows = np.flatnonzero(episode_index == e)
        diffs, far = [], []
        for row in (rows[0], rows[-1]):
            state = np.asarray(table["observation.state"][int(row)].as_py(), dtype=np.float64)
            x, y, angle = fit(state[:18])
            ours = np.asarray(Image.open(io.BytesIO(table["observation.image"][int(row)]["bytes"].as_py())).convert("RGB"))
            sim = render(env, [state[18], state[19], x, y, angle])
            d = np.abs(ours.astype(np.int16) - sim.astype(np.int16))
            diffs.append(float(d.mean()))
            far.append(float((d.max(axis=2) > 64).mean()))
        out[str(e)] = {"mean_abs": max(diffs), "far_share": max(far)}
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], [int(e) for e in sys.argv[2].split(",")])
