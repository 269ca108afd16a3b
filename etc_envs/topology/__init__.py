"""Weighted leader-follower communication digraphs (paper sec. III).

Three public modules: :mod:`~etc_envs.topology.graph` (the :class:`Topology` value class and
its matrices, stored sparse), :mod:`~etc_envs.topology.io` (dict, JSON, files, networkx) and
:mod:`~etc_envs.topology.presets` (the paper's graphs and seeded generators), over two private
ones, ``_codec`` (the JSON contract and networkx as plain data) and ``_base`` (limits and
checks); layered ``io | presets`` > ``graph`` > ``_codec`` > ``_base`` with no cycle (a
lint-imports contract). Everything is importable from here
(``from etc_envs.topology import Topology, chain``). This package is pure data plus
validation: it imports only numpy, scipy.sparse, networkx and the standard library.
"""

from pathlib import Path

from etc_envs.topology.graph import MAX_GAIN, MAX_ROBOTS, Topology, reachable_from_leader
from etc_envs.topology.io import MAX_FILE_BYTES
from etc_envs.topology.presets import (
    PAPER_EXPERIMENT_EDGES,
    PAPER_EXPERIMENT_LINKS,
    PAPER_SIMULATION_EDGES,
    PAPER_SIMULATION_PARTIAL_LINKS,
    chain,
    paper_experiment,
    paper_simulation,
    random_dag,
    random_digraph,
    star,
    tree,
)

#: A topology file shipped with the package, to copy and edit: 4 robots on a
#: weight-unbalanced digraph with a cycle, robot 1 hearing the leader
#: (``etc-envs info --scenario paper-sim-all --topology PATH``).
EXAMPLE_TOPOLOGY = Path(__file__).resolve().parent.parent / "data" / "example_topology.json"

__all__ = [
    "EXAMPLE_TOPOLOGY",
    "Topology",
    "reachable_from_leader",
    "paper_simulation",
    "paper_experiment",
    "chain",
    "star",
    "tree",
    "random_dag",
    "random_digraph",
    "MAX_ROBOTS",
    "MAX_GAIN",
    "MAX_FILE_BYTES",
    "PAPER_SIMULATION_EDGES",
    "PAPER_SIMULATION_PARTIAL_LINKS",
    "PAPER_EXPERIMENT_EDGES",
    "PAPER_EXPERIMENT_LINKS",
]
