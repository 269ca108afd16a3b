"""The experiment layer: evaluation, statistics, tuning, Pareto fronts, robustness, figures.

Everything that *uses* the simulator and the policies to produce numbers, tables and plots:

- :mod:`~etc_envs.experiments.metrics` — paired rollouts of a policy (``evaluate``,
  ``rollout``) and the metric dictionaries ``evaluate --json`` prints.
- :mod:`~etc_envs.experiments.stats` — bootstrap intervals, IQM, stratified bootstraps.
- :mod:`~etc_envs.experiments.tuning` — tuning the analytic trigger families per scenario.
- :mod:`~etc_envs.experiments.pareto` — fronts, hypervolumes, events at equal ``comm_error``
  (the paired bootstraps and the family/``j``/seed tables of rows);
  :mod:`~etc_envs.experiments.report` — writing them (``report.md``, ``pareto.csv``, the
  front figures, ``comparison.json``: ``write_report``).
- :mod:`~etc_envs.experiments.benchmark` — the benchmark report (``train.py``, ``sweep.py``
  and ``python -m etc_envs benchmark``).
- :mod:`~etc_envs.experiments.benchmark_tasks` — the benchmark's units of work, in order
  or as Ray tasks (``benchmark --ray``); :mod:`~etc_envs.experiments.cluster` — reaching
  Ray (``--address`` forms and checks, shared with ``sweep.py``).
- :mod:`~etc_envs.experiments.robustness` — sweeps over loss, delay and noise.
- :mod:`~etc_envs.experiments.plots`, :mod:`~etc_envs.experiments.figures` — matplotlib
  figures and animations.

The layer rule (``lint-imports``, contracts in ``pyproject.toml``): nothing in the core,
the task or the environments imports this package.
"""
