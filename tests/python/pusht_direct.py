"""gym-pusht driven directly, without dpdata: the references `dpdata eval --env pusht` is checked
against.

usage: pusht_direct.py replay ZARR N     the first N demos of the Push-T zarr replayed open loop from
                                         their recorded first state (angle set before position)
       pusht_direct.py random N SEED     N episodes of uniform random targets from seeded resets
       pusht_direct.py render ZARR N     the first N demos' first states restored and rendered
Prints one JSON object: `max_coverage` per episode (up to the step the coverage passes 0.95, where
gym-pusht ends an episode; at most 300 steps for random) and their mean max reward clip(cov/0.95);
for render, `mean_abs_diff` per episode between gym-pusht's 96x96 observation render and the
zarr's recorded image of the same state (0-255 units).
"""
import json
import os
import sys

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np
from gym_pusht.envs.pusht import PushTEnv


def run(env, actions):
    best = env._get_coverage()
    for action in actions:
        if best > 0.95:
            break
        _, _, _, _, info = env.step(np.asarray(action, dtype=np.float64))
        best = max(best, info["coverage"])
    return best


def restore(env, s):
    env.reset(seed=0)
    env.agent.position = [s[0], s[1]]
    env.block.angle = s[4]
    env.block.position = [s[2], s[3]]
    env.space.step(env.dt)


def main(mode, *args):
    env = PushTEnv(obs_type="state")
    coverages = []
    if mode == "render":
        import zarr

        group = zarr.open_group(args[0], mode="r")
        ends = group["meta"]["episode_ends"][:]
        starts = [0, *ends[: int(args[1]) - 1]]
        diffs = []
        for start in starts:
            restore(env, group["data"]["state"][start].astype(np.float64))
            frame = env._render().astype(np.float64)
            diffs.append(float(np.abs(frame - group["data"]["img"][start].astype(np.float64)).mean()))
        print(json.dumps({"mean_abs_diff": diffs}))
        return
    if mode == "replay":
        import zarr

        group = zarr.open_group(args[0], mode="r")
        ends = group["meta"]["episode_ends"][:]
        state, action = group["data"]["state"][:], group["data"]["action"][:]
        start = 0
        for end in ends[: int(args[1])]:
            restore(env, state[start].astype(np.float64))
            coverages.append(run(env, action[start:end - 1]))
            start = end
    else:
        rng = np.random.default_rng(int(args[1]))
        for i in range(int(args[0])):
            env.reset(seed=int(args[1]) + i)
            coverages.append(run(env, rng.uniform(0, 512, size=(300, 2))))
    rewards = [min(max(c / 0.95, 0.0), 1.0) for c in coverages]
    print(json.dumps({"max_coverage": coverages, "mean_max_reward": float(np.mean(rewards))}))


if __name__ == "__main__":
    main(*sys.argv[1:])
