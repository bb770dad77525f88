"""dpdata's one bridge to gym-pusht (pinned gym-pusht==0.1.8), run by the embedded Python of
`dpdata augment --validate pusht` and `dpdata eval --env pusht`. A recorded state is restored
exactly as the data was recorded: the block's angle set before its position, so pymunk does not
rotate it about its centre of gravity (gym-pusht's own `reset_to_state` sets them the other way
round and moves the block up to 90 px). Observations are built in Rust; nothing here decides
validity or success."""
import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame greets on stdout otherwise

import numpy as np
from gym_pusht.envs.pusht import PushTEnv


def restore(env, state):
    """Puts the agent and block at `state` = [agent_x, agent_y, block_x, block_y, block_angle],
    after a reset with seed 0 (so nothing of the environment before is left)."""
    env.reset(seed=0)
    env.agent.position = [float(state[0]), float(state[1])]
    env.block.angle = float(state[4])
    env.block.position = [float(state[2]), float(state[3])]
    env.space.step(env.dt)


_ENV = None


def replay(episodes):
    """For each (first state, actions): restore, step every action; the final state and the largest
    coverage reached (the start state's included). One environment serves every call."""
    global _ENV
    if _ENV is None:
        _ENV = PushTEnv(obs_type="state")
    out = []
    for state, actions in episodes:
        restore(_ENV, state)
        coverage = _ENV._get_coverage()
        obs = _ENV.get_obs()
        for action in actions:
            obs, _, _, _, info = _ENV.step(np.asarray(action, dtype=np.float64))
            coverage = max(coverage, info["coverage"])
        out.append(([float(v) for v in obs], float(coverage)))
    return out


class Batch:
    """One environment per start, a seed (gym-pusht's own random reset) or a restored state;
    `states()` and `step()` address them by index. The camera is the observation render of
    gym-pusht's `pixels` observations."""

    def __init__(self, seeds, states):
        self.envs = []
        for seed in seeds:
            env = PushTEnv(obs_type="state")
            env.reset(seed=int(seed))
            self.envs.append(env)
        for state in states:
            env = PushTEnv(obs_type="state")
            restore(env, state)
            self.envs.append(env)

    def states(self):
        """[agent_x, agent_y, block_x, block_y, block_angle] of every environment."""
        return [[float(v) for v in env.get_obs()] for env in self.envs]

    def coverages(self):
        """The block's coverage of the goal in every environment."""
        return [float(env._get_coverage()) for env in self.envs]

    def pixels(self, index):
        """Environment `index`'s camera (gym-pusht's 96x96 observation render) as HWC RGB bytes."""
        return np.ascontiguousarray(self.envs[index]._render(), dtype=np.uint8).tobytes()

    def step(self, index, action):
        """Steps environment `index` with one absolute target: its new state and coverage."""
        obs, _, _, _, info = self.envs[index].step(np.asarray(action, dtype=np.float64))
        return [float(v) for v in obs], float(info["coverage"])
