"""Reading and writing topologies: the JSON contract (dict, text, files) and networkx.

The JSON contract is ``{"robots": n, "edges": [[from, to, w], ...], "alpha": a,
"leader_links": [...], "name": "..."}`` with robots numbered ``1..n`` and the leader ``0``;
``to`` listens to ``from``. Every reader validates its input fully and raises a
``ValueError`` that names the problem. The readers build the sparse weight matrix directly
(O(n + edges), nothing of size (n, n)).

The work is done by :mod:`etc_envs.topology._codec`, below :mod:`~etc_envs.topology.graph`,
which :class:`~etc_envs.topology.Topology`'s ``from_*``/``to_*`` methods call as well; this
module imports graph and graph never imports it (no cycle). :data:`MAX_FILE_BYTES` is the
``_codec`` value, which :func:`load` reads at call time (patch
``etc_envs.topology._codec.MAX_FILE_BYTES`` to change it).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import networkx as nx

from etc_envs.topology import _codec
from etc_envs.topology._codec import MAX_FILE_BYTES, to_dict, to_json, to_networkx
from etc_envs.topology.graph import Topology

__all__ = ["to_dict", "from_dict", "to_json", "from_json", "save", "load", "to_networkx",
           "from_networkx", "MAX_FILE_BYTES"]


def from_dict(d: Mapping[str, Any], cls: type[Topology] = Topology) -> Topology:
    """Build a Topology from a JSON-contract dictionary.

    Args:
        d: Mapping with keys ``robots``, ``edges``, ``alpha``, ``leader_links``
            and optionally ``name``.
        cls: The class to build (a :class:`Topology` subclass; the default Topology).

    Returns:
        The validated Topology.

    Raises:
        ValueError: On missing or unknown keys, wrong types, or invalid data.

    """
    return cls(*_codec.parse_dict(d))


def from_json(text: str, cls: type[Topology] = Topology) -> Topology:
    """Parse JSON text in the topology contract format.

    Args:
        text: JSON text.
        cls: The class to build (a :class:`Topology` subclass; the default Topology).

    Returns:
        The validated Topology.

    Raises:
        ValueError: If the text is not valid JSON or not a valid topology.

    """
    return cls(*_codec.parse_json(text))


def save(topology: Topology, path: str | os.PathLike[str]) -> None:
    """Write the topology as JSON to ``path``.

    Args:
        topology: The topology to write.
        path: Destination file.

    """
    _codec.save(topology, path)


def load(path: str | os.PathLike[str], cls: type[Topology] = Topology) -> Topology:
    """Read a topology JSON file.

    Args:
        path: Source file.
        cls: The class to build (a :class:`Topology` subclass; the default Topology).

    Returns:
        The validated Topology.

    Only a regular file of at most :data:`MAX_FILE_BYTES` is read: a larger one is refused
    without being read, and so is a FIFO or a device (which could block or never end).

    Raises:
        ValueError: If the file does not exist, cannot be read or is too large, or its
            content is invalid (the message starts with the path).

    """
    return _codec.load(path, cls)


def from_networkx(
    G: nx.DiGraph,  # noqa: N803 - networkx convention
    alpha: float | None = None,
    leader_links: Iterable[int] | None = None,
    cls: type[Topology] = Topology,
) -> Topology:
    """Build a Topology from a ``nx.DiGraph``.

    Node 0, if present, is the leader and its out-edges give the leader links.
    Follower nodes must be the integers 1..n. An edge without a ``weight``
    attribute has weight 1.0.

    Args:
        G: Directed graph.
        alpha: Leader gain; overrides ``G.graph["alpha"]`` and the leader-edge weights.
            Without it, alpha is ``G.graph["alpha"]``, else the common weight of the
            leader edges.
        leader_links: 1-based robots hearing the leader; overrides node 0's out-edges.
        cls: The class to build (a :class:`Topology` subclass; the default Topology).

    Returns:
        The validated Topology (name from ``G.graph["name"]``, else "custom").

    Raises:
        ValueError: If the graph is not a simple digraph on 0..n / 1..n, or invalid.

    """
    return cls(*_codec.parse_networkx(G, alpha, leader_links))
