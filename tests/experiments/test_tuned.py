"""Tuned tables: shipped per scenario, reused only for their own fingerprint, never stale."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from etc_envs import SCENARIO_NAMES, cli, make_scenario
from etc_envs.experiments import tuned
from etc_envs.experiments.tuned import SHIPPED_DIR, TunerSettings, find_table, read_table
from etc_envs.experiments.tuning import (
    DEFAULT_PRICES,
    TUNE_SEED,
    _spot_check,
    search_family,
    tune_families,
    tune_records,
)

DEFAULT = TunerSettings(tune_episodes=8, tune_seed=TUNE_SEED, prices=DEFAULT_PRICES)
#: The scenarios whose tables the package ships (every registered one at its defaults).
SHIPPED = sorted(SHIPPED_DIR.glob("*.json"))


# ------------------------------------------------------------------ fingerprints
def test_fingerprints_are_the_same_in_another_process():
    code = ("import json; from etc_envs import make_scenario, SCENARIO_NAMES; "
            "print(json.dumps({n: make_scenario(n).fingerprint for n in SCENARIO_NAMES}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert json.loads(out) == {n: make_scenario(n).fingerprint for n in SCENARIO_NAMES}
    assert len(set(json.loads(out).values())) == len(SCENARIO_NAMES)


def _variants():
    base = make_scenario("paper-sim-all")
    return {
        "horizon": base.with_horizon(10.0),
        "loss": base.with_links(loss=0.1),
        "delay": base.with_links(delay=1),
        "delay_mode": base.with_links(delay=2, delay_mode="random"),
        "hold": base.with_links(hold="first_order"),
        "dt": base.with_params(dt=0.01),
        "position_noise": base.with_params(position_noise=0.001),
        "motion_noise": base.with_params(motion_noise=0.01),
        "feedforward": base.with_params(feedforward=True),
        "randomize": base.with_params(randomize={"loss": (0.0, 0.1)}),
        "init_spread": base.with_params(init_spread=2.0),
        "alpha": base.with_topology(base.topology.with_alpha(3.0)),
        "weights": base.with_topology(type(base.topology)(
            base.topology.weights * 1.5, base.topology.leader_access, base.topology.alpha)),
        "c0": dataclasses.replace(base, c0=0.02),
        "robot": base.with_robot(),
        "reference": make_scenario("stop-and-go"),
        "reference_speed": make_scenario("stop-and-go", max_speed=0.3),
        "sigma": make_scenario("noisy-team", sigma=0.04),
    }


def test_every_setting_changes_the_fingerprint_and_nothing_else_does():
    base = make_scenario("paper-sim-all")
    prints = {name: sc.fingerprint for name, sc in _variants().items()}
    assert None not in prints.values()
    assert base.fingerprint not in prints.values()
    assert len(set(prints.values())) == len(prints), prints
    # the name, the description, the twin and a setting at its default change nothing
    same = [dataclasses.replace(base, name="mine", description="x"),
            base.with_params(twin=True), base.with_links(loss=0.0),
            make_scenario("paper-sim-all", horizon=30.0)]
    assert {sc.fingerprint for sc in same} == {base.fingerprint}
    assert make_scenario("random-dag", topology_seed=1).fingerprint != \
        make_scenario("random-dag").fingerprint


def test_a_scenario_that_cannot_be_described_has_no_fingerprint_and_is_tuned_now():
    base = make_scenario("paper-sim-all", horizon=0.2)
    odd = dataclasses.replace(base, reference_factory=lambda b: base.reference_factory(b))
    assert odd.definition is None and odd.fingerprint is None
    quick = dataclasses.replace(DEFAULT, tune_episodes=1, quick=True)
    (record,) = tune_records(odd, ["periodic"], quick)
    assert record.search["source"] == "tuned now"
    assert "no fingerprint" in record.search["reason"]


# ------------------------------------------------------------------ shipped tables
def test_the_package_ships_a_table_for_every_registered_scenario():
    tables = {read_table(p).scenario: read_table(p) for p in SHIPPED}
    assert sorted(tables) == sorted(SCENARIO_NAMES)
    for name, table in tables.items():
        assert table.fingerprint == make_scenario(name).fingerprint, name
        assert table.settings == DEFAULT
        assert find_table(make_scenario(name).fingerprint, DEFAULT, tuned.table_dirs())[0] \
            is not None
        for family, record in table.families.items():
            assert record.points, (name, family)
            assert {q for p in record.points for q in p["best_for"]} <= set(DEFAULT_PRICES)


#: Spot-checked in the fast tier (one scenario that draws nothing after its reset, one that
#: does); every other shipped table in the system tier, which CI runs too.
FAST_SPOT_CHECKS = ("paper-sim-all", "noisy-team")


@pytest.mark.parametrize("path", [
    pytest.param(p, id=p.stem, marks=() if p.stem in FAST_SPOT_CHECKS else pytest.mark.system)
    for p in SHIPPED])
def test_every_shipped_table_passes_its_spot_check(path):
    # the J_λ-best points of every family, evaluated again now: the code still simulates
    # what the table was tuned on
    table = read_table(path)
    scenario = make_scenario(table.scenario)
    for family, record in table.families.items():
        assert _spot_check(scenario, record, DEFAULT) is None, family


def _rounded(point: dict) -> dict:
    """A tuning point with its float figures to 9 significant digits."""
    return {k: float(f"{v:.9g}") if isinstance(v, float) else v for k, v in point.items()}


def test_a_fresh_search_derives_the_shipped_table():
    scenario = make_scenario("paper-sim-all")
    table, _ = find_table(scenario.fingerprint, DEFAULT, tuned.table_dirs())
    shipped = table.families["periodic"]
    (now,) = tune_records(scenario, ["periodic"], DEFAULT, tables=None)
    # the same points, specs and flags; the figures to 1e-9 (numpy and BLAS builds differ in
    # the last bits of a mean: 0.0003885249799689639 against ...96903984 on numpy 2.4.6)
    assert [_rounded(p) for p in now.points] == [_rounded(p) for p in shipped.points]
    assert now.grid_size == shipped.grid_size
    # a smaller search (quick: half the grid, two rounds) finds no λ's J_λ-best point better
    # than the shipped one's by more than the tuner's own tolerance: the J_λ-best points are
    # what the table serves (train.py's bases, the benchmark's best rule). The fronts
    # themselves differ by more in places (a local pocket of ~8 % at one rate on
    # paper-sim-all's predictive front, where the small search happened to sample), which
    # the closing note of issue 26 reports; the round-over-round tolerance bounds a round's
    # move, not the distance to every point a differently seeded search may find.
    quick = search_family(scenario, "predictive", episodes=8, seed=TUNE_SEED, quick=True)
    from etc_envs.experiments.tuning import family_record, j_of_point

    small = family_record(scenario, "predictive", quick, prices=DEFAULT_PRICES,
                          tolerance=DEFAULT.tolerance)
    ell = scenario.length_scale
    for price in DEFAULT_PRICES:
        shipped_j = min(j_of_point(p, price, ell) for p in table.families["predictive"].points)
        fresh_j = min(j_of_point(p, price, ell) for p in small.points)
        assert fresh_j >= shipped_j * (1.0 - DEFAULT.tolerance), price


def test_a_stale_table_is_tuned_now(tmp_path):
    scenario = make_scenario("paper-sim-all")
    table, _ = find_table(scenario.fingerprint, DEFAULT, tuned.table_dirs())
    data = json.loads(table.path.read_text())
    point = next(p for p in data["families"]["periodic"]["points"] if p["best_for"])
    point["tune_error"] *= 1.001   # what a change in the simulator would do
    (tmp_path / "stale.json").write_text(json.dumps(data))
    (record,) = tune_records(scenario, ["periodic"], DEFAULT, tables=[tmp_path])
    assert record.search["source"] == "tuned now"
    assert record.search["reason"].startswith("stale")


# ------------------------------------------------------------------ reuse and non-reuse
def test_a_table_gives_the_rows_a_fresh_search_gives(tmp_path):
    scenario = make_scenario("paper-sim-partial", horizon=1.0)
    settings = dataclasses.replace(DEFAULT, tune_episodes=2)
    from etc_envs.experiments.tuning import write_tuned_table

    path = write_tuned_table(scenario, ["periodic", "predictive"], settings=settings,
                             out_dir=tmp_path)
    assert path.name == f"paper-sim-partial-{scenario.fingerprint[:8]}.json"
    kw = {"tune_episodes": 2, "eval_episodes": 3}
    fresh = tune_families(scenario, ["periodic", "predictive"], tables=None, **kw)
    reused = tune_families(scenario, ["periodic", "predictive"], tables=[tmp_path], **kw)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "search"} for r in rows]

    assert strip(reused) == strip(fresh)
    assert {r["search"]["source"] for r in reused[1:]} == {"shipped"}
    assert {r["search"]["source"] for r in fresh[1:]} == {"tuned now"}
    # a subset of the table's prices is served; a price it was not tuned for is not
    subset = tune_families(scenario, ["periodic"], tables=[tmp_path], prices=(1e-3,), **kw)
    assert subset[1]["search"]["source"] == "shipped"
    assert {q for r in subset for q in r["tuned_for"]} == {1e-3}
    other = tune_families(scenario, ["periodic"], tables=[tmp_path], prices=(2e-3,), **kw)
    assert other[1]["search"]["source"] == "tuned now"
    assert "not 0.002" in other[1]["search"]["reason"]


@pytest.mark.parametrize("change", ["horizon", "loss", "alpha", "reference_speed"])
def test_a_changed_scenario_never_reuses_the_table(change):
    variant = _variants()[change]
    table, why = find_table(variant.fingerprint, DEFAULT, tuned.table_dirs())
    assert table is None and "fingerprint" in why
    # another tuner setting is not served either
    name = "stop-and-go" if change == "reference_speed" else "paper-sim-all"
    fingerprint = make_scenario(name).fingerprint
    assert find_table(fingerprint, DEFAULT, tuned.table_dirs())[0] is not None
    fewer = dataclasses.replace(DEFAULT, tune_episodes=4)
    table, why = find_table(fingerprint, fewer, tuned.table_dirs())
    assert table is None and "tune_episodes=8" in why


def test_the_benchmark_says_shipped_or_tuned_now(tmp_path, capsys):
    common = ["--scenario", "paper-sim-all", "--horizon", "0.5", "--family", "periodic",
              "--episodes", "2", "--limit", "off"]
    tables = tmp_path / "tables"
    assert cli.main(["tune", "--scenario", "paper-sim-all", "--horizon", "0.5", "--family",
                     "periodic", "--out", str(tables), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)["tables"]
    assert [Path(w["table"]).parent for w in written] == [tables]
    assert cli.main(["benchmark", "--out", str(tmp_path / "a"), *common,
                     "--tables", str(tables)]) == 0
    report = (tmp_path / "a" / "report.md").read_text()
    assert "paper-sim-all: shipped periodic" in report
    assert cli.main(["benchmark", "--out", str(tmp_path / "b"), *common]) == 0
    report = (tmp_path / "b" / "report.md").read_text()
    assert "paper-sim-all: tuned now periodic" in report
    assert "no tuned table has this scenario's fingerprint" in report
    assert cli.main(["benchmark", "--out", str(tmp_path / "c"), *common, "--retune",
                     "--tables", str(tables)]) == 0
    assert "asked to tune now" in (tmp_path / "c" / "report.md").read_text()
    capsys.readouterr()
    assert cli.main(["benchmark", "--out", str(tmp_path / "d"), *common,
                     "--tables", str(tmp_path / "missing")]) == 2
    assert "--tables" in capsys.readouterr().err


def test_a_damaged_table_file_is_not_read(tmp_path):
    shutil.copy(SHIPPED[0], tmp_path / "a.json")
    (tmp_path / "b.json").write_text("{not json")
    (tmp_path / "c.json").write_text(json.dumps({"format": 99}))
    table = read_table(tmp_path / "a.json")
    found, _ = find_table(table.fingerprint, DEFAULT, [tmp_path])
    assert found is not None and found.path == tmp_path / "a.json"
    for name in ("b.json", "c.json"):
        with pytest.raises(ValueError, match="tuned table"):
            read_table(tmp_path / name)


def test_teachers_are_kept_per_scenario_not_per_name():
    # two random DAGs share the name "random-dag"; each gets the rule tuned on its own graph
    from etc_envs import training

    a = make_scenario("random-dag", topology_seed=0, horizon=1.0)
    b = make_scenario("random-dag", topology_seed=3, horizon=1.0)   # periodic:0.04 there
    assert a.name == b.name and a.fingerprint != b.fingerprint
    saved = dict(training._TEACHERS)
    try:
        training._TEACHERS.clear()
        alone_b = training.best_teacher(b, 1e-3, episodes=1, quick=True,
                                        families=("periodic",))
        training._TEACHERS.clear()
        first_a = training.best_teacher(a, 1e-3, episodes=1, quick=True,
                                        families=("periodic",))
        then_b = training.best_teacher(b, 1e-3, episodes=1, quick=True,
                                       families=("periodic",))
        assert then_b == alone_b
        assert first_a != alone_b   # else the test could not tell the two apart
    finally:
        training._TEACHERS.clear()
        training._TEACHERS.update(saved)
