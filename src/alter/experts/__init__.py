"""Scripted waypoint experts (OSC delta pose in each robot's own base frame) for the three tasks.

    expert = alter.experts.make_expert(env)   # env from alter.envs.make
    obs = env.reset(seed=S, mode=M); expert.reset()
    while not done: obs, done, info = env.step(expert.act())

They use privileged simulator state; `run_episode` rolls one episode out and returns its record.
"""

from alter.experts.rollout import episode_seed, evaluate_expert, run_episode
from alter.experts.scripts import EXPERTS, Expert, make_expert

__all__ = ["EXPERTS", "Expert", "episode_seed", "evaluate_expert", "make_expert", "run_episode"]
