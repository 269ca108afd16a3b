"""etc-envs: event-triggered communication environments for leader-follower robot teams.

Importing the package registers the Gymnasium ids in the ``etc_envs/`` namespace, so both
``gym.make("etc_envs/LeaderFollower-v0")`` after ``import etc_envs`` and
``gym.make("etc_envs:etc_envs/LeaderFollower-v0")`` without it work.
"""

import gymnasium

from etc_envs.scenarios import SCENARIO_NAMES, Scenario, make_scenario
from etc_envs.topology import Topology

__version__ = "0.1.0"
__all__ = ["Topology", "Scenario", "make_scenario", "SCENARIO_NAMES", "__version__"]

# Gymnasium ids; guarded so a re-import (or importlib.reload) does not register twice. The env
# truncates itself at the scenario horizon, so no max_episode_steps / TimeLimit is set.
if "etc_envs/LeaderFollower-v0" not in gymnasium.registry:
    gymnasium.register(
        id="etc_envs/LeaderFollower-v0",
        entry_point="etc_envs.envs.gym_env:LeaderFollowerEnv",
        vector_entry_point="etc_envs.envs.gym_env:LeaderFollowerVectorEnv",
    )
