"""Tuned tables: the tuner's result per scenario, shipped as data so that it is never redone.

Tuning every trigger family (:func:`etc_envs.experiments.tuning.tune_families`) is most of a
benchmark's cost, and its result depends only on the scenario, the tuner's settings and the
code. So the result is written once per scenario as a *tuned table*
(``etc_envs/data/tuned/<scenario>.json``, by ``python -m etc_envs tune``) and read back by the
benchmark, ``train.py``, ``sweep.py`` and a learned policy's base rule, which then only
evaluate the chosen points on their held-out episodes.

A table holds, per family, every point of its tuning front and each λ's J_λ-best point (spec,
rate and comm_error on the tuning seeds, their index in the search), the search's
convergence record, the tuner's settings and the **fingerprint** of the scenario's definition
(:attr:`etc_envs.scenarios.Scenario.fingerprint`: topology, reference, thresholds, every
simulation setting, links, horizon and dt). A table is used only

* for a scenario with the same fingerprint (another ``--loss``, horizon, graph or parameter
  is another scenario: it is tuned on the spot, and the report says "tuned now"),
* with the same tuner settings (tuning episodes and seed, grid, rounds, tolerance) and prices
  λ that the table was tuned for (a subset is fine: every λ's choice is its own),
* after a spot check: each reused family's J_λ-best points are evaluated again on the tuning
  seeds and must give the table's figures (relative 1e-6); code that simulates differently
  makes the table stale, and the family is tuned now.

This module reads, matches and writes tables; the search and the spot check are in
:mod:`etc_envs.experiments.tuning`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from etc_envs.checks import UsageError

__all__ = ["TunerSettings", "FamilyRecord", "TunedTable", "SHIPPED_DIR", "SHIPPED",
           "TABLE_FORMAT", "find_table", "write_table", "read_table", "table_dirs",
           "shipped_table"]

#: The folder of the package's own tables (``etc_envs/data/tuned``).
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "data" / "tuned"
#: The format of a table file; a file of another format is never read.
TABLE_FORMAT = 1
#: A table file larger than this is refused unread (the shipped ones are ~100 KB).
MAX_TABLE_BYTES = 16 * 1024**2


@dataclass(frozen=True)
class TunerSettings:
    """The tuner's settings that a search's result depends on.

    Attributes:
        tune_episodes: episodes per evaluated point.
        tune_seed: seed of the tuning episodes.
        prices: the λ whose J_λ-best points steer the search (sorted).
        quick: short grids and two rounds (smoke tests).
        max_rounds: refinement rounds at most.
        tolerance: the convergence rule's largest move of the front.
        refine_points: front points refined around per round.
    """

    tune_episodes: int
    tune_seed: int
    prices: tuple[float, ...]
    quick: bool = False
    max_rounds: int = 12
    tolerance: float = 0.03
    refine_points: int = 12

    def __post_init__(self) -> None:
        object.__setattr__(self, "prices", tuple(sorted(float(p) for p in self.prices)))

    def serves(self, wanted: TunerSettings) -> str | None:
        """Why a table tuned with these settings cannot serve ``wanted`` (``None``: it can)."""
        for f in dataclasses.fields(self):
            if f.name != "prices" and getattr(self, f.name) != getattr(wanted, f.name):
                return (f"it was tuned with {f.name}={getattr(self, f.name)!r}, this run asks "
                        f"for {getattr(wanted, f.name)!r}")
        missing = sorted(set(wanted.prices) - set(self.prices))
        if missing:
            return (f"it was tuned for λ in {{{', '.join(f'{p:g}' for p in self.prices)}}}, "
                    f"not {', '.join(f'{p:g}' for p in missing)}")
        return None

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON data."""
        return {**dataclasses.asdict(self), "prices": list(self.prices)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TunerSettings:
        """Settings from :meth:`to_json` data.

        Raises:
            ValueError: a field is missing or of the wrong type.
        """
        try:
            return cls(tune_episodes=_int(data["tune_episodes"]),
                       tune_seed=_int(data["tune_seed"]),
                       prices=tuple(float(p) for p in data["prices"]),
                       quick=bool(data["quick"]), max_rounds=_int(data["max_rounds"]),
                       tolerance=float(data["tolerance"]),
                       refine_points=_int(data["refine_points"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise UsageError(f"bad tuner settings ({exc})") from None


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"expected an integer, got {value!r}")
    return value


@dataclass
class FamilyRecord:
    """What a family's search chose: the part of it the held-out evaluation needs.

    Attributes:
        family: the family.
        points: the tuning front's points and each λ's J_λ-best point, in search order:
            ``{"k": index in the search, "spec", "tune_rate", "tune_error", "front": on the
            tuning front, "best_for": the λ it is J_λ-best for (and better than always)}``.
        grid_size: points the search evaluated.
        grid_diverged: of those, the ones with a diverged tuning episode (never chosen).
        search: the search's record (:meth:`etc_envs.experiments.tuning.Search.summary`:
            evaluations, rounds, the front's move per round, converged, tolerance, seconds)
            plus ``source``: ``"tuned now"`` or ``"shipped"`` (with the table's ``table``
            fingerprint), and ``reason`` when a table could not be used.
    """

    family: str
    points: list[dict[str, Any]]
    grid_size: int
    grid_diverged: int
    search: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The record as JSON data (without the run-specific ``source`` fields)."""
        search = {k: v for k, v in self.search.items() if k not in ("source", "table",
                                                                     "reason")}
        return {"points": self.points, "grid_size": self.grid_size,
                "grid_diverged": self.grid_diverged, "search": search}

    @classmethod
    def from_json(cls, family: str, data: Mapping[str, Any]) -> FamilyRecord:
        """A record from :meth:`to_json` data.

        Raises:
            ValueError: a field is missing or of the wrong type.
        """
        try:
            points = [{"k": _int(p["k"]), "spec": str(p["spec"]),
                       "tune_rate": float(p["tune_rate"]), "tune_error": float(p["tune_error"]),
                       "front": bool(p["front"]),
                       "best_for": [float(q) for q in p["best_for"]]}
                      for p in data["points"]]
            return cls(family, points, _int(data["grid_size"]), _int(data["grid_diverged"]),
                       dict(data["search"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise UsageError(f"bad record of family {family!r} ({exc})") from None


@dataclass
class TunedTable:
    """One scenario's tuned table (a file of :func:`write_table`).

    Attributes:
        scenario: the scenario's name when it was tuned.
        fingerprint: its :attr:`~etc_envs.scenarios.Scenario.fingerprint`.
        settings: the tuner's settings.
        families: ``{family: FamilyRecord}``.
        written: who wrote it and when (``by``, ``version``, ``date``).
        path: the file it was read from (``None`` before it is written).
    """

    scenario: str
    fingerprint: str
    settings: TunerSettings
    families: dict[str, FamilyRecord]
    written: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None


#: Stands for :data:`SHIPPED_DIR` in a list of table folders, resolved where the lookup runs
#: (a Ray worker reads its own installed package's tables, not the driver's path).
SHIPPED = ":shipped:"


def table_dirs(extra: Iterable[str | os.PathLike[str]] = ()) -> list[str | Path]:
    """The folders tables are looked up in: ``extra`` first, then the package's own."""
    return [*(Path(d) for d in extra), SHIPPED]


_CACHE: dict[tuple[str, int, int], TunedTable | None] = {}


def read_table(path: str | os.PathLike[str]) -> TunedTable:
    """Read a table file.

    Raises:
        ValueError: not a table of :data:`TABLE_FORMAT` (or larger than 16 MiB, or damaged).
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_TABLE_BYTES:
            raise UsageError(f"{path} is larger than {MAX_TABLE_BYTES} bytes")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise UsageError(f"{path} is not a readable tuned table ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != TABLE_FORMAT:
        raise UsageError(f"{path} is not a tuned table of format {TABLE_FORMAT}")
    try:
        families = data["families"]
        if not isinstance(families, dict):
            raise TypeError("families is not an object")
        return TunedTable(scenario=str(data["scenario"]),
                          fingerprint=str(data["fingerprint"]),
                          settings=TunerSettings.from_json(data["tuner"]),
                          families={str(f): FamilyRecord.from_json(str(f), r)
                                    for f, r in families.items()},
                          written=dict(data.get("written") or {}), path=path)
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{path} is not a valid tuned table ({exc})") from None


def _cached(path: Path) -> TunedTable | None:
    """:func:`read_table` once per file version (``None``: not a valid table)."""
    try:
        stat = path.stat()
    except OSError:
        return None
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _CACHE:
        try:
            _CACHE[key] = read_table(path)
        except ValueError:
            _CACHE[key] = None
    return _CACHE[key]


def shipped_table(name: str) -> TunedTable | None:
    """The package's own table file ``<name>.json`` (read once; ``None``: none or invalid).

    By file name, whatever scenario it now fits: for what its tuning recorded (``written``),
    never for its figures (:func:`find_table` matches those by fingerprint).
    """
    return _cached(SHIPPED_DIR / f"{name}.json")


def find_table(fingerprint: str | None, settings: TunerSettings,
               dirs: Sequence[str | os.PathLike[str]]) -> tuple[TunedTable | None, str]:
    """The first table in ``dirs`` for ``fingerprint`` whose settings serve ``settings``.

    ``dirs`` are folders, or :data:`SHIPPED` for the package's own (:data:`SHIPPED_DIR`).

    Returns:
        ``(table, "")``, or ``(None, why not)``: no fingerprint (a scenario that cannot be
        described), no table of this fingerprint, or tables whose settings differ.
    """
    if fingerprint is None:
        return None, "the scenario has no fingerprint (a factory that cannot be described)"
    reasons = []
    for where in dirs:
        folder = SHIPPED_DIR if where == SHIPPED else Path(where)
        if not folder.is_dir():
            continue
        for path in sorted(folder.glob("*.json")):
            table = _cached(path)
            if table is None or table.fingerprint != fingerprint:
                continue
            why = table.settings.serves(settings)
            if why is None:
                return table, ""
            reasons.append(f"{path.name}: {why}")
    if reasons:
        return None, "; ".join(reasons)
    return None, "no tuned table has this scenario's fingerprint"


def write_table(name: str, fingerprint: str, settings: TunerSettings,
                records: Sequence[FamilyRecord], out_dir: str | os.PathLike[str], *,
                default: bool, written: Mapping[str, Any] | None = None) -> Path:
    """Write a scenario's table to ``out_dir/<name>.json`` (a variant: ``<name>-<fp8>.json``).

    Args:
        name: the scenario's name.
        fingerprint: its fingerprint.
        settings: the tuner's settings.
        records: one per family.
        out_dir: the folder (created).
        default: the scenario is the registered one with its default parameters (the file
            is named after it); otherwise the name carries the fingerprint's first 8 digits.
        written: who wrote it (``by``, ``version``, ``date``, ...).

    Returns:
        The file's path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / (f"{name}.json" if default else f"{name}-{fingerprint[:8]}.json")
    data = {"format": TABLE_FORMAT, "scenario": name, "fingerprint": fingerprint,
            "tuner": settings.to_json(), "written": dict(written or {}),
            "families": {r.family: r.to_json() for r in records}}
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
