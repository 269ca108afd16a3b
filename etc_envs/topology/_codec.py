"""The JSON contract and networkx conversion as plain data, below :class:`Topology`.

The readers here return the constructor arguments ``(weights, leader_access, alpha, name)``
(``weights`` a sparse CSR matrix: nothing of size (n, n) is built) and the writers read only a
topology's public attributes, so this module never imports :mod:`etc_envs.topology.graph`;
graph's ``Topology.from_*``/``to_*`` and the public :mod:`etc_envs.topology.io` both call it.

The JSON contract is ``{"robots": n, "edges": [[from, to, w], ...], "alpha": a,
"leader_links": [...], "name": "..."}`` with robots numbered ``1..n`` and the leader ``0``;
``to`` listens to ``from``. Every reader validates its input fully and raises a
``ValueError`` that names the problem.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol, TypeVar

import networkx as nx
import numpy as np
import scipy.sparse as sp

from etc_envs.checks import UsageError, read_regular_file
from etc_envs.topology._base import (
    MAX_GAIN,
    MAX_ROBOTS,
    _check_alpha,
    _cut,
    _fmt,
    _is_int,
    _is_real,
    _links_to_access,
    _robot_id,
    _short,
    _to_float,
)


class TopologyLike(Protocol):
    """What the writers read of a :class:`etc_envs.topology.Topology` (no import of it)."""

    @property
    def n(self) -> int: ...  # noqa: D102
    @property
    def edges(self) -> list[tuple[int, int, float]]: ...  # noqa: D102
    @property
    def alpha(self) -> float: ...  # noqa: D102
    @property
    def leader_links(self) -> list[int]: ...  # noqa: D102
    @property
    def name(self) -> str: ...  # noqa: D102

#: ``(weights, leader_access, alpha, name)``: what ``Topology(...)`` takes.
Args = tuple[sp.csr_array, np.ndarray, float, str]
_T = TypeVar("_T")

_JSON_KEYS = ("robots", "edges", "alpha", "leader_links")
_JSON_OPTIONAL_KEYS = ("name",)
#: Largest topology file :func:`load` reads. 64 MiB holds about 2.5 million edges,
#: some 600 per robot at :data:`MAX_ROBOTS`; parsing more in Python is not worth waiting for.
MAX_FILE_BYTES = 64 * 2**20


class _DuplicateKey(Exception):
    """A JSON object names one key twice (raised by :func:`_unique_keys`)."""


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` of the topology parser: a key given twice is an error."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _listed_weight(raw: Any, label: str) -> float:
    """A listed edge's weight as a float: real, finite, positive and at most ``MAX_GAIN``.

    Raises:
        ValueError: naming the edge (``label``) and what is wrong with its weight.
    """
    if not _is_real(raw):
        raise UsageError(f"{label} has non-numeric weight {_short(raw)}")
    w = _to_float(raw)
    if not math.isfinite(w):
        raise UsageError(f"{label} has non-finite weight {w}")
    if w < 0:
        raise UsageError(f"{label} has negative weight {_fmt(w)}")
    if w == 0:
        raise UsageError(f"{label} has weight 0; list only positive weights")
    if w > MAX_GAIN:
        raise UsageError(f"{label} has weight {_fmt(w)} above the largest allowed {MAX_GAIN:g}")
    return w


def _edges_to_weights(edges: Iterable[Any], n: int) -> sp.csr_array:
    """Build the sparse (n, n) weight matrix from ``[from, to, w]`` triples (1-based).

    Raises:
        ValueError: On malformed triples, bad ids, self-loops, duplicates or bad weights.

    """
    if isinstance(edges, (str, bytes, Mapping)) or not isinstance(edges, Iterable):
        raise UsageError(
            f"edges must be a list of [from, to, weight] triples, got {_short(edges)}")
    rows: list[int] = []
    cols: list[int] = []
    values: list[float] = []
    seen: set[tuple[int, int]] = set()
    for edge in edges:
        if isinstance(edge, (str, bytes, Mapping)) or not isinstance(edge, Sequence):
            raise UsageError(f"edge {_short(edge)} must be a [from, to, weight] triple")
        if len(edge) != 3:
            raise UsageError(
                f"edge {_short(list(edge))} must be a [from, to, weight] triple, "
                f"got {len(edge)} items"
            )
        raw_from, raw_to, raw_w = edge
        src = _robot_id(raw_from, f"edge {_short(list(edge))}")
        dst = _robot_id(raw_to, f"edge {_short(list(edge))}")
        label = f"edge {_fmt(src)}->{_fmt(dst)}"
        for robot in (src, dst):
            if not 1 <= robot <= n:
                raise UsageError(f"{label} names robot {_fmt(robot)}, but robots are numbered "
                                 f"1..{n}")
        if src == dst:
            raise UsageError(f"self-loop on robot {src}")
        w = _listed_weight(raw_w, label)
        if (src, dst) in seen:
            raise UsageError(f"duplicate {label}")
        seen.add((src, dst))
        rows.append(dst - 1)
        cols.append(src - 1)
        values.append(w)
    return _sparse(rows, cols, values, n)


def _sparse(rows: list[int], cols: list[int], values: list[float], n: int) -> sp.csr_array:
    """The (n, n) CSR matrix with ``values`` at ``(rows, cols)`` (pairs unique)."""
    return sp.csr_array((np.array(values, dtype=np.float64),
                         (np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64))),
                        shape=(n, n))



def to_dict(topology: TopologyLike) -> dict[str, Any]:
    """Return the public JSON-contract dictionary.

    Returns:
        ``{"robots": n, "edges": [[from, to, w], ...], "alpha": a,
        "leader_links": [...], "name": name}`` with robots numbered 1..n.

    """
    return {
        "robots": topology.n,
        "edges": [[s, d, w] for s, d, w in topology.edges],
        "alpha": topology.alpha,
        "leader_links": topology.leader_links,
        "name": topology.name,
    }


def parse_dict(d: Mapping[str, Any]) -> Args:
    """The constructor arguments of a JSON-contract dictionary (see ``io.from_dict``).

    Raises:
        ValueError: On missing or unknown keys, wrong types, or invalid data.

    """
    if not isinstance(d, Mapping):
        raise UsageError(f"topology JSON must be an object, got {type(d).__name__}")
    for key in _JSON_KEYS:
        if key not in d:
            raise UsageError(f"topology JSON is missing key {_short(key)}")
    unknown = [k for k in d if k not in _JSON_KEYS + _JSON_OPTIONAL_KEYS]
    if unknown:
        names = ", ".join(_short(k) for k in unknown[:5])
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        raise UsageError(f"topology JSON has unknown key(s) {names}{more}")
    robots = d["robots"]
    if not _is_int(robots):
        raise UsageError(
            f"topology JSON key 'robots' must be an integer, got {_short(robots)}")
    n = int(robots)
    if n == 0:
        raise UsageError("topology has no robots (robots is 0)")
    if n < 0:
        raise UsageError(f"topology JSON key 'robots' must be positive, got {_fmt(n)}")
    if n > MAX_ROBOTS:
        raise UsageError(
            f"topology JSON key 'robots' must be at most {MAX_ROBOTS}, got {_fmt(n)}")
    edges = d["edges"]
    if not isinstance(edges, list | tuple):
        raise UsageError(f"topology JSON key 'edges' must be a list, got {_short(edges)}")
    links = d["leader_links"]
    if not isinstance(links, list | tuple):
        raise UsageError(
            f"topology JSON key 'leader_links' must be a list, got {_short(links)}")
    name = d.get("name", "custom")
    if not isinstance(name, str):
        raise UsageError(f"topology JSON key 'name' must be a string, got {_short(name)}")
    weights = _edges_to_weights(edges, n)
    access = _links_to_access(links, n)
    alpha = _check_alpha(d["alpha"])
    return weights, access, alpha, name


def to_json(topology: TopologyLike, indent: int | None = 2) -> str:
    """Serialize to JSON text (see :func:`to_dict`).

    Args:
        topology: The topology to write.
        indent: ``json.dumps`` indentation; None for one line.

    Returns:
        JSON text.

    """
    return json.dumps(to_dict(topology), indent=indent)


def parse_json(text: str) -> Args:
    """The constructor arguments of topology JSON text (see ``io.from_json``).

    Raises:
        ValueError: If the text is not valid JSON or not a valid topology.

    """
    try:
        data = json.loads(text, object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise UsageError(f"invalid topology JSON: key {_short(exc.args[0])} given twice "
                         "in one object") from None
    except (ValueError, TypeError) as exc:  # JSONDecodeError, int digits limit, bad type
        raise UsageError(f"invalid topology JSON: {exc}") from None
    except RecursionError:
        raise UsageError("invalid topology JSON: nested too deeply") from None
    return parse_dict(data)


def save(topology: TopologyLike, path: str | os.PathLike[str]) -> None:
    """Write the topology as JSON to ``path``.

    Args:
        topology: The topology to write.
        path: Destination file.

    """
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(to_json(topology))
        fh.write("\n")


def load(path: str | os.PathLike[str], cls: Callable[..., _T]) -> _T:
    """Read a topology JSON file and build ``cls(*args)`` from it (see ``io.load``).

    Args:
        path: Source file.
        cls: The class to build (:class:`Topology` or a subclass).

    Returns:
        The validated topology.

    Only a regular file of at most :data:`MAX_FILE_BYTES` is read: a larger one is refused
    without being read, and so is a FIFO or a device (which could block or never end).

    Raises:
        ValueError: If the file does not exist, cannot be read or is too large, or its
            content is invalid (the message starts with the path).

    """
    shown = _cut(os.fspath(path))
    raw = read_regular_file(path, "topology file", MAX_FILE_BYTES)  # read at call time
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"cannot read topology file {shown}: not UTF-8 text ({exc.reason} "
                         f"at byte {exc.start})") from None
    try:
        return cls(*parse_json(text))
    except ValueError as exc:
        raise UsageError(f"{shown}: {exc}") from None


def to_networkx(topology: TopologyLike) -> nx.DiGraph:
    """Return a ``nx.DiGraph`` with the leader as node 0 and followers as 1..n.

    Returns:
        Digraph with edges ``(j, i, weight=w)`` for follower ``i`` listening to ``j``,
        ``(0, i, weight=alpha)`` for each leader link, and graph attributes
        ``alpha`` and ``name``.

    """
    g = nx.DiGraph(alpha=topology.alpha, name=topology.name)
    g.add_nodes_from(range(topology.n + 1))
    g.add_weighted_edges_from(topology.edges)
    g.add_weighted_edges_from((0, i, topology.alpha) for i in topology.leader_links)
    return g


def parse_networkx(
    G: nx.DiGraph,  # noqa: N803 - networkx convention
    alpha: float | None = None,
    leader_links: Iterable[int] | None = None,
) -> Args:
    """The constructor arguments of a ``nx.DiGraph`` (see ``io.from_networkx``).

    Node 0, if present, is the leader and its out-edges give the leader links.
    Follower nodes must be the integers 1..n. An edge without a ``weight``
    attribute has weight 1.0.

    Args:
        G: Directed graph.
        alpha: Leader gain; overrides ``G.graph["alpha"]`` and the leader-edge weights.
            Without it, alpha is ``G.graph["alpha"]``, else the common weight of the
            leader edges.
        leader_links: 1-based robots hearing the leader; overrides node 0's out-edges.

    Returns:
        ``(weights, leader_access, alpha, name)`` (name from ``G.graph["name"]``, else
        "custom").

    Raises:
        ValueError: If the graph is not a simple digraph on 0..n / 1..n, or invalid.

    """
    if not isinstance(G, nx.DiGraph) or G.is_multigraph():
        raise UsageError(f"graph must be a networkx DiGraph, got {type(G).__name__}")
    for node in G.nodes:
        if not _is_int(node):
            raise UsageError(f"node {_short(node)}: robot ids must be integers")
    followers = sorted(int(v) for v in G.nodes if int(v) != 0)
    n = len(followers)
    if n == 0:
        raise UsageError("topology has no robots (graph has no follower nodes)")
    if followers != list(range(1, n + 1)):
        missing = sorted(set(range(1, n + 1)) - set(followers))
        raise UsageError(
            f"follower nodes must be the integers 1..n, got {followers} (missing {missing})"
        )

    def edge_weight(u: int, v: int, data: Mapping[str, Any]) -> float:
        return _listed_weight(data.get("weight", 1.0), f"edge {u}->{v}")

    rows: list[int] = []
    cols: list[int] = []
    values: list[float] = []
    leader_weights: dict[int, float] = {}
    for u, v, data in G.edges(data=True):
        u, v = int(u), int(v)
        if u == v:
            raise UsageError(f"self-loop on robot {u}")
        if v == 0:
            raise UsageError(f"edge {u}->0 points into the leader (node 0); remove it")
        w = edge_weight(u, v, data)
        if u == 0:
            leader_weights[v] = w
        else:
            rows.append(v - 1)
            cols.append(u - 1)
            values.append(w)
    weights = _sparse(rows, cols, values, n)

    if alpha is None:
        if "alpha" in G.graph:
            alpha = G.graph["alpha"]
        elif leader_weights:
            distinct = sorted(set(leader_weights.values()))
            if len(distinct) > 1:
                raise UsageError(
                    f"leader edges have different weights {distinct}; a topology has one "
                    "leader gain, pass alpha= or set G.graph['alpha']"
                )
            alpha = distinct[0]
        else:
            raise UsageError(
                "alpha is unknown: pass alpha=, set G.graph['alpha'] or add leader edges "
                "from node 0"
            )
    alpha = _check_alpha(alpha)

    if leader_links is None:
        leader_links = sorted(leader_weights)
    access = _links_to_access(leader_links, n)
    name = G.graph.get("name", "custom")
    if not isinstance(name, str) or not name:
        name = "custom"
    return weights, access, alpha, name
