"""Tests for etc_envs.topology."""

from __future__ import annotations

import json
import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from etc_envs.topology import (
    Topology,
    chain,
    paper_experiment,
    paper_simulation,
    random_dag,
    random_digraph,
    reachable_from_leader,
    star,
    tree,
)

# Edge lists written out here, independently of the module: [from, to, w] = `to` listens to `from`.
SIM_EDGES = [
    (1, 2, 4.95),
    (2, 3, 2.10),
    (2, 10, 3.0),
    (1, 8, 2.25),
    (8, 6, 1.5),
    (8, 7, 1.5),
    (7, 4, 3.15),
    (4, 9, 4.5),
    (9, 5, 3.0),
]
EXP_EDGES = [(1, 2, 3.0), (2, 3, 3.0), (2, 4, 3.0)]


def reference_h(n: int, edges, links, alpha: float) -> np.ndarray:
    """H = L + alpha*M built by hand from a 1-based edge list."""
    w = np.zeros((n, n))
    for src, dst, weight in edges:
        w[dst - 1, src - 1] = weight
    m = np.zeros(n)
    m[[i - 1 for i in links]] = 1.0
    return np.diag(w.sum(axis=1)) - w + alpha * np.diag(m)


def mu2(h: np.ndarray) -> float:
    """Logarithmic 2-norm of A = -kron(H, I2)."""
    a = -np.kron(h, np.eye(2))
    return float(np.linalg.eigvalsh((a + a.T) / 2).max())


def small_valid_dict() -> dict:
    return {"robots": 3, "edges": [[1, 2, 1.0], [2, 3, 2.0]], "alpha": 1.5, "leader_links": [1]}


# --------------------------------------------------------------------------- matrices


def test_laplacian_and_pinned_laplacian():
    topo = Topology([[0, 0, 2.0], [1.0, 0, 0], [0, 3.0, 0]], [1, 0, 0], alpha=2.0)
    w = topo.weights
    lap = topo.laplacian
    np.testing.assert_allclose(lap.sum(axis=1), 0.0)
    np.testing.assert_allclose(lap, np.diag(w.sum(axis=1)) - w)
    np.testing.assert_allclose(topo.leader_matrix, np.diag([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(topo.pinned_laplacian, lap + 2.0 * np.diag([1.0, 0, 0]))
    assert topo.n == 3
    assert topo.edges == [(1, 2, 1.0), (2, 3, 3.0), (3, 1, 2.0)]
    assert topo.leader_links == [1]
    assert not topo.is_acyclic()


def test_arrays_are_readonly_float64():
    topo = Topology(np.array([[0, 1], [1, 0]], dtype=int), np.array([True, False]), alpha=1)
    assert topo.weights.dtype == np.float64
    assert topo.leader_access.dtype == np.float64
    assert topo.leader_access.tolist() == [1.0, 0.0]
    assert isinstance(topo.alpha, float)
    with pytest.raises(ValueError):
        topo.weights[0, 1] = 5.0
    with pytest.raises(ValueError):
        topo.leader_access[0] = 0.0


def test_input_arrays_are_copied():
    w = np.array([[0.0, 0.0], [1.0, 0.0]])
    topo = Topology(w, [1, 0], alpha=1.0)
    w[1, 0] = 7.0
    assert topo.weights[1, 0] == 1.0


@pytest.mark.parametrize("topo", [paper_experiment(), paper_simulation(), chain(5, seed=0)])
def test_laplacian_rows_sum_to_zero_presets(topo):
    np.testing.assert_allclose(topo.laplacian.sum(axis=1), 0.0, atol=1e-12)
    assert np.all(np.diag(topo.laplacian) >= 0)
    off = topo.laplacian - np.diag(np.diag(topo.laplacian))
    assert np.all(off <= 0)


# --------------------------------------------------------------------------- presets


def test_paper_simulation_all():
    topo = paper_simulation()
    assert topo.n == 10
    assert topo.name == "paper-sim-all"
    assert topo.alpha == 2.5
    assert topo.leader_links == list(range(1, 11))
    assert topo.edges == sorted(SIM_EDGES)
    assert topo.is_acyclic()
    h = reference_h(10, SIM_EDGES, range(1, 11), 2.5)
    np.testing.assert_allclose(topo.pinned_laplacian, h)
    assert mu2(h) == pytest.approx(-1.0245, abs=1e-4)
    assert mu2(topo.pinned_laplacian) == pytest.approx(mu2(h), abs=1e-12)


def test_paper_simulation_partial():
    topo = paper_simulation("partial")
    assert topo.name == "paper-sim-partial"
    assert topo.alpha == 5.0
    assert topo.leader_links == [1, 2, 5, 9]
    assert topo.edges == sorted(SIM_EDGES)
    h = reference_h(10, SIM_EDGES, [1, 2, 5, 9], 5.0)
    np.testing.assert_allclose(topo.pinned_laplacian, h)
    assert mu2(h) == pytest.approx(-0.1092, abs=1e-4)
    assert mu2(topo.pinned_laplacian) == pytest.approx(mu2(h), abs=1e-12)


def test_paper_simulation_custom_links_and_alpha():
    topo = paper_simulation([1, 4], alpha=3.0)
    assert topo.leader_links == [1, 4]
    assert topo.alpha == 3.0
    assert paper_simulation("all", alpha=1.0).alpha == 1.0
    with pytest.raises(ValueError, match="cannot be reached from the leader"):
        paper_simulation([2])
    with pytest.raises(ValueError, match="leader_links must be"):
        paper_simulation("some")


def test_paper_experiment():
    topo = paper_experiment()
    assert topo.n == 4
    assert topo.name == "paper-experiment"
    assert topo.alpha == 3.5
    assert topo.leader_links == [1, 3]
    assert topo.edges == EXP_EDGES
    h = reference_h(4, EXP_EDGES, [1, 3], 3.5)
    np.testing.assert_allclose(topo.pinned_laplacian, h)
    assert mu2(h) == pytest.approx(-0.7723, abs=1e-4)
    assert mu2(topo.pinned_laplacian) == pytest.approx(mu2(h), abs=1e-12)
    assert paper_experiment(alpha=1.0).alpha == 1.0


def test_with_alpha_and_with_leader_links():
    topo = paper_simulation()
    t2 = topo.with_alpha(4.0)
    assert t2.alpha == 4.0 and topo.alpha == 2.5
    assert t2.edges == topo.edges and t2.leader_links == topo.leader_links
    t3 = topo.with_leader_links([9, 1, 2, 5])
    assert t3.leader_links == [1, 2, 5, 9]
    assert t3.alpha == 2.5
    with pytest.raises(ValueError, match="alpha must be a positive finite number"):
        topo.with_alpha(0.0)
    with pytest.raises(ValueError, match="robots are numbered 1..10"):
        topo.with_leader_links([11])
    with pytest.raises(ValueError, match="no robot hears the leader"):
        topo.with_leader_links([])


def test_eq_hash_repr():
    a, b = paper_experiment(), paper_experiment()
    assert a == b and hash(a) == hash(b)
    assert a != paper_experiment(alpha=3.0)
    assert a != paper_simulation()
    assert a != "paper-experiment"
    r = repr(a)
    for piece in ("paper-experiment", "n=4", "edges=3", "alpha=3.5", "[1, 3]"):
        assert piece in r


# --------------------------------------------------------------------------- reachability


def test_reachable_from_leader():
    w = np.zeros((4, 4))
    w[1, 0] = 1.0  # 1 -> 2
    w[2, 3] = 1.0  # 4 -> 3
    reached = reachable_from_leader(w, [1, 0, 0, 0])
    assert reached.dtype == bool
    assert reached.tolist() == [True, True, False, False]
    assert reachable_from_leader(w, [0, 0, 0, 1]).tolist() == [False, False, True, True]
    assert reachable_from_leader(w, [0, 0, 0, 0]).tolist() == [False] * 4


# --------------------------------------------------------------------------- serialization


@pytest.mark.parametrize(
    "topo",
    [
        paper_experiment(),
        paper_simulation(),
        paper_simulation("partial"),
        random_digraph(7, seed=3),
    ],
)
def test_json_round_trip(topo, tmp_path):
    text = topo.to_json()
    data = json.loads(text)
    assert set(data) == {"robots", "edges", "alpha", "leader_links", "name"}
    assert data["robots"] == topo.n
    assert Topology.from_json(text) == topo
    assert Topology.from_json(topo.to_json(indent=None)) == topo
    assert Topology.from_dict(topo.to_dict()) == topo
    path = tmp_path / "topo.json"
    topo.save(path)
    assert Topology.load(path) == topo
    assert Topology.load(str(path)) == topo


def test_json_contract_format():
    data = json.loads(paper_experiment().to_json())
    assert data == {
        "robots": 4,
        "edges": [[1, 2, 3.0], [2, 3, 3.0], [2, 4, 3.0]],
        "alpha": 3.5,
        "leader_links": [1, 3],
        "name": "paper-experiment",
    }


def test_from_dict_without_name():
    topo = Topology.from_dict(small_valid_dict())
    assert topo.name == "custom"
    assert topo.edges == [(1, 2, 1.0), (2, 3, 2.0)]
    assert topo.leader_links == [1]
    assert topo.alpha == 1.5


@pytest.mark.parametrize(
    "topo", [paper_experiment(), paper_simulation("partial"), random_digraph(6, seed=1)]
)
def test_networkx_round_trip(topo):
    g = topo.to_networkx()
    assert isinstance(g, nx.DiGraph)
    assert set(g.nodes) == set(range(topo.n + 1))
    assert g.graph["alpha"] == topo.alpha
    assert g.graph["name"] == topo.name
    for src, dst, w in topo.edges:
        assert g[src][dst]["weight"] == w
    assert sorted(g.successors(0)) == topo.leader_links
    assert all(g[0][i]["weight"] == topo.alpha for i in topo.leader_links)
    assert g.number_of_edges() == len(topo.edges) + len(topo.leader_links)
    assert Topology.from_networkx(g) == topo


def test_from_networkx_alpha_sources_and_overrides():
    g = nx.DiGraph()
    g.add_edge(0, 1, weight=2.0)
    g.add_edge(1, 2)  # missing weight -> 1.0
    g.add_edge(1, 3, weight=4.0)
    topo = Topology.from_networkx(g)
    assert topo.alpha == 2.0
    assert topo.leader_links == [1]
    assert topo.edges == [(1, 2, 1.0), (1, 3, 4.0)]
    assert topo.name == "custom"
    g.graph["alpha"] = 3.0
    assert Topology.from_networkx(g).alpha == 3.0
    over = Topology.from_networkx(g, alpha=7.0, leader_links=[1, 3])
    assert over.alpha == 7.0
    assert over.leader_links == [1, 3]


def test_from_networkx_without_leader_node():
    g = nx.DiGraph()
    g.add_edge(1, 2, weight=1.5)
    topo = Topology.from_networkx(g, alpha=1.0, leader_links=[1])
    assert topo.n == 2 and topo.edges == [(1, 2, 1.5)]
    with pytest.raises(ValueError, match="alpha is unknown"):
        Topology.from_networkx(g, leader_links=[1])
    with pytest.raises(ValueError, match="no robot hears the leader"):
        Topology.from_networkx(g, alpha=1.0)


# --------------------------------------------------------------------------- validation


NAN = float("nan")


@pytest.mark.parametrize(
    ("weights", "access", "alpha", "match"),
    [
        ([1.0, 2.0], [1, 0], 1.0, "2-D"),
        ([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]], [1, 0], 1.0, "square"),
        (np.zeros((0, 0)), [], 1.0, "topology has no robots"),
        (
            [[0, 0, 0], [0, 0, NAN], [0, 0, 0]],
            [1, 1, 1],
            1.0,
            r"edge 3->2 has non-finite weight nan",
        ),
        (
            [[0, 0, 0], [0, 0, 0], [0, -1.0, 0]],
            [1, 1, 1],
            1.0,
            r"edge 2->3 has negative weight -1.0",
        ),
        ([[0, 0, 0], [0, 0, 0], [0, 0, 2.0]], [1, 1, 1], 1.0, "self-loop on robot 3"),
        ([[0, 0], [1, 0]], [1, 0, 0], 1.0, "leader_access must have length"),
        ([[0, 0], [1, 0]], [2, 0], 1.0, "leader_access must contain only 0/1"),
        ([[0, 0], [1, 0]], [1, 0], -1, "alpha must be a positive finite number, got -1"),
        ([[0, 0], [1, 0]], [1, 0], 0.0, "alpha must be a positive finite number, got 0.0"),
        ([[0, 0], [1, 0]], [1, 0], math.inf, "alpha must be a positive finite number, got inf"),
        ([[0, 0], [1, 0]], [1, 0], NAN, "alpha must be a positive finite number, got nan"),
        ([[0, 0], [1, 0]], [0, 0], 1.0, "no robot hears the leader"),
        (np.zeros((3, 3)), [0, 1, 0], 1.0, "robots 1, 3 cannot be reached from the leader"),
        ([[0, 0], [0, 0]], [1, 0], 1.0, "robot 2 cannot be reached from the leader"),
        ([["a", 0], [0, 0]], [1, 0], 1.0, "numeric"),
    ],
)
def test_init_validation(weights, access, alpha, match):
    with pytest.raises(ValueError, match=match):
        Topology(weights, access, alpha)


def _with(**changes):
    d = small_valid_dict()
    for key, value in changes.items():
        if value is ...:
            del d[key]
        else:
            d[key] = value
    return d


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_with(edges=...), "topology JSON is missing key 'edges'"),
        (_with(robots=...), "topology JSON is missing key 'robots'"),
        (_with(alpha=...), "topology JSON is missing key 'alpha'"),
        (_with(leader_links=...), "topology JSON is missing key 'leader_links'"),
        (_with(colour="red"), "unknown key.*'colour'"),
        (_with(robots=0, edges=[], leader_links=[]), "topology has no robots"),
        (_with(robots=-2), "positive"),
        (_with(robots="3"), "'robots' must be an integer"),
        (_with(robots=3.0), "'robots' must be an integer"),
        (_with(edges={"a": 1}), "'edges' must be a list"),
        (_with(leader_links=1), "'leader_links' must be a list"),
        (_with(name=5), "'name' must be a string"),
        (_with(edges=[[1, 2]]), r"triple"),
        (_with(edges=[5]), r"triple"),
        (_with(edges=[[1, 2, 1.0], [2, 3, NAN]]), r"edge 2->3 has non-finite weight nan"),
        (_with(edges=[[1, 2, 1.0], [2, 3, -1.0]]), r"edge 2->3 has negative weight -1.0"),
        (_with(edges=[[1, 2, 1.0], [2, 3, 0]]), r"edge 2->3 has weight 0; list only positive"),
        (_with(edges=[[1, 2, 1.0], [2, 3, "x"]]), r"edge 2->3 has non-numeric weight"),
        (_with(edges=[[1, 2, 1.0], [3, 3, 1.0]]), "self-loop on robot 3"),
        (_with(edges=[[1, 2, 1.0], [2, 3, 1.0], [2, 3, 2.0]]), r"duplicate edge 2->3"),
        (
            _with(robots=10, edges=[[1, 2, 1.0], [2, 11, 1.0]]),
            r"edge 2->11 names robot 11, but robots are numbered 1\.\.10",
        ),
        (_with(edges=[[0, 2, 1.0]]), r"edge 0->2 names robot 0, but robots are numbered 1\.\.3"),
        (_with(edges=[[1.5, 2, 1.0]]), "robot ids must be integers"),
        (_with(edges=[[1, "2", 1.0]]), "robot ids must be integers"),
        (_with(edges=[[True, 2, 1.0]]), "robot ids must be integers"),
        (_with(leader_links=[4]), r"leader link 4 names robot 4, but robots are numbered 1\.\.3"),
        (_with(leader_links=[1.0]), "robot ids must be integers"),
        (_with(leader_links=[1, 1]), "duplicate leader link 1"),
        (_with(leader_links=[]), "no robot hears the leader"),
        (_with(leader_links=[2]), "robot 1 cannot be reached from the leader"),
        (_with(edges=[[1, 2, 1.0]]), "robot 3 cannot be reached from the leader"),
        (_with(alpha=-1), "alpha must be a positive finite number, got -1"),
        (_with(alpha=0), "alpha must be a positive finite number, got 0"),
        (_with(alpha="2"), "alpha must be a positive finite number, got '2'"),
        (_with(alpha=math.inf), "alpha must be a positive finite number, got inf"),
        ([1, 2, 3], "topology JSON must be an object"),
    ],
)
def test_from_dict_validation(data, match):
    with pytest.raises(ValueError, match=match):
        Topology.from_dict(data)
    # The same data through JSON text (NaN/inf survive Python's json module).
    with pytest.raises(ValueError, match=match):
        Topology.from_json(json.dumps(data))


@pytest.mark.parametrize("text", [
    "{", "", "not json", '{"robots": 3,}',
    # issue 9: a duplicate key is an error, at any depth; digits beyond the int-string limit
    '{"robots": 2, "robots": 2, "edges": [[1, 2, 1]], "alpha": 1, "leader_links": [1]}',
    '{"robots": 2, "edges": [[1, 2, 1]], "alpha": 1, "leader_links": [1], "name": "a", '
    '"name": "b"}',
    '{"robots": 2, "edges": [{"x": 1, "x": 1}], "alpha": 1, "leader_links": [1]}',
    '{"robots": 1' + "0" * 5000 + ', "edges": [], "alpha": 1, "leader_links": [1]}',
])
def test_from_json_malformed(text):
    with pytest.raises(ValueError, match="invalid topology JSON: "):
        Topology.from_json(text)


def test_load_errors(tmp_path):
    missing = tmp_path / "nope.json"
    with pytest.raises(ValueError, match="not found.*nope.json"):
        Topology.load(missing)
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    with pytest.raises(ValueError, match="bad.json: invalid topology JSON"):
        Topology.load(bad)
    incomplete = tmp_path / "incomplete.json"
    incomplete.write_text('{"robots": 2, "alpha": 1, "leader_links": [1]}')
    with pytest.raises(ValueError, match="missing key 'edges'"):
        Topology.load(incomplete)
    with pytest.raises(ValueError, match="is a directory, not a regular file"):
        Topology.load(tmp_path)  # a directory
    latin = tmp_path / "latin.json"
    latin.write_bytes(b'{"name": "\xe9"}')
    with pytest.raises(ValueError, match="latin.json: not UTF-8 text"):
        Topology.load(latin)


def test_duplicate_key_is_named():
    text = '{"robots": 2, "edges": [[1, 2, 1]], "alpha": 1, "alpha": 2, "leader_links": [1]}'
    with pytest.raises(ValueError, match="key 'alpha' given twice"):
        Topology.from_json(text)


def test_load_size_cap(tmp_path, monkeypatch):
    import etc_envs.topology as topology

    assert topology.MAX_FILE_BYTES == 64 * 2**20
    with pytest.raises(ValueError, match="a character device, not a regular file"):
        Topology.load("/dev/zero")  # endless: refused without reading any of it
    monkeypatch.setattr(topology._codec, "MAX_FILE_BYTES", 2**20)  # where load() reads it
    text = paper_experiment().to_json()
    path = tmp_path / "padded.json"
    path.write_text(text + " " * (2**20 - len(text)))
    assert Topology.load(path) == paper_experiment()  # exactly at the cap
    path.write_text(text + " " * (2**20 + 1 - len(text)))
    with pytest.raises(ValueError, match="padded.json is larger than 1 MiB"):
        Topology.load(path)


def test_messages_do_not_echo_huge_values():
    big = "x" * 5_000_000
    cases = [{"robots": big}, {"robots": 2, "edges": big, "alpha": 1, "leader_links": [1]},
             {"robots": 2, "edges": [[big, 2, 1]], "alpha": 1, "leader_links": [1]},
             {"robots": 2, "edges": [], "alpha": 1, "leader_links": [10**3000]},
             {"robots": 10**3000, "edges": [], "alpha": 1, "leader_links": [1]},
             {"robots": 2, "edges": [], "alpha": 1, "leader_links": [1], big: 1}]
    for data in cases:
        data = {"edges": [], "alpha": 1, "leader_links": [1], **data}
        with pytest.raises(ValueError) as info:
            Topology.from_dict(data)
        assert 0 < len(str(info.value)) < 300, str(info.value)[:300]


@pytest.mark.parametrize("topo", [paper_simulation("all"), paper_simulation("partial"),
                                  paper_experiment(), random_digraph(12, seed=3),
                                  random_dag(15, seed=4)])
def test_pinned_laplacian_is_bit_identical_to_its_definition(topo):
    h = topo.pinned_laplacian
    ref = topo.laplacian + topo.alpha * topo.leader_matrix
    assert np.array_equal(h, ref) and np.array_equal(np.signbit(h), np.signbit(ref))
    assert h.flags.writeable  # a fresh array, as before


def _graph(edges, **graph_attrs):
    g = nx.DiGraph(**graph_attrs)
    for e in edges:
        if len(e) == 3:
            g.add_edge(e[0], e[1], weight=e[2])
        else:
            g.add_edge(*e)
    return g


@pytest.mark.parametrize(
    ("graph", "match"),
    [
        (_graph([(0, 1, 1.0), (1, 2, 0.0)]), r"edge 1->2 has weight 0; list only positive"),
        (_graph([(0, 1, 1.0), (1, 2, -1.0)]), r"edge 1->2 has negative weight -1.0"),
        (_graph([(0, 1, 1.0), (1, 2, NAN)]), r"edge 1->2 has non-finite weight nan"),
        (_graph([(0, 1, 1.0), (1, 2, "w")]), r"edge 1->2 has non-numeric weight"),
        (_graph([(0, 1, 1.0), (2, 2, 1.0), (1, 2)]), "self-loop on robot 2"),
        (_graph([(0, 1, 1.0), (1, 0, 1.0)]), "points into the leader"),
        (_graph([(0, 1, 1.0), (1, 3, 1.0)]), r"follower nodes must be the integers 1\.\.n"),
        (_graph([(0, 1, 1.0), (1, "b", 1.0)]), "robot ids must be integers"),
        (_graph([(0, 1, 1.0), (1, 2.5, 1.0)]), "robot ids must be integers"),
        (_graph([(0, 1, 1.0), (0, 2, 2.0)]), "leader edges have different weights"),
        (_graph([(0, 1, 1.0), (2, 3, 1.0)]), "robots 2, 3 cannot be reached from the leader"),
        (_graph([(0, 1, 1.0)], alpha=-1), "alpha must be a positive finite number, got -1"),
        (_graph([(1, 2, 1.0)], alpha=1.0), "no robot hears the leader"),
        (nx.DiGraph([(0, 1), (1, 1)]), "self-loop on robot 1"),
        (_graph([], alpha=1.0), "topology has no robots"),
        (nx.Graph([(0, 1), (1, 2)]), "DiGraph"),
        (nx.MultiDiGraph([(0, 1), (1, 2)]), "DiGraph"),
    ],
)
def test_from_networkx_validation(graph, match):
    with pytest.raises(ValueError, match=match):
        Topology.from_networkx(graph)


def test_from_networkx_override_validation():
    g = _graph([(0, 1, 1.0), (1, 2, 1.0)])
    with pytest.raises(ValueError, match=r"leader link 5 names robot 5, but robots are numbered"):
        Topology.from_networkx(g, leader_links=[5])
    with pytest.raises(ValueError, match="alpha must be a positive finite number"):
        Topology.from_networkx(g, alpha=0)


def test_from_networkx_only_leader_node():
    g = nx.DiGraph()
    g.add_node(0)
    with pytest.raises(ValueError, match="topology has no robots"):
        Topology.from_networkx(g, alpha=1.0)


# --------------------------------------------------------------------------- generators


GENERATORS = [chain, star, tree, random_dag, random_digraph]


def test_fixed_generators_structure():
    c = chain(4, seed=0)
    assert [(s, d) for s, d, _ in c.edges] == [(1, 2), (2, 3), (3, 4)]
    assert c.leader_links == [1]
    s = star(4, seed=0)
    assert [(a, b) for a, b, _ in s.edges] == [(1, 2), (1, 3), (1, 4)]
    assert s.leader_links == [1]
    t = tree(6, seed=0)
    assert len(t.edges) == 5
    assert t.leader_links == [1]
    assert all(src < dst for src, dst, _ in t.edges)
    assert sorted(d for _, d, _ in t.edges) == [2, 3, 4, 5, 6]
    assert tree(8, seed=0, leader_prob=1.0).leader_links == list(range(1, 9))


@pytest.mark.parametrize("gen", GENERATORS)
def test_generators_seeded(gen):
    assert gen(8, seed=42) == gen(8, seed=42)
    assert gen(8, seed=42) != gen(8, seed=43)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    assert gen(8, seed=rng_a) == gen(8, seed=rng_b)
    assert isinstance(gen(3), Topology)  # seed=None works


@pytest.mark.parametrize("gen", GENERATORS)
def test_generators_weight_range_and_alpha(gen):
    topo = gen(9, seed=1, weight_range=(2.0, 3.0), alpha=4.0)
    assert topo.alpha == 4.0
    assert all(2.0 <= w <= 3.0 for _, _, w in topo.edges)
    fixed = gen(5, seed=1, weight_range=(1.5, 1.5))
    assert all(w == 1.5 for _, _, w in fixed.edges)


@pytest.mark.parametrize("gen", GENERATORS)
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0}, "n must be an integer >= 1"),
        ({"n": -3}, "n must be an integer >= 1"),
        ({"n": 2.5}, "n must be an integer >= 1"),
        ({"n": 3, "weight_range": (0.0, 1.0)}, "weight_range"),
        ({"n": 3, "weight_range": (2.0, 1.0)}, "weight_range"),
        ({"n": 3, "weight_range": (1.0, math.inf)}, "weight_range"),
        ({"n": 3, "weight_range": 1.0}, "weight_range"),
        ({"n": 3, "alpha": -1.0}, "alpha must be a positive finite number"),
        ({"n": 3, "seed": "x"}, "seed must be"),
    ],
)
def test_generator_bad_arguments(gen, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gen(**kwargs)


@pytest.mark.parametrize(
    ("gen", "kwargs", "match"),
    [
        (tree, {"leader_prob": 1.5}, "leader_prob must be a probability"),
        (tree, {"leader_prob": -0.1}, "leader_prob must be a probability"),
        (random_dag, {"edge_prob": 2.0}, "edge_prob must be a probability"),
        (random_dag, {"leader_prob": -1.0}, "leader_prob must be a probability"),
        (random_digraph, {"edge_prob": -0.5}, "edge_prob must be a probability"),
        (random_digraph, {"leader_prob": NAN}, "leader_prob must be a probability"),
    ],
)
def test_generator_bad_probabilities(gen, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gen(4, seed=0, **kwargs)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**32 - 1))
def test_generators_always_valid(n, seed):
    for gen in GENERATORS:
        topo = gen(n, seed=seed)
        assert topo.n == n
        assert reachable_from_leader(topo.weights, topo.leader_access).all()
        assert gen(n, seed=seed) == topo
        assert np.all(np.diag(topo.weights) == 0)
        assert all(0.5 <= w <= 5.0 for _, _, w in topo.edges)
        assert Topology.from_json(topo.to_json()) == topo


@settings(max_examples=50, deadline=None)
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    edge_prob=st.floats(0.0, 1.0),
    leader_prob=st.floats(0.0, 1.0),
)
def test_random_dag_acyclic_and_digraph_cyclic(n, seed, edge_prob, leader_prob):
    dag = random_dag(n, edge_prob, leader_prob, seed=seed)
    assert dag.is_acyclic()
    assert len(dag.edges) >= n - 1
    assert reachable_from_leader(dag.weights, dag.leader_access).all()
    dig = random_digraph(n, edge_prob, leader_prob, seed=seed)
    assert reachable_from_leader(dig.weights, dig.leader_access).all()
    assert dig.is_acyclic() == (n == 1)
    if n >= 2:
        assert not nx.is_directed_acyclic_graph(nx.DiGraph(dig.to_networkx()))


def test_random_dag_full_edge_prob_is_tournament():
    topo = random_dag(6, edge_prob=1.0, leader_prob=0.0, seed=0)
    assert len(topo.edges) == 6 * 5 // 2
    assert len(topo.leader_links) == 1
