"""A BenchMARL task for the leader-follower PettingZoo parallel env (MAPPO, IPPO, ...).

`BenchMARL <https://github.com/facebookresearch/BenchMARL>`_ trains multi-agent algorithms
(MAPPO and IPPO among them) on a *task*: a :class:`benchmarl.environments.TaskClass` that
builds a TorchRL env and reads its specs. :class:`LeaderFollowerClass` is that task for
:func:`etc_envs.envs.leader_follower_v0.parallel_env`, wrapped by TorchRL's
``PettingZooWrapper`` (a parallel env, categorical actions, the env's global
:meth:`~etc_envs.envs.leader_follower_v0.LeaderFollowerParallelEnv.state` for centralised
critics). It subclasses BenchMARL's own
:class:`benchmarl.environments.pettingzoo.common.PettingZooClass`, so the observation,
state, action, action-mask and info specs are read exactly as for BenchMARL's PettingZoo
tasks.

Agent groups (the task config's ``group_map``):

- ``"all_in_one"`` (default): every agent, the leader included, in one group
  :data:`SHARED_GROUP` (``"agents"``), so with BenchMARL's ``share_policy_params=True`` one
  policy is trained for the whole team (the leader's ``is_leader`` feature tells it apart).
- ``"by_prefix"``: TorchRL's default for PettingZoo, one group per name prefix
  (``"leader"`` and ``"robot"``), a policy for the leader and one shared by the robots.
- ``"per_agent"``: one group, and so one policy, per agent.

Every other config entry is a keyword argument of
:func:`~etc_envs.envs.leader_follower_v0.parallel_env` (``scenario``, ``horizon``,
``price``, ``reward``, ``action``, ...). With ``action="threshold"`` the action is a
``Box`` and only BenchMARL's continuous-action algorithms apply; otherwise it is
``Discrete(2)``.

Needs the ``benchmarl`` extra; ``import etc_envs`` never imports this module, and without
the extra this module still imports (its functions then raise ImportError). Example (a
tiny CPU run, see :func:`make_experiment`)::

    from etc_envs.integrations.benchmarl import make_experiment

    experiment = make_experiment("mappo", scenario="paper-experiment", horizon=0.05,
                                 max_frames=400, seed=0)
    experiment.run()
    print(experiment.group_map, experiment.total_frames)

Or with BenchMARL's own configs::

    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from etc_envs.integrations.benchmarl import LeaderFollowerTask

    task = LeaderFollowerTask.LEADER_FOLLOWER.get_task(
        {"scenario": "paper-sim-partial", "group_map": "by_prefix"})
    config = ExperimentConfig.get_from_yaml()   # BenchMARL's defaults: 3M frames, wandb
    config.loggers, config.max_n_frames, config.evaluation_episodes = ["csv"], 12_000, 1
    Experiment(task=task, algorithm_config=IppoConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), seed=0, config=config).run()
"""

from __future__ import annotations

import copy
import enum
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gymnasium import spaces

from etc_envs.checks import UsageError
from etc_envs.envs import leader_follower_v0


def _import_benchmarl() -> ImportError | None:
    """Import benchmarl (first: without it nothing else below is); its ImportError, if any.

    BenchMARL 1.5.2 imports ``torchrl.collectors.SyncDataCollector``, which TorchRL 0.13
    renamed ``Collector``: with a newer TorchRL (the ``interop`` extra's, benchmarl then
    installed with ``--no-deps``) the old name is bound to the new class and the import
    retried. The ``benchmarl`` extra's own pins need no such alias.
    """
    try:
        import benchmarl  # noqa: F401
    except ImportError as error:
        if "SyncDataCollector" not in str(error):
            return error
        import torchrl.collectors as collectors

        collectors.SyncDataCollector = collectors.Collector
        try:
            import benchmarl  # noqa: F401
        except ImportError as again:
            return again
    return None


_MISSING = _import_benchmarl()

if _MISSING is None:
    import torch
    import yaml
    from benchmarl.algorithms import algorithm_config_registry
    from benchmarl.environments.common import Task, TaskClass
    from benchmarl.environments.pettingzoo.common import PettingZooClass
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from torchrl.envs import EnvBase, PettingZooWrapper
else:  # the names exist, so the package imports whole (and its docs build), but do not work
    PettingZooClass = object
    Task = enum.Enum


def _require_benchmarl() -> None:
    """Raise a helpful ImportError when the ``benchmarl`` extra is not installed."""
    if _MISSING is not None:
        raise ImportError("etc_envs.integrations.benchmarl needs the benchmarl extra: "
                          "pip install -e '.[benchmarl]' (see the README)") from _MISSING


__all__ = ["SHARED_GROUP", "GROUP_MAPS", "DEFAULT_CONFIG", "LeaderFollowerClass",
           "LeaderFollowerTask", "leader_follower_task", "make_experiment"]

#: The one group of the ``"all_in_one"`` group map (TorchRL's ``ALL_IN_ONE_GROUP`` name).
SHARED_GROUP = "agents"
#: The task config's ``group_map`` values (see the module docstring).
GROUP_MAPS = ("all_in_one", "by_prefix", "per_agent")
#: The task's default config: the group map and the env's keyword arguments.
DEFAULT_CONFIG: dict[str, Any] = {"group_map": "all_in_one", "scenario": "paper-experiment"}


def _split_config(config: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """The group map name and the env's keyword arguments of a task config."""
    env_kwargs = dict(copy.deepcopy(dict(config)))
    group_map = env_kwargs.pop("group_map", DEFAULT_CONFIG["group_map"])
    if group_map not in GROUP_MAPS:
        raise UsageError(f"group_map must be one of {GROUP_MAPS}, got {group_map!r}")
    return group_map, env_kwargs


def _group_map(name: str, agents: Sequence[str]) -> dict[str, list[str]] | None:
    """The TorchRL ``group_map`` argument for ``name`` (``None``: TorchRL's by-prefix default)."""
    if name == "all_in_one":
        return {SHARED_GROUP: list(agents)}
    if name == "per_agent":
        return {agent: [agent] for agent in agents}
    return None


class LeaderFollowerClass(PettingZooClass):
    """BenchMARL task class of :func:`etc_envs.envs.leader_follower_v0.parallel_env`.

    Build it through :class:`LeaderFollowerTask` (or :func:`leader_follower_task`); its
    ``config`` is :data:`DEFAULT_CONFIG` updated with the given entries.

    Args:
        name: The task's name (BenchMARL uses it in experiment names).
        config: ``group_map`` (one of :data:`GROUP_MAPS`) and the env's keyword arguments.
    """

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        _require_benchmarl()
        super().__init__(name=name, config={**DEFAULT_CONFIG, **(config or {})})
        _split_config(self.config)   # reject a bad group map when the task is made

    def _make_parallel_env(self) -> leader_follower_v0.LeaderFollowerParallelEnv:
        return leader_follower_v0.parallel_env(**_split_config(self.config)[1])

    def _action_space(self) -> spaces.Space:
        env = self._make_parallel_env()
        try:
            return env.action_space(env.possible_agents[0])
        finally:
            env.close()

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        """A function that builds the TorchRL env (one env; BenchMARL batches it).

        Args:
            num_envs: Ignored: the env is not vectorised, BenchMARL wraps it in a
                ``SerialEnv`` of ``num_envs`` copies.
            continuous_actions: Ignored: the config's ``action`` fixes the action space.
            seed: The env's seed (``PettingZooWrapper(seed=...)``).
            device: The env's device.

        Returns:
            A function without arguments returning a ``PettingZooWrapper`` of the env.
        """
        group_map, env_kwargs = _split_config(self.config)

        def make_env() -> EnvBase:
            env = leader_follower_v0.parallel_env(**env_kwargs)
            return PettingZooWrapper(
                env=env, return_state=self.has_state(), categorical_actions=True,
                group_map=_group_map(group_map, env.possible_agents), seed=seed, device=device)

        return make_env

    def supports_continuous_actions(self) -> bool:
        """Whether the action is a ``Box`` (``action="threshold"``)."""
        return isinstance(self._action_space(), spaces.Box)

    def supports_discrete_actions(self) -> bool:
        """Whether the action is ``Discrete(2)`` (broadcast or hold, the default)."""
        return isinstance(self._action_space(), spaces.Discrete)

    def has_state(self) -> bool:
        """Always: the env's global state is every agent's observation, for the critics."""
        return True

    def has_render(self, env: EnvBase) -> bool:
        """Whether the config asks for ``render_mode="rgb_array"`` (evaluation videos).

        Args:
            env: An env from :meth:`get_env_fun` (unused).
        """
        return self.config.get("render_mode") == "rgb_array"

    def max_steps(self, env: EnvBase) -> int:
        """Steps of one episode: the scenario's horizon over ``dt``, or ``max_cycles``.

        Args:
            env: An env from :meth:`get_env_fun` (unused: the config fixes the length).
        """
        pz = self._make_parallel_env()
        try:
            steps = int(pz.sim.num_steps)
            return steps if pz.max_cycles is None else min(steps, int(pz.max_cycles))
        finally:
            pz.close()

    @staticmethod
    def env_name() -> str:
        """The environment's name in BenchMARL's logs and experiment folders."""
        return "etc_envs"


class LeaderFollowerTask(Task):
    """The BenchMARL task enum of this env (one task; the config picks the scenario).

    ``LeaderFollowerTask.LEADER_FOLLOWER.get_task(config)`` returns a
    :class:`LeaderFollowerClass` with :data:`DEFAULT_CONFIG` updated by ``config``;
    ``get_from_yaml(path)`` reads the updates from a YAML file (no file: the defaults).
    """

    LEADER_FOLLOWER = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        """:class:`LeaderFollowerClass`."""
        return LeaderFollowerClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with :data:`DEFAULT_CONFIG`, updated from the YAML file at ``path``.

        Args:
            path: A YAML mapping of config entries (``None``: the defaults alone).

        Returns:
            The :class:`LeaderFollowerClass`.
        """
        _require_benchmarl()
        config: dict[str, Any] = {}
        if path is not None:
            config = yaml.safe_load(Path(path).read_text()) or {}
            config.pop("defaults", None)   # a Hydra defaults list, as BenchMARL's own files
        return self.get_task(config={**DEFAULT_CONFIG, **config})


def leader_follower_task(group_map: str = "all_in_one", **env_kwargs: Any) -> LeaderFollowerClass:
    """The BenchMARL task for ``parallel_env(**env_kwargs)`` with the given group map.

    Args:
        group_map: One of :data:`GROUP_MAPS` (default: every agent in one group).
        **env_kwargs: Keyword arguments of
            :func:`~etc_envs.envs.leader_follower_v0.parallel_env` (``scenario``,
            ``horizon``, ...); the scenario defaults to ``"paper-experiment"``.

    Returns:
        The :class:`LeaderFollowerClass` task.

    Raises:
        ImportError: The ``benchmarl`` extra is not installed.
    """
    _require_benchmarl()
    task = LeaderFollowerTask.LEADER_FOLLOWER.get_task({"group_map": group_map, **env_kwargs})
    assert isinstance(task, LeaderFollowerClass)
    return task


def make_experiment(algorithm: str = "mappo", *, scenario: str = "paper-experiment",
                    horizon: float | None = 0.05, group_map: str = "all_in_one",
                    max_frames: int = 400, frames_per_batch: int = 200, n_envs: int = 2,
                    minibatch_size: int = 100, minibatch_iters: int = 2,
                    hidden: Sequence[int] = (32, 32), lr: float = 3e-4, seed: int = 0,
                    save_folder: str | Path | None = None,
                    env_kwargs: Mapping[str, Any] | None = None,
                    **experiment_config: Any) -> Experiment:
    """A small CPU BenchMARL experiment on the leader-follower task (not yet run).

    BenchMARL's defaults (``base_experiment.yaml`` and the algorithm's YAML) with a small
    MLP (``hidden``), everything on the CPU, no evaluation, rendering, loggers or
    checkpoints, and ``max_frames // frames_per_batch`` iterations. The same numbers serve
    on-policy (MAPPO, IPPO) and off-policy algorithms (QMIX, IQL, MASAC, ...).

    Example (not a doctest: the package's doctests run without the extra)::

        exp = make_experiment("ippo", horizon=0.05, max_frames=200, frames_per_batch=100)
        exp.group_map      # {'agents': ['leader_0', 'robot_1', ..., 'robot_4']}
        exp.run()
        exp.n_iters_performed, exp.total_frames      # (2, 200)

    Args:
        algorithm: A name in BenchMARL's ``algorithm_config_registry`` (``"mappo"``,
            ``"ippo"``, ...).
        scenario: The env's scenario.
        horizon: The episode length in seconds (``None``: the scenario's).
        group_map: One of :data:`GROUP_MAPS`.
        max_frames: Frames (env steps over all envs) collected before the run ends.
        frames_per_batch: Frames collected per iteration (a multiple of ``n_envs``).
        n_envs: Env copies stepped in series per collection.
        minibatch_size: Frames per optimiser step (the off-policy train batch too).
        minibatch_iters: Passes over each batch (off-policy: optimiser steps).
        hidden: The policy's and critic's MLP layer widths.
        lr: The Adam learning rate.
        seed: The experiment's seed (torch, numpy and the envs).
        save_folder: Where BenchMARL writes the run's folder (``None``: a new temporary
            folder, so nothing lands in the working directory).
        env_kwargs: More keyword arguments of the env (``price``, ``reward``, ...).
        **experiment_config: Any other :class:`benchmarl.experiment.ExperimentConfig` field
            (``evaluation=True``, ``loggers=["csv"]``, ...), set last.

    Returns:
        The :class:`benchmarl.experiment.Experiment`; call ``.run()`` to train.

    Raises:
        ValueError: Unknown algorithm, group map or experiment config field.
        ImportError: The ``benchmarl`` extra is not installed.
    """
    _require_benchmarl()
    if algorithm not in algorithm_config_registry:
        raise UsageError(f"algorithm must be one of {sorted(algorithm_config_registry)}, "
                         f"got {algorithm!r}")
    kwargs = {"scenario": scenario, **(env_kwargs or {})}
    if horizon is not None:
        kwargs["horizon"] = horizon
    task = leader_follower_task(group_map, **kwargs)

    config = ExperimentConfig.get_from_yaml()
    folder = Path(tempfile.mkdtemp(prefix="etc-envs-benchmarl-")) if save_folder is None \
        else Path(save_folder)
    folder.mkdir(parents=True, exist_ok=True)
    settings: dict[str, Any] = {
        "sampling_device": "cpu", "train_device": "cpu", "buffer_device": "cpu",
        "lr": lr, "max_n_iters": None, "max_n_frames": int(max_frames),
        "on_policy_collected_frames_per_batch": int(frames_per_batch),
        "on_policy_n_envs_per_worker": int(n_envs),
        "on_policy_n_minibatch_iters": int(minibatch_iters),
        "on_policy_minibatch_size": int(minibatch_size),
        "off_policy_collected_frames_per_batch": int(frames_per_batch),
        "off_policy_n_envs_per_worker": int(n_envs),
        "off_policy_n_optimizer_steps": int(minibatch_iters),
        "off_policy_train_batch_size": int(minibatch_size),
        "off_policy_memory_size": max(int(max_frames), int(frames_per_batch)),
        "evaluation": False, "render": False, "loggers": [], "create_json": False,
        "checkpoint_interval": 0, "checkpoint_at_end": False, "save_folder": str(folder),
        **experiment_config,
    }
    for name, value in settings.items():
        if not hasattr(config, name):
            raise UsageError(f"ExperimentConfig has no field {name!r}")
        setattr(config, name, value)

    model = MlpConfig(num_cells=list(hidden), layer_class=torch.nn.Linear,
                      activation_class=torch.nn.Tanh)
    return Experiment(task=task, algorithm_config=algorithm_config_registry[algorithm]
                      .get_from_yaml(), model_config=model, seed=seed, config=config)
