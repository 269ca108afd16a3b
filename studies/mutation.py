"""Mutation testing of the metrics layer with mutmut (a script, not part of every CI run).

The layer that turns runs into the numbers the README reports: ``etc_envs/sim/episode.py``,
``etc_envs/sim/twin.py``, ``etc_envs/reward.py``, ``etc_envs/experiments/metrics.py``, the
stacking in ``baselines/triggers.py``, the statistics (``etc_envs/experiments/stats.py``) and
the fronts and intervals of ``etc_envs/experiments/pareto.py`` (``[tool.mutmut]`` in
``pyproject.toml`` says which files are mutated and which tests run; mutmut runs, for each
mutant, only the tests that reach the mutated function). Then it prints the score per
module: killed / (mutants − equivalent), where a mutant with no test reaching it counts as a
survivor, and lists the survivors.

    pip install -e ".[test,mutation]"
    python studies/mutation.py                      # run (resumes), then report
    python studies/mutation.py --report-only        # report what has been run
    python studies/mutation.py "etc_envs.sim.twin*"     # only these mutants (mutmut globs)

It takes long: a killed mutant costs seconds, a surviving one its function's every covering
test (about 54 s for the rollout's ~80 tests), ~1,400 mutants in scope. mutmut keeps its
results in ``mutants/``; run without names, the script gives mutmut only the mutants that
have no result yet, so a stopped run resumes where it stopped (named mutants are re-tested).
"""

from __future__ import annotations

import argparse
import fnmatch
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The mutants the score is about, as mutmut globs over mutant names. triggers.py: only the
#: stacking (stack_policies, the classes' _stack, the stacked paper threshold, _col).
SCOPE = (
    "etc_envs.sim.episode.*",
    "etc_envs.sim.twin.*",
    "etc_envs.reward.*",
    "etc_envs.experiments.metrics.*",
    "baselines.triggers.x_stack_policies__*",
    "baselines.triggers.x__col__*",
    "baselines.triggers.x__num__*",
    "baselines.triggers.xǁTriggerPolicyǁ_stack__*",
    "baselines.triggers.xǁPaperETCǁ_stack__*",
    "baselines.triggers.xǁPaperETCǁ_stacked_threshold__*",
    "baselines.triggers.xǁDynamicTriggerǁ_stack__*",
    # the statistics layer and pareto.py's front and interval code
    "etc_envs.experiments.stats.*",
    "etc_envs.experiments.pareto.xǁFrontǁ*",
    "etc_envs.experiments.pareto.x_hypervolume__*",
    "etc_envs.experiments.pareto.xǁ_Pairedǁ*",
    "etc_envs.experiments.pareto.x__fronts_by_resample__*",
    "etc_envs.experiments.pareto.x__front__*",
    "etc_envs.experiments.pareto.x__best__*",
    "etc_envs.experiments.pareto.x_compare_policy__*",
)

#: Survivors read and found equivalent (names or mutmut globs), with why: no input changes
#: a returned number or a raised error (a progress bar, a dtype of exact integer counts or a
#: cache miss can differ).
_FLOATS = "the values are Python floats already (the constructors store float(...))"
_NEG = "reshape(-1) -> reshape(-2): NumPy takes any negative size as the inferred one"
_INF = "nan_to_num's default for ±inf is ±max float, which the clip to ±limit then caps"
_BAR = "a progress bar only"
_ALONE = "every policy runs alone instead of stacked: slower, the same per-episode numbers"
_HOLD = "with_links(hold=None) keeps the scenario's hold"
_EDGE = ("< -> <= (or > -> >=) at the 1e-12 tolerance in log space: differs only for an input "
         "exactly at the bound ± 1e-12")
EQUIVALENT: dict[str, str] = {
    "baselines.triggers.xǁTriggerPolicyǁ_stack__mutmut_13":
        "continue -> break: the only parameter that may be None (leader of relative, dynamic) "
        "is the last of every class's _array_params",
    "baselines.triggers.xǁTriggerPolicyǁ_stack__mutmut_28": "dtype=float -> None: " + _FLOATS,
    "baselines.triggers.xǁTriggerPolicyǁ_stack__mutmut_30": "dtype dropped: " + _FLOATS,
    "baselines.triggers.xǁPaperETCǁ_stacked_threshold__mutmut_4":
        "cache key _cache[0] -> _cache[1]: never a hit, so recomputed each call (same values)",
    "baselines.triggers.xǁPaperETCǁ_stacked_threshold__mutmut_28":
        "dtype=float -> None: " + _FLOATS,
    "baselines.triggers.xǁPaperETCǁ_stacked_threshold__mutmut_30": "dtype dropped: " + _FLOATS,
    "baselines.triggers.xǁPaperETCǁ_stacked_threshold__mutmut_43":
        "errstate(over=None): exp(-rate*t) <= 1 for rate, t >= 0 cannot overflow",
    "baselines.triggers.xǁPaperETCǁ_stack__mutmut_10":
        "an all-NaN leader array where all leaders are None: no row takes the leader rule",
    "baselines.triggers.xǁPaperETCǁ_stack__mutmut_19": "dtype=float -> None: floats and NaN",
    "baselines.triggers.xǁPaperETCǁ_stack__mutmut_21": "dtype dropped: floats and NaN",
    "baselines.triggers.xǁPaperETCǁ_stack__mutmut_22":
        "None kept instead of NaN: np.array([None, ...], dtype=float) stores NaN anyway",
    "etc_envs.sim.episode.xǁEpisodeStatsǁrecord_broadcasts__mutmut_4": _NEG,
    "etc_envs.sim.episode.xǁEpisodeStatsǁrecord_broadcasts__mutmut_8": _NEG,
    "etc_envs.sim.episode.xǁEpisodeStatsǁrecord_broadcasts__mutmut_14": _NEG,
    "etc_envs.sim.episode.xǁEpisodeStatsǁrecord_hold__mutmut_5": _NEG,
    "etc_envs.reward.x__capped__mutmut_11": _INF,
    "etc_envs.reward.x__capped__mutmut_12": _INF,
    "etc_envs.reward.x__capped__mutmut_15": _INF,
    "etc_envs.reward.x__capped__mutmut_16": _INF,
    "etc_envs.reward.xǁRewardǁcompute__mutmut_8": "astype(None) is astype(float64)",
    "etc_envs.sim.twin.xǁIdealTwinǁ__init____mutmut_13":
        "copy instead of deepcopy: the dynamics hold no state arrays before the first reset, "
        "and copy_state gives the twin arrays of its own then",
    "etc_envs.sim.twin.xǁIdealTwinǁcomm_error__mutmut_4": "out=None: a fresh array, same values",
    "etc_envs.sim.twin.xǁIdealTwinǁcomm_error__mutmut_7": "out dropped: a fresh array, same values",
    "etc_envs.sim.twin.xǁIdealTwinǁcomm_error__mutmut_18": "einsum subscripts in upper case",
    "etc_envs.sim.twin.xǁIdealTwinǁmeasure__mutmut_6":
        "rows None kept: a[None] = v writes every row, as a[:] = v does",
    "etc_envs.sim.twin.xǁIdealTwinǁreset__mutmut_5":
        "unreachable: Simulator.reset measures (and so gives the twin its own measurement "
        "buffer) before it resets the twin",
    # metrics: progress bars, warnings, batching and dtypes of exact counts
    "etc_envs.experiments.metrics.x_evaluate__mutmut_4": _BAR,
    "etc_envs.experiments.metrics.x_evaluate__mutmut_37": _BAR,
    "etc_envs.experiments.metrics.x_evaluate__mutmut_41": _BAR,
    "etc_envs.experiments.metrics.x_evaluate__mutmut_17":
        "'and' -> 'or': with_links(hold=None) keeps the scenario's hold",
    "etc_envs.experiments.metrics.x_evaluate__mutmut_58": "errstate(all=None): warnings only",
    "etc_envs.experiments.metrics.x_evaluate__mutmut_57":
        "the cap's rate 0 -> 1: with c1 = 0 the rate does not enter g",
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_2": _BAR,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_5[4-9]": _BAR,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_6[0-5]": _BAR,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_1": "max_batch 2049: chunk sizes only",
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_42":
        "at least 2 policies a chunk: a larger batch, the same episodes",
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_50":
        "chunks start at every index: policies rerun, the last run of each is kept (same)",
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_9": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_10": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_12": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_16": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_17": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_20": _ALONE,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_2[3789]":
        "the grouping key's hold: every policy of a class has the class's hold",
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_78": _HOLD,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_80": _HOLD,
    "etc_envs.experiments.metrics.x_evaluate_many__mutmut_88":
        "a policy that runs alone on 2 repeated copies: rows of the first copy are the same",
    "etc_envs.experiments.metrics.x_inter_event_times__mutmut_[57]":
        "masks are bool (or 0/1), flatnonzero finds the same entries",
    "etc_envs.experiments.fronts.x_interpolate_rate__mutmut_1[2468]":
        "dtype float -> default: the fronts are float arrays",
    "etc_envs.experiments.fronts.x_interpolate_rate__mutmut_[24]3": "float('NAN') is NaN",
    "etc_envs.experiments.fronts.x_pareto_mask__mutmut_[3579]":
        "dtype float -> default: the fronts are float arrays",
    "etc_envs.experiments.metrics.x_rollout_stats__mutmut_1": _BAR,
    "etc_envs.experiments.metrics.x_rollout_stats__mutmut_38": _BAR,
    "etc_envs.experiments.metrics.x_rollout_stats__mutmut_[23][0358]":
        "float instead of int64 event counts: sums of 0/1 are exact in float64",
    # stats: dtypes of numeric input, NaN spellings, integers(high) == integers(0, high)
    "etc_envs.experiments.stats.x_iqm__mutmut_[35]":
        "dtype float -> default: a mean of ints or floats is the same float64",
    "etc_envs.experiments.stats.x_iqm__mutmut_12": "float('NAN') is NaN",
    "etc_envs.experiments.stats.x_stratified_iqm_ci__mutmut_[46]":
        "dtype float -> default: a mean of ints or floats is the same float64",
    "etc_envs.experiments.stats.x_stratified_iqm_ci__mutmut_9":
        "the error's text wrapped in XX: it still names the problem (the test matches it)",
    "etc_envs.experiments.stats.x_stratified_iqm_ci__mutmut_29":
        "integers(n) is integers(0, n): the same draws from the same stream",
    "etc_envs.experiments.stats.x_stratified_iqm_ci__mutmut_37":
        "integers(n) is integers(0, n): the same draws from the same stream",
    "etc_envs.experiments.stats.x_paired_resamples__mutmut_8":
        "integers(n) is integers(0, n): the same draws from the same stream",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_1[23]":
        "the constant-sample shortcut skipped: scipy's percentile bootstrap of a constant "
        "sample is (v, v) too (2,000 resamples later, with a DegenerateDataWarning)",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_14":
        "x == x[1] for x == x[0]: with two or more values both say 'all equal'",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_1[68]":
        "(x[1], x[0]) for (x[0], x[0]): the branch runs only when every value is x[0]",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_[23][636]":
        "scipy's vectorized=None/False/default: only how scipy calls np.mean (same draws)",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_31":
        "confidence_level dropped: scipy's default is 0.95, our CONFIDENCE",
    "etc_envs.experiments.stats.x_bootstrap_ci__mutmut_35":
        "method='PERCENTILE': scipy lower-cases the method",
    "etc_envs.experiments.stats.x_percentile_interval__mutmut_[35]":
        "dtype float -> default: its callers pass float arrays of bootstrap ratios",
    # pareto.py: tolerance edges, zero-area edges, branches that run only when NaN
    "etc_envs.experiments.pareto.xǁFrontǁrate_at__mutmut_1[59]": _EDGE,
    "etc_envs.experiments.pareto.xǁFrontǁerror_at__mutmut_1[15]": _EDGE,
    "etc_envs.experiments.pareto.x_hypervolume__mutmut_2[45]":
        "< -> <= at the box's upper edge: a point there spans zero area either way",
    "etc_envs.experiments.pareto.xǁFrontǁ__init____mutmut_23":
        "pareto_mask on empty arrays is the empty mask the else branch builds",
    "etc_envs.experiments.pareto.x__best__mutmut_2[03]":
        "> -> >= in 'below': the branch runs only when the family's reading is NaN, i.e. "
        "beyond its sweep by more than 1e-12, where the two comparisons agree",
    "etc_envs.experiments.pareto.x__best__mutmut_36":
        "bound >= best -> bound > best: differs only when a family's sweep bound equals the "
        "least reading exactly (then the family's value is strictly below its bound: both "
        "readings are defensible)",
    "etc_envs.experiments.pareto.xǁ_Pairedǁ__init____mutmut_1":
        "the default seed: every caller (compare_policy, j_table, seed_table) passes one",
    "etc_envs.experiments.pareto.x_compare_policy__mutmut_69":
        "continue -> break in the 'best' branch: 'best' is the loop's last item",
}


def _results() -> dict[str, str]:
    proc = subprocess.run(["mutmut", "results", "--all", "true"], cwd=ROOT,
                          capture_output=True, text=True, check=True)
    out = {}
    for line in proc.stdout.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep:
            out[name] = status
    return out


def _in_scope(name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in SCOPE)


def _unchecked() -> list[str]:
    """The scope's mutants without a result ([] before mutmut has generated any)."""
    if not (ROOT / "mutants").is_dir():
        return []
    return [k for k, v in _results().items() if v == "not checked" and _in_scope(k)]


def _module(name: str) -> str:
    return name.split(".x", 1)[0]


def report(results: dict[str, str], show: int) -> int:
    """Print the score per module; return the number of unexplained survivors."""
    scoped = {k: v for k, v in results.items() if _in_scope(k)}
    by_module: dict[str, Counter] = defaultdict(Counter)
    survivors = []
    for name, status in sorted(scoped.items()):
        if status != "killed" and any(fnmatch.fnmatchcase(name, p) for p in EQUIVALENT):
            status = "equivalent"
        by_module[_module(name)][status] += 1
        if status in ("survived", "no tests", "timeout", "suspicious"):
            survivors.append((name, status))
    total = Counter()
    print(f"{'module':34s} {'mutants':>7s} {'killed':>7s} {'survived':>8s} {'no test':>7s} "
          f"{'equiv':>5s} {'unrun':>5s} {'score':>6s}")
    for module, counts in sorted(by_module.items()):
        total.update(counts)
        print(_row(module, counts))
    print(_row("all", total))
    for name, status in survivors[:show]:
        print(f"  {status:9s} {name}")
    if len(survivors) > show:
        print(f"  ... {len(survivors) - show} more (--show N)")
    return len(survivors)


def _row(label: str, c: Counter) -> str:
    run = sum(c.values()) - c["not checked"]
    judged = run - c["equivalent"]
    score = f"{100 * c['killed'] / judged:5.1f}%" if judged else "   n/a"
    return (f"{label:34s} {sum(c.values()):7d} {c['killed']:7d} {c['survived']:8d} "
            f"{c['no tests']:7d} {c['equivalent']:5d} {c['not checked']:5d} {score:>6s}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("patterns", nargs="*", help="mutant name globs (default: the scope)")
    parser.add_argument("--report-only", action="store_true", help="do not run mutmut")
    parser.add_argument("--max-children", type=int, default=2, help="parallel mutants")
    parser.add_argument("--show", type=int, default=200, help="survivors to list")
    args = parser.parse_args(argv)
    if not args.report_only:
        # mutmut re-tests every mutant it is given by name or glob; to resume, give it only
        # the scope's mutants that have no result yet (all of them on a first run)
        names = args.patterns or _unchecked() or list(SCOPE)
        cmd = ["mutmut", "run", "--max-children", str(args.max_children), *names]
        print(f"$ mutmut run --max-children {args.max_children} ({len(names)} names)",
              flush=True)
        rc = subprocess.run(cmd, cwd=ROOT, check=False).returncode
        if rc not in (0, 1):
            print(f"mutmut run exited {rc}", file=sys.stderr)
            return rc
    report(_results(), args.show)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
