"""dpdata's side of `dpdata eval --env pusht`: a batch of gym-pusht environments stepped one action
at a time. A start is a seed (gym-pusht's own random reset) or a state restored exactly as the data
was recorded (the block's angle set before its position). Observations are built in Rust; the
camera is the observation render of gym-pusht's `pixels` observations."""
import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame greets on stdout otherwise

import numpy as np
from gym_pusht.envs.pusht import PushTEnv


class Batch:
    """One environment per start; `states()` and `step()` address them by index."""

    def __init__(self, seeds, states):
        self.envs = []
        for seed in seeds:
            env = PushTEnv(obs_type="state")
            env.reset(seed=int(seed))
            self.envs.append(env)
        for state in states:
            env = PushTEnv(obs_type="state")
            env.reset(seed=0)
            env.agent.position = [float(state[0]), float(state[1])]
            env.block.angle = float(state[4])
            env.block.position = [float(state[2]), float(state[3])]
            env.space.step(env.dt)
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
