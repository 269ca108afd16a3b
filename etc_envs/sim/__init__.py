"""The simulator core: batched leader-follower physics, with no RL task and no Gymnasium.

:class:`Simulator` (:mod:`etc_envs.sim.core`) steps ``B`` teams of one topology; its parts
are the modules of this package: the settings (:mod:`~etc_envs.sim.params`), the control law
(:mod:`~etc_envs.sim.control`), broadcasts and links (:mod:`~etc_envs.sim.broadcasts`,
:mod:`~etc_envs.sim.links`), the ideal-communication twin (:mod:`~etc_envs.sim.twin`),
leader-velocity feed-forward (:mod:`~etc_envs.sim.feedforward`), episode statistics
(:mod:`~etc_envs.sim.episode`), generators (:mod:`~etc_envs.sim.rng`), per-episode
randomization (:mod:`~etc_envs.sim.randomization`), robot models
(:mod:`~etc_envs.sim.dynamics`) and leader trajectories (:mod:`~etc_envs.sim.references`).

Everything here imports only numpy, scipy, :mod:`etc_envs.analysis`,
:mod:`etc_envs.topology` and :mod:`etc_envs.checks` (``.ci/lint-imports`` checks it).
"""

from etc_envs.sim.core import DIVERGENCE_LIMIT, MESSAGE_KEYS, Simulator, Snapshot, StepResult
from etc_envs.sim.episode import EpisodeStats
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams

__all__ = ["Simulator", "Snapshot", "StepResult", "SimParams", "LinkConfig", "EpisodeStats",
           "MESSAGE_KEYS", "DIVERGENCE_LIMIT"]
