"""dpdata's side of the gym-pusht validator: restores Push-T states exactly as they were recorded
(the block's angle set before its position, so pymunk does not rotate it about its centre of gravity;
gym-pusht's own `reset_to_state` sets them the other way round and moves the block up to 90 px), steps
the episode's actions and reports what the simulator reached. Nothing here decides validity."""
import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame greets on stdout otherwise

import numpy as np
from gym_pusht.envs.pusht import PushTEnv

_ENV = None


def _env():
    global _ENV
    if _ENV is None:
        _ENV = PushTEnv(obs_type="state")
    return _ENV


def restore(env, state):
    """Puts the agent and block at `state` = [agent_x, agent_y, block_x, block_y, block_angle]."""
    env.reset()
    env.agent.position = [float(state[0]), float(state[1])]
    env.block.angle = float(state[4])
    env.block.position = [float(state[2]), float(state[3])]
    env.space.step(env.dt)


def replay(episodes):
    """For each (first state, actions): restore, step every action; the final state and the largest
    coverage reached (the start state's included)."""
    env = _env()
    out = []
    for state, actions in episodes:
        restore(env, state)
        coverage = env._get_coverage()
        obs = env.get_obs()
        for action in actions:
            obs, _, _, _, info = env.step(np.asarray(action, dtype=np.float64))
            coverage = max(coverage, info["coverage"])
        out.append(([float(v) for v in obs], float(coverage)))
    return out

