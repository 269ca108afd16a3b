"""Weighted leader-follower communication digraphs (paper sec. III).

A :class:`Topology` holds the follower weight matrix ``W`` (``W[i, j] = w_ij > 0``
means follower ``i`` listens to follower ``j``, i.e. the edge ``j -> i``), the
leader-access vector ``m`` and the leader gain ``alpha``. Indices are 0-based
internally; everything user-facing (edges, leader links, JSON, error messages)
numbers robots ``1..n`` and the leader ``0``.

This module is pure data plus validation: it imports only numpy, networkx and
the standard library.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import reprlib
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import networkx as nx
import numpy as np

__all__ = [
    "Topology",
    "reachable_from_leader",
    "paper_simulation",
    "paper_experiment",
    "chain",
    "star",
    "tree",
    "random_dag",
    "random_digraph",
]

_JSON_KEYS = ("robots", "edges", "alpha", "leader_links")

#: Largest follower count a topology may have (its dense (n, n) weight matrix takes 128 MiB).
MAX_ROBOTS = 4096
#: Largest edge weight and leader gain alpha. Gains beyond this are numerically meaningless
#: (the control law is integrated with a step dt >= 1e-6 s) and keep every derived quantity
#: (L + alpha M, its symmetric part, norms, K, epsilon) far from floating-point overflow.
MAX_GAIN = 1e12
_JSON_OPTIONAL_KEYS = ("name",)
#: Largest topology file :meth:`Topology.load` reads. 64 MiB holds about 2.5 million edges,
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

PAPER_SIMULATION_EDGES: tuple[tuple[int, int, float], ...] = (
    (1, 2, 4.95),
    (2, 3, 2.10),
    (2, 10, 3.0),
    (1, 8, 2.25),
    (8, 6, 1.5),
    (8, 7, 1.5),
    (7, 4, 3.15),
    (4, 9, 4.5),
    (9, 5, 3.0),
)
"""Follower edges ``(from, to, w)`` of the paper's "Graph for simulations" (10 robots)."""

PAPER_SIMULATION_PARTIAL_LINKS: tuple[int, ...] = (1, 2, 5, 9)
"""Robots that hear the leader in the paper's second simulation case."""

PAPER_EXPERIMENT_EDGES: tuple[tuple[int, int, float], ...] = (
    (1, 2, 3.0),
    (2, 3, 3.0),
    (2, 4, 3.0),
)
"""Follower edges ``(from, to, w)`` of the paper's "Graph for experiments" (4 robots)."""

PAPER_EXPERIMENT_LINKS: tuple[int, ...] = (1, 3)
"""Robots that hear the leader ``r0`` in the paper's experiment."""


# --------------------------------------------------------------------------- helpers


def _is_int(x: Any) -> bool:
    """Return True for integers (numpy included), False for bools and everything else."""
    return isinstance(x, numbers.Integral) and not isinstance(x, (bool, np.bool_))


def _is_real(x: Any) -> bool:
    """Return True for real numbers (numpy included), False for bools and everything else."""
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlong = 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxlevel = 3


def _short(x: Any) -> str:
    """``repr(x)`` shortened for an error message (long strings, numbers, lists cut with ...).

    Never builds the full repr of a large value, so a 5 MB field costs nothing to report.
    """
    return _REPR.repr(x)


def _cut(text: str, limit: int = 120) -> str:
    """``text`` itself when short, else its start and end around ``...``."""
    if len(text) <= limit:
        return text
    return f"{text[:limit - 40]}...{text[-30:]}"


def _fmt(x: float) -> str:
    """Format a number for an error message (``-1`` stays ``-1``, ``nan`` stays ``nan``)."""
    if isinstance(x, float) and x.is_integer():
        return repr(x)
    if isinstance(x, numbers.Integral) and not -(10**40) < x < 10**40:
        return _short(x)
    return str(x)


def _to_float(x: Any) -> float:
    """``float(x)`` for a real number, with integers too large for a float giving ``inf``."""
    try:
        return float(x)
    except OverflowError:
        return math.inf if x > 0 else -math.inf


def _check_alpha(alpha: Any) -> float:
    """Validate the leader gain and return it as a float.

    Raises:
        ValueError: If ``alpha`` is not a positive finite real number at most ``MAX_GAIN``.

    """
    if not _is_real(alpha) or not math.isfinite(_to_float(alpha)) or _to_float(alpha) <= 0.0:
        shown = _fmt(alpha) if _is_real(alpha) else repr(alpha)
        if len(shown) > 40:
            shown = f"{shown[:37]}..."
        raise ValueError(f"alpha must be a positive finite number, got {shown}")
    if float(alpha) > MAX_GAIN:
        raise ValueError(f"alpha must be at most {MAX_GAIN:g}, got {_fmt(float(alpha))}")
    return float(alpha)


def _robot_id(x: Any, what: str) -> int:
    """Return ``x`` as an int robot id, or raise naming ``what`` if it is not an integer."""
    if not _is_int(x):
        raise ValueError(f"{what}: robot ids must be integers, got {_short(x)}")
    return int(x)


def _links_to_access(links: Iterable[Any], n: int) -> np.ndarray:
    """Convert 1-based leader links to a 0/1 access vector of length ``n``.

    Raises:
        ValueError: On non-integer, out-of-range or duplicate robot ids.

    """
    if isinstance(links, (str, bytes)) or not isinstance(links, Iterable):
        raise ValueError(f"leader links must be a list of robot ids, got {_short(links)}")
    access = np.zeros(n, dtype=float)
    for raw in links:
        i = _robot_id(raw, f"leader link {_short(raw)}")
        if not 1 <= i <= n:
            raise ValueError(f"leader link {_fmt(i)} names robot {_fmt(i)}, but robots are "
                             f"numbered 1..{n}")
        if access[i - 1]:
            raise ValueError(f"duplicate leader link {i}")
        access[i - 1] = 1.0
    return access


def _acyclic(weights: np.ndarray) -> bool:
    """True if the digraph of ``weights`` (``w_ij > 0``: edge j -> i) has no directed cycle."""
    g = nx.DiGraph()
    g.add_nodes_from(range(len(weights)))
    rows, cols = np.nonzero(weights)
    g.add_edges_from((int(j), int(i)) for i, j in zip(rows, cols, strict=True))
    return nx.is_directed_acyclic_graph(g)


def _listed_weight(raw: Any, label: str) -> float:
    """A listed edge's weight as a float: real, finite, positive and at most ``MAX_GAIN``.

    Raises:
        ValueError: naming the edge (``label``) and what is wrong with its weight.
    """
    if not _is_real(raw):
        raise ValueError(f"{label} has non-numeric weight {_short(raw)}")
    w = _to_float(raw)
    if not math.isfinite(w):
        raise ValueError(f"{label} has non-finite weight {w}")
    if w < 0:
        raise ValueError(f"{label} has negative weight {_fmt(w)}")
    if w == 0:
        raise ValueError(f"{label} has weight 0; list only positive weights")
    if w > MAX_GAIN:
        raise ValueError(f"{label} has weight {_fmt(w)} above the largest allowed {MAX_GAIN:g}")
    return w


def _edges_to_weights(edges: Iterable[Any], n: int) -> np.ndarray:
    """Build an (n, n) weight matrix from ``[from, to, w]`` triples (1-based).

    Raises:
        ValueError: On malformed triples, bad ids, self-loops, duplicates or bad weights.

    """
    if isinstance(edges, (str, bytes, Mapping)) or not isinstance(edges, Iterable):
        raise ValueError(
            f"edges must be a list of [from, to, weight] triples, got {_short(edges)}")
    weights = np.zeros((n, n), dtype=float)
    seen: set[tuple[int, int]] = set()
    for edge in edges:
        if isinstance(edge, (str, bytes, Mapping)) or not isinstance(edge, Sequence):
            raise ValueError(f"edge {_short(edge)} must be a [from, to, weight] triple")
        if len(edge) != 3:
            raise ValueError(
                f"edge {_short(list(edge))} must be a [from, to, weight] triple, "
                f"got {len(edge)} items"
            )
        raw_from, raw_to, raw_w = edge
        src = _robot_id(raw_from, f"edge {_short(list(edge))}")
        dst = _robot_id(raw_to, f"edge {_short(list(edge))}")
        label = f"edge {_fmt(src)}->{_fmt(dst)}"
        for robot in (src, dst):
            if not 1 <= robot <= n:
                raise ValueError(f"{label} names robot {_fmt(robot)}, but robots are numbered "
                                 f"1..{n}")
        if src == dst:
            raise ValueError(f"self-loop on robot {src}")
        w = _listed_weight(raw_w, label)
        if (src, dst) in seen:
            raise ValueError(f"duplicate {label}")
        seen.add((src, dst))
        weights[dst - 1, src - 1] = w
    return weights


def reachable_from_leader(weights: Any, leader_access: Any) -> np.ndarray:
    """Return which followers the leader reaches through directed paths (BFS).

    The leader reaches follower ``i`` directly when ``leader_access[i]`` is nonzero,
    and information flows from follower ``j`` to follower ``i`` when ``weights[i, j] > 0``.

    Args:
        weights: (n, n) weight matrix, ``weights[i, j] > 0`` meaning ``i`` listens to ``j``.
        leader_access: (n,) vector, nonzero where the robot hears the leader.

    Returns:
        Boolean array of shape (n,), True where the robot is reachable from the leader.

    """
    w = np.asarray(weights, dtype=float)
    m = np.asarray(leader_access, dtype=float).reshape(-1)
    n = m.shape[0]
    reached = m != 0
    # listeners of each robot j, from one scan of the matrix (not one column scan per robot)
    listeners, speakers = np.nonzero(w > 0)
    order = np.argsort(speakers, kind="stable")
    listeners = listeners[order].tolist()
    starts = np.searchsorted(speakers[order], np.arange(n + 1)).tolist()
    queue = deque(int(i) for i in np.flatnonzero(reached))
    while queue:
        j = queue.popleft()
        if j >= n:  # a column beyond the access vector (a malformed call): nothing listens
            continue
        for i in listeners[starts[j]:starts[j + 1]]:
            if i < n and not reached[i]:
                reached[i] = True
                queue.append(i)
    return reached[:n]


def _readonly(a: np.ndarray) -> np.ndarray:
    """Return a read-only float64 copy of ``a``."""
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------- Topology


class Topology:
    """Weighted digraph of n follower robots plus leader links (paper sec. III).

    Attributes:
        weights: Read-only (n, n) float64 array; ``weights[i, j] = w_ij > 0`` means
            follower ``i`` listens to follower ``j`` (edge ``j -> i``), 0-based.
        leader_access: Read-only (n,) float64 0/1 array ``m``; ``m_i = 1`` when
            follower ``i`` hears the leader.
        alpha: Leader gain ``alpha > 0``.
        name: Free-form label.

    Args:
        weights: (n, n) array of nonnegative finite weights with zero diagonal.
        leader_access: (n,) array of 0/1 or bool.
        alpha: Leader gain, positive and finite.
        name: Label kept through serialization.

    Raises:
        ValueError: If the data is malformed, or if some robot cannot be reached
            from the leader (the message names the problem).

    """

    __slots__ = ("_weights", "_leader_access", "_alpha", "_name")

    def __init__(
        self, weights: Any, leader_access: Any, alpha: float, name: str = "custom"
    ) -> None:
        try:
            w = np.array(weights, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"weights must be a numeric (n, n) array: {exc}") from None
        if w.ndim != 2:
            raise ValueError(f"weights must be a 2-D (n, n) array, got shape {w.shape}")
        if w.shape[0] != w.shape[1]:
            raise ValueError(f"weights must be square (n, n), got shape {w.shape}")
        n = w.shape[0]
        if n == 0:
            raise ValueError("topology has no robots (empty graph)")
        bad = ~np.isfinite(w)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has non-finite weight {w[i, j]}")
        neg = w < 0
        if neg.any():
            i, j = np.argwhere(neg)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has negative weight {_fmt(float(w[i, j]))}")
        diag = np.flatnonzero(np.diag(w) != 0)
        if diag.size:
            raise ValueError(f"self-loop on robot {diag[0] + 1}")
        big = w > MAX_GAIN
        if big.any():
            i, j = np.argwhere(big)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has weight {_fmt(float(w[i, j]))} above "
                             f"the largest allowed {MAX_GAIN:g}")

        try:
            m = np.array(leader_access, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"leader_access must be a 0/1 array: {exc}") from None
        if m.shape != (n,):
            raise ValueError(
                f"leader_access must have length n={n} (one entry per robot), got shape {m.shape}"
            )
        if not np.all((m == 0) | (m == 1)):
            raise ValueError(f"leader_access must contain only 0/1 values, got {m.tolist()}")

        a = _check_alpha(alpha)
        if not isinstance(name, str):
            raise ValueError(f"name must be a string, got {_short(name)}")

        if not m.any():
            raise ValueError("no robot hears the leader; at least one leader link is required")
        reached = reachable_from_leader(w, m)
        if not reached.all():
            missing = ", ".join(str(i + 1) for i in np.flatnonzero(~reached))
            noun = "robot" if (~reached).sum() == 1 else "robots"
            raise ValueError(f"{noun} {missing} cannot be reached from the leader")

        w.setflags(write=False)  # ``w`` is this object's own copy (np.array copies)
        self._weights = w
        self._leader_access = _readonly(m)
        self._alpha = a
        self._name = name

    # ----------------------------------------------------------------- basic data

    @property
    def weights(self) -> np.ndarray:
        """Read-only (n, n) follower weight matrix ``W`` (``W[i, j]``: i listens to j)."""
        return self._weights

    @property
    def leader_access(self) -> np.ndarray:
        """Read-only (n,) 0/1 leader-access vector ``m``."""
        return self._leader_access

    @property
    def alpha(self) -> float:
        """Leader gain ``alpha``."""
        return self._alpha

    @property
    def name(self) -> str:
        """Label of the topology."""
        return self._name

    @property
    def n(self) -> int:
        """Number of follower robots."""
        return int(self._weights.shape[0])

    # ----------------------------------------------------------------- matrices

    @property
    def laplacian(self) -> np.ndarray:
        """In-degree Laplacian ``L = Delta - W`` with ``Delta_ii = sum_j w_ij``."""
        return np.diag(self._weights.sum(axis=1)) - self._weights

    @property
    def leader_matrix(self) -> np.ndarray:
        """Leader matrix ``M = diag(m)``."""
        return np.diag(self._leader_access)

    @property
    def pinned_laplacian(self) -> np.ndarray:
        """Pinned Laplacian ``H = L + alpha M`` (the paper's ``L_1(D)``)."""
        # one (n, n) allocation; bit-identical to ``laplacian + alpha * leader_matrix``
        # (off-diagonal 0.0 - w_ij, +0.0 where there is no edge; diagonal sum_j w_ij + alpha m_i)
        h = np.subtract(0.0, self._weights)
        np.fill_diagonal(h, self._weights.sum(axis=1) + self._alpha * self._leader_access)
        return h

    # ----------------------------------------------------------------- structure

    @property
    def edges(self) -> list[tuple[int, int, float]]:
        """Follower edges ``(from, to, w)``, 1-based, sorted; ``to`` listens to ``from``."""
        rows, cols = np.nonzero(self._weights)
        out = [
            (int(j) + 1, int(i) + 1, float(self._weights[i, j]))
            for i, j in zip(rows, cols, strict=True)
        ]
        return sorted(out)

    @property
    def leader_links(self) -> list[int]:
        """Sorted 1-based ids of the robots that hear the leader."""
        return [int(i) + 1 for i in np.flatnonzero(self._leader_access)]

    def is_acyclic(self) -> bool:
        """Return True if the follower digraph has no directed cycle."""
        return _acyclic(self._weights)

    # ----------------------------------------------------------------- variants

    def with_alpha(self, alpha: float) -> Topology:
        """Return a copy with leader gain ``alpha``.

        Args:
            alpha: New positive finite leader gain.

        Returns:
            A new Topology with the same edges, leader links and name.

        """
        return Topology(self._weights, self._leader_access, alpha, self._name)

    def with_leader_links(self, links: Iterable[int]) -> Topology:
        """Return a copy where exactly the robots ``links`` (1-based) hear the leader.

        Args:
            links: 1-based robot ids.

        Returns:
            A new Topology with the same edges, alpha and name.

        Raises:
            ValueError: On bad ids, or if some robot becomes unreachable from the leader.

        """
        return Topology(self._weights, _links_to_access(links, self.n), self._alpha, self._name)

    # ----------------------------------------------------------------- JSON

    def to_dict(self) -> dict[str, Any]:
        """Return the public JSON-contract dictionary.

        Returns:
            ``{"robots": n, "edges": [[from, to, w], ...], "alpha": a,
            "leader_links": [...], "name": name}`` with robots numbered 1..n.

        """
        return {
            "robots": self.n,
            "edges": [[s, d, w] for s, d, w in self.edges],
            "alpha": self._alpha,
            "leader_links": self.leader_links,
            "name": self._name,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Topology:
        """Build a Topology from a JSON-contract dictionary.

        Args:
            d: Mapping with keys ``robots``, ``edges``, ``alpha``, ``leader_links``
                and optionally ``name``.

        Returns:
            The validated Topology.

        Raises:
            ValueError: On missing or unknown keys, wrong types, or invalid data.

        """
        if not isinstance(d, Mapping):
            raise ValueError(f"topology JSON must be an object, got {type(d).__name__}")
        for key in _JSON_KEYS:
            if key not in d:
                raise ValueError(f"topology JSON is missing key {_short(key)}")
        unknown = [k for k in d if k not in _JSON_KEYS + _JSON_OPTIONAL_KEYS]
        if unknown:
            names = ", ".join(_short(k) for k in unknown[:5])
            more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
            raise ValueError(f"topology JSON has unknown key(s) {names}{more}")
        robots = d["robots"]
        if not _is_int(robots):
            raise ValueError(
                f"topology JSON key 'robots' must be an integer, got {_short(robots)}")
        n = int(robots)
        if n == 0:
            raise ValueError("topology has no robots (robots is 0)")
        if n < 0:
            raise ValueError(f"topology JSON key 'robots' must be positive, got {_fmt(n)}")
        if n > MAX_ROBOTS:
            raise ValueError(
                f"topology JSON key 'robots' must be at most {MAX_ROBOTS}, got {_fmt(n)}")
        edges = d["edges"]
        if not isinstance(edges, list | tuple):
            raise ValueError(f"topology JSON key 'edges' must be a list, got {_short(edges)}")
        links = d["leader_links"]
        if not isinstance(links, list | tuple):
            raise ValueError(
                f"topology JSON key 'leader_links' must be a list, got {_short(links)}")
        name = d.get("name", "custom")
        if not isinstance(name, str):
            raise ValueError(f"topology JSON key 'name' must be a string, got {_short(name)}")
        weights = _edges_to_weights(edges, n)
        access = _links_to_access(links, n)
        alpha = _check_alpha(d["alpha"])
        return cls(weights, access, alpha, name)

    def to_json(self, indent: int | None = 2) -> str:
        """Serialize to JSON text (see :meth:`to_dict`).

        Args:
            indent: ``json.dumps`` indentation; None for one line.

        Returns:
            JSON text.

        """
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_json(cls, text: str) -> Topology:
        """Parse JSON text in the topology contract format.

        Args:
            text: JSON text.

        Returns:
            The validated Topology.

        Raises:
            ValueError: If the text is not valid JSON or not a valid topology.

        """
        try:
            data = json.loads(text, object_pairs_hook=_unique_keys)
        except _DuplicateKey as exc:
            raise ValueError(f"invalid topology JSON: key {_short(exc.args[0])} given twice "
                             "in one object") from None
        except (ValueError, TypeError) as exc:  # JSONDecodeError, int digits limit, bad type
            raise ValueError(f"invalid topology JSON: {exc}") from None
        except RecursionError:
            raise ValueError("invalid topology JSON: nested too deeply") from None
        return cls.from_dict(data)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the topology as JSON to ``path``.

        Args:
            path: Destination file.

        """
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(self.to_json())
            fh.write("\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Topology:
        """Read a topology JSON file.

        Args:
            path: Source file.

        Returns:
            The validated Topology.

        At most :data:`MAX_FILE_BYTES` are read: a larger file (or an endless stream such as
        ``/dev/urandom``) is refused without being read whole.

        Raises:
            ValueError: If the file does not exist, cannot be read or is too large, or its
                content is invalid (the message starts with the path).

        """
        shown = _cut(os.fspath(path))
        try:
            with open(path, "rb") as fh:
                raw = fh.read(MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            raise ValueError(f"topology file not found: {shown}") from None
        except OSError as exc:
            raise ValueError(f"cannot read topology file {shown}: {exc.strerror or exc}") from None
        if len(raw) > MAX_FILE_BYTES:
            raise ValueError(f"topology file {shown} is larger than {MAX_FILE_BYTES // 2**20} MiB, "
                             "the limit on topology files")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"cannot read topology file {shown}: not UTF-8 text ({exc.reason} "
                             f"at byte {exc.start})") from None
        try:
            return cls.from_json(text)
        except ValueError as exc:
            raise ValueError(f"{shown}: {exc}") from None

    # ----------------------------------------------------------------- networkx

    def to_networkx(self) -> nx.DiGraph:
        """Return a ``nx.DiGraph`` with the leader as node 0 and followers as 1..n.

        Returns:
            Digraph with edges ``(j, i, weight=w)`` for follower ``i`` listening to ``j``,
            ``(0, i, weight=alpha)`` for each leader link, and graph attributes
            ``alpha`` and ``name``.

        """
        g = nx.DiGraph(alpha=self._alpha, name=self._name)
        g.add_nodes_from(range(self.n + 1))
        for s, d, w in self.edges:
            g.add_edge(s, d, weight=w)
        for i in self.leader_links:
            g.add_edge(0, i, weight=self._alpha)
        return g

    @classmethod
    def from_networkx(
        cls,
        G: nx.DiGraph,  # noqa: N803 - networkx convention
        alpha: float | None = None,
        leader_links: Iterable[int] | None = None,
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

        Returns:
            The validated Topology (name from ``G.graph["name"]``, else "custom").

        Raises:
            ValueError: If the graph is not a simple digraph on 0..n / 1..n, or invalid.

        """
        if not isinstance(G, nx.DiGraph) or G.is_multigraph():
            raise ValueError(f"graph must be a networkx DiGraph, got {type(G).__name__}")
        for node in G.nodes:
            if not _is_int(node):
                raise ValueError(f"node {_short(node)}: robot ids must be integers")
        followers = sorted(int(v) for v in G.nodes if int(v) != 0)
        n = len(followers)
        if n == 0:
            raise ValueError("topology has no robots (graph has no follower nodes)")
        if followers != list(range(1, n + 1)):
            missing = sorted(set(range(1, n + 1)) - set(followers))
            raise ValueError(
                f"follower nodes must be the integers 1..n, got {followers} (missing {missing})"
            )

        def edge_weight(u: int, v: int, data: Mapping[str, Any]) -> float:
            return _listed_weight(data.get("weight", 1.0), f"edge {u}->{v}")

        weights = np.zeros((n, n), dtype=float)
        leader_weights: dict[int, float] = {}
        for u, v, data in G.edges(data=True):
            u, v = int(u), int(v)
            if u == v:
                raise ValueError(f"self-loop on robot {u}")
            if v == 0:
                raise ValueError(f"edge {u}->0 points into the leader (node 0); remove it")
            w = edge_weight(u, v, data)
            if u == 0:
                leader_weights[v] = w
            else:
                weights[v - 1, u - 1] = w

        if alpha is None:
            if "alpha" in G.graph:
                alpha = G.graph["alpha"]
            elif leader_weights:
                distinct = sorted(set(leader_weights.values()))
                if len(distinct) > 1:
                    raise ValueError(
                        f"leader edges have different weights {distinct}; a topology has one "
                        "leader gain, pass alpha= or set G.graph['alpha']"
                    )
                alpha = distinct[0]
            else:
                raise ValueError(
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
        return cls(weights, access, alpha, name)

    # ----------------------------------------------------------------- dunder

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Topology):
            return NotImplemented
        return (
            self._name == other._name
            and self._alpha == other._alpha
            and np.array_equal(self._weights, other._weights)
            and np.array_equal(self._leader_access, other._leader_access)
        )

    def __hash__(self) -> int:
        return hash(
            (self._name, self._alpha, self._weights.tobytes(), self._leader_access.tobytes())
        )

    def __repr__(self) -> str:
        return (
            f"Topology(name={self._name!r}, n={self.n}, edges={len(self.edges)}, "
            f"alpha={self._alpha:g}, leader_links={self.leader_links})"
        )


# --------------------------------------------------------------------------- presets


def _from_edges(
    n: int,
    edges: Iterable[tuple[int, int, float]],
    links: Iterable[int],
    alpha: float,
    name: str,
) -> Topology:
    """Build a Topology from 1-based edges and leader links."""
    return Topology(_edges_to_weights(edges, n), _links_to_access(links, n), alpha, name)


def paper_simulation(
    leader_links: str | Sequence[int] = "all", alpha: float | None = None
) -> Topology:
    """Return the paper's 10-robot "Graph for simulations".

    Args:
        leader_links: ``"all"`` (every robot hears the leader; default alpha 2.5,
            name "paper-sim-all"), ``"partial"`` (robots 1, 2, 5, 9; default alpha 5.0,
            name "paper-sim-partial"), or a sequence of 1-based robot ids (default
            alpha 5.0, name "paper-sim-custom").
        alpha: Leader gain; None picks the default above.

    Returns:
        The Topology.

    Raises:
        ValueError: On an unknown ``leader_links`` string or an invalid link set.

    """
    n = 10
    if isinstance(leader_links, str):
        if leader_links == "all":
            links: Sequence[int] = range(1, n + 1)
            default_alpha, name = 2.5, "paper-sim-all"
        elif leader_links == "partial":
            links = PAPER_SIMULATION_PARTIAL_LINKS
            default_alpha, name = 5.0, "paper-sim-partial"
        else:
            raise ValueError(
                f"leader_links must be 'all', 'partial' or a list of robot ids, "
                f"got {_short(leader_links)}"
            )
    else:
        links = leader_links
        default_alpha, name = 5.0, "paper-sim-custom"
    a = default_alpha if alpha is None else alpha
    return _from_edges(n, PAPER_SIMULATION_EDGES, links, a, name)


def paper_experiment(alpha: float = 3.5) -> Topology:
    """Return the paper's 4-follower "Graph for experiments" (leader r0 -> r1, r3).

    Args:
        alpha: Leader gain (the paper draws 3.5).

    Returns:
        The Topology, named "paper-experiment".

    """
    return _from_edges(4, PAPER_EXPERIMENT_EDGES, PAPER_EXPERIMENT_LINKS, alpha, "paper-experiment")


# --------------------------------------------------------------------------- generators


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """Return a numpy Generator from an int seed, a Generator, or None."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and not _is_int(seed):
        raise ValueError(f"seed must be an int, a numpy Generator or None, got {_short(seed)}")
    return np.random.default_rng(seed)


def _check_n(n: Any) -> int:
    """Validate a robot count."""
    if not _is_int(n) or int(n) < 1:
        raise ValueError(f"n must be an integer >= 1, got {_short(n)}")
    if int(n) > MAX_ROBOTS:
        raise ValueError(f"n must be at most {MAX_ROBOTS}, got {_short(n)}")
    return int(n)


def _check_prob(p: Any, what: str) -> float:
    """Validate a probability in [0, 1]."""
    if not _is_real(p) or not 0.0 <= float(p) <= 1.0:
        raise ValueError(f"{what} must be a probability in [0, 1], got {_short(p)}")
    return float(p)


def _check_weight_range(weight_range: Any) -> tuple[float, float]:
    """Validate a ``(low, high)`` weight range with ``0 < low <= high < inf``."""
    try:
        lo, hi = weight_range
    except (TypeError, ValueError):
        raise ValueError(
            f"weight_range must be a (low, high) pair, got {_short(weight_range)}") from None
    if not (_is_real(lo) and _is_real(hi)):
        raise ValueError(f"weight_range must hold two numbers, got {_short(weight_range)}")
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(
            f"weight_range must satisfy 0 < low <= high < inf, got {_short(weight_range)}")
    return lo, hi


class _Builder:
    """Accumulates random edges (0-based ``src -> dst``) with uniform weights."""

    def __init__(self, n: int, rng: np.random.Generator, weight_range: tuple[float, float]):
        self.n = n
        self.rng = rng
        self.lo, self.hi = weight_range
        self.weights = np.zeros((n, n), dtype=float)
        self.access = np.zeros(n, dtype=float)

    def draw(self) -> float:
        """Draw one weight uniformly from the range."""
        return float(self.rng.uniform(self.lo, self.hi))

    def add(self, src: int, dst: int) -> None:
        """Add edge ``src -> dst`` (dst listens to src) with a random weight."""
        self.weights[dst, src] = self.draw()

    def build(self, alpha: float, name: str) -> Topology:
        """Return the Topology."""
        return Topology(self.weights, self.access, alpha, name)


def chain(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a chain 1 -> 2 -> ... -> n where only robot 1 hears the leader.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"chain-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    n = _check_n(n)
    b = _Builder(n, _rng(seed), _check_weight_range(weight_range))
    for k in range(1, n):
        b.add(k - 1, k)
    b.access[0] = 1.0
    return b.build(alpha, f"chain-{n}")


def star(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a star: robots 2..n listen to robot 1, and robot 1 hears the leader.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"star-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    n = _check_n(n)
    b = _Builder(n, _rng(seed), _check_weight_range(weight_range))
    for k in range(1, n):
        b.add(0, k)
    b.access[0] = 1.0
    return b.build(alpha, f"star-{n}")


def tree(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
    leader_prob: float = 0.0,
) -> Topology:
    """Return a random recursive tree rooted at robot 1.

    Each robot ``k > 1`` listens to one uniformly random earlier robot; robot 1
    hears the leader, and every other robot also hears it with probability
    ``leader_prob``.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.
        leader_prob: Probability that a robot other than 1 hears the leader.

    Returns:
        The Topology, named ``"tree-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    n = _check_n(n)
    leader_prob = _check_prob(leader_prob, "leader_prob")
    b = _Builder(n, _rng(seed), _check_weight_range(weight_range))
    for k in range(1, n):
        b.add(int(b.rng.integers(k)), k)
    b.access[0] = 1.0
    for k in range(1, n):
        if b.rng.random() < leader_prob:
            b.access[k] = 1.0
    return b.build(alpha, f"tree-{n}")


def random_dag(
    n: int,
    edge_prob: float = 0.3,
    leader_prob: float = 0.3,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a random acyclic follower digraph that the leader reaches.

    Robots are put in a random order; each robot except the first listens to one
    random earlier robot, plus every other earlier robot with probability
    ``edge_prob``. The first robot in the order hears the leader, the others with
    probability ``leader_prob``.

    Args:
        n: Number of followers (>= 1).
        edge_prob: Probability of each extra forward edge.
        leader_prob: Probability that a robot other than the first hears the leader.
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"random-dag-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    n = _check_n(n)
    edge_prob = _check_prob(edge_prob, "edge_prob")
    leader_prob = _check_prob(leader_prob, "leader_prob")
    b = _Builder(n, _rng(seed), _check_weight_range(weight_range))
    order = [int(v) for v in b.rng.permutation(n)]
    for k in range(1, n):
        dst = order[k]
        parent = int(b.rng.integers(k))
        for p in range(k):
            if p == parent or b.rng.random() < edge_prob:
                b.add(order[p], dst)
    b.access[order[0]] = 1.0
    for k in range(1, n):
        if b.rng.random() < leader_prob:
            b.access[order[k]] = 1.0
    return b.build(alpha, f"random-dag-{n}")


def random_digraph(
    n: int,
    edge_prob: float = 0.3,
    leader_prob: float = 0.3,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a random follower digraph with cycles that the leader reaches.

    A random spanning tree rooted at the leader is drawn (random order; the first
    robot hears the leader, each later robot listens to one random earlier robot),
    then every other ordered pair ``(j, i)``, ``i != j``, gets an edge with
    probability ``edge_prob`` and robots other than the root hear the leader with
    probability ``leader_prob``. If no directed cycle resulted and ``n >= 2``, a
    reversed copy of one random tree edge is added, so the graph always has a cycle.

    Args:
        n: Number of followers (>= 1).
        edge_prob: Probability of each extra edge (any direction).
        leader_prob: Probability that a robot other than the root hears the leader.
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"random-digraph-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    n = _check_n(n)
    edge_prob = _check_prob(edge_prob, "edge_prob")
    leader_prob = _check_prob(leader_prob, "leader_prob")
    b = _Builder(n, _rng(seed), _check_weight_range(weight_range))
    order = [int(v) for v in b.rng.permutation(n)]
    tree_edges: list[tuple[int, int]] = []
    for k in range(1, n):
        src = order[int(b.rng.integers(k))]
        b.add(src, order[k])
        tree_edges.append((src, order[k]))
    for dst in range(n):
        for src in range(n):
            if src != dst and b.weights[dst, src] == 0 and b.rng.random() < edge_prob:
                b.add(src, dst)
    b.access[order[0]] = 1.0
    for k in range(1, n):
        if b.rng.random() < leader_prob:
            b.access[order[k]] = 1.0
    if n >= 2:
        if _acyclic(b.weights):
            src, dst = tree_edges[int(b.rng.integers(len(tree_edges)))]
            b.add(dst, src)
    return b.build(alpha, f"random-digraph-{n}")
