"""Adapters to other RL libraries' own task APIs (each an optional extra).

- :mod:`etc_envs.integrations.benchmarl`: a BenchMARL task for the PettingZoo parallel env
  (``pip install -e ".[benchmarl]"``), to train MAPPO, IPPO and BenchMARL's other algorithms.

Nothing here is imported by ``import etc_envs``; each submodule imports its library itself.
"""
