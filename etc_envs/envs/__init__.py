"""RL adapters over the batched core: PettingZoo parallel/AEC env, Gymnasium env and VectorEnv.

- :class:`LeaderFollowerParallelEnv` (``leader_follower_v0``): one agent per robot plus the
  leader, each deciding when to broadcast; factories :func:`parallel_env`, :func:`raw_env`,
  :func:`env` (AEC, wrapped).
- :class:`LeaderFollowerEnv`: one centralised agent chooses every broadcast
  (``gymnasium.make("etc_envs/LeaderFollower-v0")``).
- :class:`LeaderFollowerVectorEnv`: its batched twin over one core
  (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``).

Importing this package registers the Gymnasium ids too (Gymnasium is loaded by now), whether
or not the root's hook on Gymnasium's import ran (:mod:`etc_envs`).
"""

from etc_envs import _register_gym_ids
from etc_envs.envs.gym_env import LeaderFollowerEnv, LeaderFollowerVectorEnv
from etc_envs.envs.leader_follower_v0 import (
    LeaderFollowerParallelEnv,
    env,
    parallel_env,
    raw_env,
)

__all__ = ["LeaderFollowerParallelEnv", "parallel_env", "raw_env", "env",
           "LeaderFollowerEnv", "LeaderFollowerVectorEnv"]

_register_gym_ids()
