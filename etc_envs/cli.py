"""Command line interface: ``etc-envs COMMAND`` or ``python -m etc_envs COMMAND`` (below).

Subcommands (JSON keys are a public contract: ARCHITECTURE.md, "Public contracts"):

* ``info --scenario NAME [--topology FILE] [--horizon S] [--json]``: the stability analysis
  of a scenario (μ, ‖A‖, K, c_r, ε, τ, certificate, threshold, graph) and whether its ``dt``
  is within the forward-Euler stability limit of ``L + αM`` (``dt_stable``, ``dt_max``,
  ``euler_radius``; the plain text says so in words when it is not).
* ``evaluate --scenario NAME --policy SPEC --episodes N --seed S [--loss P] [--delay K]
  [--delay-mode fixed|random] [--hold zero|first_order] [--json]``: the metrics of
  :func:`etc_envs.experiments.metrics.evaluate` (links: :mod:`etc_envs.sim.links`;
  ``simulate`` takes the same link flags).
* ``simulate --scenario NAME [--policy SPEC] [--seed S] [--plot FILE.png]
  [--animation FILE.gif] [--json]``: one episode, optionally plotted and animated.
* ``plot paper --out DIR [--seed S] [--horizon-scale X] [--json]``: the paper's figures
  (:func:`etc_envs.experiments.figures.paper_figures`), printing the files written.
* ``plot episode --scenario NAME [--policy SPEC] [--seed S] --out FILE.gif [--fps N]
  [--max-frames N]``: an animation of one episode
  (:func:`etc_envs.experiments.figures.save_episode_animation`).
* ``robustness --out DIR [--scenario NAME ...] [--episodes N] [--seed S] [--horizon S]``:
  the paper trigger, periodic and the pretrained policy over packet loss × delay
  (:mod:`etc_envs.experiments.robustness`).
* ``benchmark --out DIR [--scenario NAME ...] [--policy [LABEL=]SPEC ...] [--episodes N]
  [--limit auto|on|off] [--limit-episodes N] [--limit-horizon S] [--limit-lookahead S]
  [--limit-futures K]
  [--tune-episodes N] [--family NAME ...] [--scenario-arg KEY=VALUE ...] [--quick]
  [--ray [--address ADDR] [--num-cpus N]]``: every trigger family tuned on training seeds,
  the policies compared with them on ``comm_error`` held out
  (:mod:`etc_envs.experiments.benchmark`); ``--ray`` spreads the work over Ray tasks, with
  the same ``pareto.csv`` (:mod:`etc_envs.experiments.benchmark_tasks`).
  By default every family whose scenario has a shipped tuned table
  (:mod:`etc_envs.experiments.tuned`) takes its search from there; ``--retune`` searches
  now, ``--tables DIR`` reads tables from DIR first.
* ``tune [--scenario NAME ...] [--scenario-arg KEY=VALUE ...] [--horizon S] [--family NAME ...]
  [--tune-episodes N] [--out DIR]``: every family tuned now, written as one tuned table per
  scenario (default: the package's own folder, ``etc_envs/data/tuned``).
* ``train [FLAGS]`` and ``sweep [FLAGS]``: the main job and a Ray Tune sweep, exactly
  ``python train.py`` and ``python sweep.py`` of a checkout (:mod:`etc_envs.main_job`,
  :mod:`etc_envs.sweep`; their flags are :class:`etc_envs.training.Config`'s, ``etc-envs
  train --help`` lists them), so a wheel install reaches them too.

Every user error (bad scenario, policy spec, topology file, number, path, flag) prints one
line ``etc-envs: error: <message>`` on stderr and exits with status 2. Every input is checked
before any work starts: the scenario, its horizon (one limit for every command,
:meth:`etc_envs.scenarios.Scenario.with_horizon`), the policy and the output paths
(``--out``, ``--plot``, ``--animation``). Messages longer than :data:`MAX_MESSAGE` characters
are shortened (the input they echo is cut in the middle).

**User error or internal error.** The rule: a user error is a
:class:`etc_envs.checks.UsageError` (raised by every validation of ``etc_envs`` and
``etc_envs.baselines``; :class:`CLIError`, argparse and the checks here, is one) or an
``OSError`` (a file that cannot be read or written). Any other exception, among them a
``ValueError`` raised inside numpy, scipy or another library, or by a builtin our code called
without checking its input first, is an internal error: one line ``etc-envs: internal error:
<type>: <message> ...`` and exit status 1 (``ETC_ENVS_TRACEBACK=1`` prints the traceback
too). Ctrl-C prints ``etc-envs: interrupted`` and exits with status 130.

Commands that load a policy (``evaluate``, ``simulate``, ``plot episode``, ``benchmark``,
``robustness``) take ``--trust-policy-file``: it is passed on as
``parse_policy(spec, trust=True)``, for model files from a source you trust.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import unicodedata
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from etc_envs.baselines.lookahead import MAX_FUTURES
from etc_envs.baselines.spec import POLICY_SPEC_HELP
from etc_envs.checks import UsageError, json_text, jsonable, machine_memory
from etc_envs.experiments.cluster import RAY_HINT, check_reachable, parse_address, start_ray
from etc_envs.experiments.tuned import SHIPPED_DIR, TunerSettings, table_dirs
from etc_envs.runs import interruptible, make_staging_dir
from etc_envs.scenarios import COMMUNICATION_SCENARIOS, SCENARIO_NAMES, Scenario, make_scenario
from etc_envs.sim.channel import Contention
from etc_envs.sim.links import DelayMode, Hold
from etc_envs.topology import Topology

# Imported where they are used, not above: the experiments' numbers (limit, metrics, cost,
# tuning, robustness: scipy.stats, a third of a second) load when the parser is built or the
# command runs, so `etc-envs train` and `sweep` reach their entry points, which load them
# themselves, before that (tests/contracts/test_hostile_training.py times Ctrl-C there); the
# plots and figures (matplotlib, half a second), the benchmark (its Ray task layer, pareto and
# tqdm), the train and sweep entry points (tyro, stable-baselines3) load only for the commands
# that need them; parse_policy and metrics.evaluate are looked up at each call (tests replace
# them on their modules).

__all__ = ["main", "build_parser", "CLIError", "info_dict"]

PROG = "etc-envs"
EXIT_USAGE = 2
EXIT_INTERNAL = 1
EXIT_INTERRUPTED = 130
#: Longest error message printed; longer ones are cut in the middle.
MAX_MESSAGE = 400
#: Longest echo of one input value inside a message.
_MAX_ECHO = 60
#: The flag of a scenario builder's arguments (``n=1000`` for ``large-dag``), not of
#: ``SimParams``; ``--param`` is its old name, still accepted.
_SCENARIO_ARG = ("--scenario-arg", "--param")


class CLIError(UsageError):
    """A user error found by the command line's own checks: one line on stderr, exit 2."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (``etc-envs: error: ...``), exit status 2."""

    def error(self, message: str) -> NoReturn:  # noqa: D102
        raise CLIError(" ".join(str(message).split()))


def _quoted(text: str) -> str:
    """``repr(text)`` for a message, cut to about :data:`_MAX_ECHO` characters."""
    text = str(text)
    if len(text) <= _MAX_ECHO:
        return repr(text)
    return f"{text[:_MAX_ECHO - 20]!r}...({len(text):,} characters)"


def _printable(text: str) -> str:
    r"""``text`` with control and format characters written as escapes (``\x1b``, ``\u202e``).

    A user's string (a topology's name, a file's path) printed raw could move the cursor,
    retitle the terminal or reverse the text after it (ESC, OSC, bidi overrides).
    """
    return "".join(c.encode("unicode_escape").decode("ascii")
                   if unicodedata.category(c)[0] == "C" and c not in "\n\t" else c
                   for c in text)


def _shorten(message: str, limit: int = MAX_MESSAGE) -> str:
    """One line, at most about ``limit`` characters: the start and end around what is cut.

    Control characters come out as escapes (:func:`_printable`).
    """
    message = _printable(" ".join(message.split()))
    if len(message) <= limit:
        return message
    cut = len(message) - (limit - 60)
    return f"{message[:limit - 120]} ...[{cut:,} characters left out]... {message[-60:]}"


# ------------------------------------------------------------------ argument types
def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {_quoted(text)}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {_quoted(text)}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {_quoted(text)}")
    return value


def _nonnegative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {_quoted(text)}")
    return value


def _int_at_least(minimum: int, noun: str = "an integer",
                  bound: str | None = None) -> Callable[[str], int]:
    """An argparse type: an integer ``>= minimum``, with messages naming ``noun``."""
    bound = bound or f"{noun} >= {minimum}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {noun}, got {_quoted(text)}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {bound}, got {_quoted(text)}")
        return value

    return parse


#: ``evaluate --episodes`` from which the command says, before starting, that it takes long.
LONG_EVALUATION = 100_000

_positive_int = _int_at_least(1)


def _futures(text: str) -> int:
    value = _int_at_least(0, "a whole number of futures")(text)
    if value > MAX_FUTURES:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_FUTURES} futures (each costs "
                                         f"one clairvoyant limit), got {_quoted(text)}")
    return value
_nonnegative_int = _int_at_least(0)
_seed = _int_at_least(0, "an integer seed", "a non-negative seed")


def _param(text: str) -> tuple[str, int | float]:
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {_quoted(text)}")
    try:
        value: int | float = int(raw)
    except ValueError:
        try:
            value = _finite_float(raw)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"value of {_quoted(key)} must be a number, got {_quoted(raw)}") from None
    return key, value


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m etc_envs`` (errors raise :class:`CLIError`)."""
    from etc_envs.experiments.limit import LIMIT_FUTURES, LIMIT_HORIZON  # see the imports' note

    parser = _Parser(prog=PROG, description="Event-triggered leader-follower environments.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def scenario_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenario", required=True, metavar="NAME",
                       help=f"one of {', '.join(SCENARIO_NAMES)}")
        p.add_argument("--topology", metavar="FILE",
                       help="topology JSON replacing the scenario's graph, alpha, leader links")
        p.add_argument("--horizon", type=_finite_float, metavar="S",
                       help="episode length in seconds (at least the scenario's dt)")
        p.add_argument(*_SCENARIO_ARG, type=_param, action="append", default=[],
                       dest="param", metavar="KEY=VALUE",
                       help="an argument of the scenario's builder, repeatable (random-dag: n, "
                            "topology_seed, alpha, max_speed, edge_prob, leader_prob); "
                            "--param is its old name")
        p.add_argument("--json", action="store_true", help="print one JSON object")

    def budget_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--max-cpu-hours", type=_positive_float, default=None, metavar="H",
                       help="refuse, before any work, a run whose estimated CPU time "
                            "(printed on stderr when over a minute) exceeds H hours "
                            "(default: no budget)")

    def trust_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--trust-policy-file", action="store_true",
                       help="trust the policy model files given (passed on to parse_policy "
                            "as trust=True); only for files from a source you trust")

    def run_args(p: argparse.ArgumentParser, default_seed: int = 0) -> None:
        p.add_argument("--policy", default="etc", metavar="SPEC",
                       help=f"trigger policy: {POLICY_SPEC_HELP} (default: etc)")
        trust_arg(p)
        p.add_argument("--base", default=None, metavar="SPEC",
                       help="the base rule of a learned threshold policy (predictive:D or "
                            "mixed:S,C; default: the rule its zip holds for the scenario)")
        p.add_argument("--seed", type=_seed, default=default_seed, metavar="S",
                       help="seed of the simulator (default: 0)")
        p.add_argument("--price", type=_nonnegative_float, default=0.01, metavar="LAMBDA",
                       help="price per broadcast in the reported return (default: 0.01)")
        p.add_argument("--safety-threshold", type=_positive_float, default=None, metavar="X",
                       help="force a broadcast when the sampling error reaches X")
        p.add_argument("--progress", action="store_true", help="show a progress bar")
        p.add_argument("--loss", type=_finite_float, default=None, metavar="P",
                       help="packet loss probability per message, in [0, 1) (default: 0)")
        p.add_argument("--delay", type=_nonnegative_int, default=None, metavar="K",
                       help="message delay in steps (random mode: the largest) (default: 0)")
        p.add_argument("--delay-mode", choices=DelayMode.values(), default=None,
                       help="fixed delay, or uniform in 0..K per message (default: fixed)")
        p.add_argument("--hold", choices=[h.value for h in Hold], default=None,
                       help="receivers hold the last value (zero, the paper) or extrapolate "
                            "with the sent velocity (first_order, an extension)")
        p.add_argument("--capacity", type=_positive_int, default=None, metavar="C",
                       help="a shared channel carrying at most C broadcasts per step over the "
                            "team (an extension; default: none, every broadcast goes out)")
        p.add_argument("--contention", choices=Contention.values(), default=None,
                       help="what the shared channel does with more than C broadcasts in a "
                            "step: collide (slotted ALOHA: all of them lost) or queue (C get "
                            "through, oldest first); needs --capacity (default: collide)")

    p_info = sub.add_parser("info", help="stability analysis of a scenario")
    scenario_args(p_info)

    p_eval = sub.add_parser("evaluate", help="evaluate a trigger policy over seeded episodes")
    scenario_args(p_eval)
    run_args(p_eval)
    p_eval.add_argument("--episodes", type=_positive_int, default=10, metavar="N",
                        help="number of episodes (default: 10)")
    budget_arg(p_eval)

    p_sim = sub.add_parser("simulate", help="simulate one episode, optionally plot it")
    scenario_args(p_sim)
    run_args(p_sim)
    p_sim.add_argument("--plot", metavar="FILE.png", help="write a figure of the episode")
    p_sim.add_argument("--animation", metavar="FILE.gif",
                       help="write an animation of the episode (.gif; .mp4 with "
                            "imageio-ffmpeg)")

    p_plot = sub.add_parser("plot", help="write figures (paper figures, episode animations)")
    plot_sub = p_plot.add_subparsers(dest="plot_command", metavar="FIGURE",
                                     parser_class=_Parser)
    plot_sub.required = True
    p_paper = plot_sub.add_parser("paper", help="the paper's figures as PNGs")
    p_paper.add_argument("--out", required=True, metavar="DIR",
                         help="folder for the PNGs (created if missing)")
    p_paper.add_argument("--seed", type=_seed, default=0, metavar="S",
                         help="seed of the simulators (default: 0)")
    p_paper.add_argument("--horizon-scale", type=_positive_float, default=1.0, metavar="X",
                         help="multiply every scenario's horizon by X (default: 1)")
    p_paper.add_argument("--json", action="store_true", help="print one JSON object")

    p_episode = plot_sub.add_parser("episode", help="an animation of one episode")
    scenario_args(p_episode)
    p_episode.add_argument("--policy", default="etc", metavar="SPEC",
                           help=f"trigger policy: {POLICY_SPEC_HELP} (default: etc)")
    p_episode.add_argument("--seed", type=_seed, default=0, metavar="S",
                           help="seed of the simulator (default: 0)")
    p_episode.add_argument("--out", required=True, metavar="FILE.gif",
                           help="animation file (.gif; .mp4 with imageio-ffmpeg)")
    p_episode.add_argument("--fps", type=_positive_int, default=20, metavar="N",
                           help="frames per second (default: 20)")
    p_episode.add_argument("--max-frames", type=_positive_int, default=200, metavar="N",
                           help="largest number of frames (default: 200)")
    trust_arg(p_episode)
    p_bench = sub.add_parser(
        "benchmark", help="tune every trigger family and compare policies on comm_error")
    p_bench.add_argument("--out", required=True, metavar="DIR",
                         help="folder for report.md, pareto.csv, pareto.png, points.json")
    p_bench.add_argument("--scenario", action="append", default=None, metavar="NAME",
                         help="scenario, repeatable (default: paper-sim-all, "
                              "paper-sim-partial and the four communication scenarios)")
    p_bench.add_argument("--policy", action="append", default=[], metavar="[LABEL=]SPEC",
                         help="a policy to compare (repeatable), e.g. shipped=pretrained "
                              "(a model shipped with the package) or mine=model.zip")
    p_bench.add_argument("--episodes", type=_positive_int, default=32, metavar="N",
                         help="held-out episodes, paired across every policy (default: 32)")
    p_bench.add_argument("--tune-episodes", type=_positive_int, default=8, metavar="N",
                         help="episodes per grid point on the tuning seeds (default: 8)")
    p_bench.add_argument("--family", action="append", default=None, metavar="NAME",
                         help="trigger family to tune, repeatable (default: all of etc, "
                              "periodic, mixed, dynamic, predictive, relative, random; opt-in: "
                              "filtered)")
    p_bench.add_argument("--horizon", type=_positive_float, default=None, metavar="S",
                         help="episode length in seconds (default: each scenario's)")
    p_bench.add_argument("--quick", action="store_true",
                         help="short grids and two refinement rounds (smoke tests)")
    p_bench.add_argument("--limit", choices=("auto", "on", "off"), default="auto",
                         help="run the limit, lookahead:H:BEST (auto: on teams of at most 21 "
                              "agents)")
    p_bench.add_argument("--limit-episodes", type=_positive_int, default=4, metavar="N",
                         help="held-out episodes the limit runs on (default: 4)")
    p_bench.add_argument("--limit-horizon", type=_positive_float, default=None, metavar="S",
                         help=f"their length in seconds (default: {LIMIT_HORIZON:g}, or the "
                              "episode where shorter)")
    p_bench.add_argument("--limit-lookahead", type=_positive_float, default=0.1, metavar="S",
                         help="the limit's lookahead H in seconds (default: 0.1)")
    p_bench.add_argument("--limit-futures", type=_futures, default=LIMIT_FUTURES,
                         metavar="K",
                         help=f"sampled futures of the causal limit (default: {LIMIT_FUTURES}; "
                              "0: the clairvoyant limit only)")
    p_bench.add_argument(*_SCENARIO_ARG, type=_param, action="append", default=[],
                         dest="param", metavar="KEY=VALUE",
                         help="an argument of every --scenario's builder, repeatable "
                              "(random-dag and large-dag: n, topology_seed, alpha, max_speed, "
                              "edge_prob, leader_prob); --param is its old name")
    p_bench.add_argument("--ray", action="store_true",
                         help="spread scenario x family tuning, the limit and the policies "
                              "over Ray tasks (the ray extra); pareto.csv is the serial run's")
    p_bench.add_argument("--address", default=None, metavar="ADDR",
                         help="with --ray: a running Ray cluster, auto, HOST:PORT or "
                              "ray://HOST:PORT (default: a local instance of this machine's "
                              "CPUs)")
    budget_arg(p_bench)
    p_bench.add_argument("--num-cpus", type=_positive_int, default=None, metavar="N",
                         help="with --ray and no --address: CPUs of the local Ray instance "
                              "(default: this machine's)")
    p_bench.add_argument("--retune", action="store_true",
                         help="tune every family now, even where a shipped tuned table fits "
                              "(the tables of etc_envs/data/tuned are reused by default)")
    p_bench.add_argument("--tables", action="append", default=[], metavar="DIR",
                         help="a folder of tuned tables (etc-envs tune --out DIR) to reuse "
                              "before the shipped ones, repeatable")
    p_bench.add_argument("--progress", action="store_true",
                         help="show progress (a bar per scenario)")
    p_bench.add_argument("--json", action="store_true",
                         help="print one JSON object (the report path and the summary)")
    trust_arg(p_bench)
    p_tune = sub.add_parser(
        "tune", help="tune every trigger family and write the tuned tables others reuse")
    p_tune.add_argument("--scenario", action="append", default=None, metavar="NAME",
                        help="scenario, repeatable (default: every registered scenario)")
    p_tune.add_argument(*_SCENARIO_ARG, type=_param, action="append", default=[],
                        dest="param", metavar="KEY=VALUE",
                        help="an argument of every --scenario's builder (--param: its old name)")
    p_tune.add_argument("--horizon", type=_positive_float, default=None, metavar="S",
                        help="episode length in seconds (default: each scenario's)")
    p_tune.add_argument("--family", action="append", default=None, metavar="NAME",
                        help="trigger family to tune, repeatable (default: every family)")
    p_tune.add_argument("--tune-episodes", type=_positive_int, default=8, metavar="N",
                        help="episodes per grid point on the tuning seeds (default: 8)")
    p_tune.add_argument("--out", default=None, metavar="DIR",
                        help="folder of the tables (default: the package's own, "
                             "etc_envs/data/tuned)")
    p_tune.add_argument("--progress", action="store_true", help="show progress")
    p_tune.add_argument("--json", action="store_true", help="print one JSON object")
    # the main job and the sweep parse their own flags (tyro, one Config): main() hands them
    # everything after the command; these entries are for --help
    sub.add_parser("train", add_help=False,
                   help="the main job: train learned triggers, compare them with the tuned "
                        "rules (= python train.py; etc-envs train --help)")
    sub.add_parser("sweep", add_help=False,
                   help="a Ray Tune sweep of λ × seeds × scenarios (= python sweep.py; "
                        "etc-envs sweep --help)")
    p_rob = sub.add_parser("robustness", help="triggers under packet loss and delay")
    p_rob.add_argument("--out", required=True, metavar="DIR", help="folder for the report")
    p_rob.add_argument("--scenario", action="append", default=None, metavar="NAME",
                       help="scenario, repeatable (default: the three paper scenarios)")
    p_rob.add_argument("--episodes", type=_positive_int, default=4, metavar="N",
                       help="episodes per cell (default: 4)")
    p_rob.add_argument("--seed", type=_seed, default=0, metavar="S", help="seed (default: 0)")
    p_rob.add_argument("--horizon", type=_positive_float, default=None, metavar="S",
                       help="episode length in seconds (default: each scenario's)")
    p_rob.add_argument("--base", default=None, metavar="SPEC",
                       help="base rule of the learned threshold policy on every scenario (e.g. "
                            "predictive:0.002; default: the zip's rule for each scenario, and "
                            "its cells are left out where it holds none)")
    p_rob.add_argument("--progress", action="store_true", help="show a progress bar")
    p_rob.add_argument("--json", action="store_true", help="print one JSON object")
    trust_arg(p_rob)
    return parser


# ------------------------------------------------------------------ helpers
def _scenario(args: argparse.Namespace) -> Scenario:
    params = _params(args.param)
    if args.scenario not in SCENARIO_NAMES:  # before reading any topology file
        raise CLIError(f"unknown scenario {_quoted(args.scenario)}; choose one of "
                       f"{', '.join(SCENARIO_NAMES)}")
    topology = Topology.load(args.topology) if args.topology is not None else None
    return make_scenario(args.scenario, topology=topology, horizon=args.horizon, **params)


def _check_names(names: Sequence[str]) -> None:
    for name in names:
        if name not in SCENARIO_NAMES:
            raise CLIError(f"unknown scenario {_quoted(name)}; choose one of "
                           f"{', '.join(SCENARIO_NAMES)}")


def _with_links(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    """The scenario with the link flags of ``evaluate`` / ``simulate`` applied."""
    steps = int(round(scenario.horizon / scenario.dt))
    if args.delay is not None and args.delay > steps:
        # no message would ever arrive, and the delay buffer would be sized by it
        raise CLIError(f"argument --delay: {args.delay} steps is longer than the episode "
                       f"({steps} steps of {scenario.dt:g} s)")
    if args.contention is not None and args.capacity is None \
            and scenario.params.links.capacity is None:
        raise CLIError("argument --contention: needs --capacity (a channel to contend for)")
    return scenario.with_links(loss=args.loss, delay=args.delay, delay_mode=args.delay_mode,
                               hold=args.hold, capacity=args.capacity,
                               contention=args.contention)


def info_dict(scenario: Scenario) -> dict[str, Any]:
    """The ``info --json`` object of a scenario (contract keys plus scenario data).

    ``dt_stable`` says whether forward Euler at the scenario's ``dt`` keeps the
    always-broadcasting loop ``x+ = (I - dt H) x`` stable, ``dt_max`` is the largest stable
    step and ``euler_radius`` the spectral radius of ``I - dt H``
    (:func:`etc_envs.analysis.euler_stability`). When ``dt_stable`` is false the certificate
    is about the continuous-time loop, not about what is simulated.
    """
    out: dict[str, Any] = {"scenario": scenario.name, "description": scenario.description}
    out.update(scenario.analysis().to_dict())
    thr = scenario.threshold
    topo = scenario.topology
    euler = scenario.euler_stability()
    out.update({
        "dt": scenario.dt,
        "dt_stable": euler.stable,
        "dt_max": euler.dt_max,
        "euler_radius": euler.radius,
        "horizon": scenario.horizon,
        "units": scenario.units,
        "threshold": {"c0": thr.c0, "c1": thr.c1, "rate": thr.rate},
        "topology": topo.name,
        "leader_links": topo.leader_links,
        "edges": len(topo.edges),
    })
    return jsonable(out)


def _dt_warning(data: dict[str, Any]) -> str | None:
    """The plain-text warning of ``info`` when ``dt`` is beyond the forward-Euler limit."""
    if data["dt_stable"]:
        return None
    return (f"warning: dt = {data['dt']:g} s is beyond the forward-Euler stability limit "
            f"dt_max = {data['dt_max']:.6g} s of L + alpha*M (spectral radius of I - dt*H: "
            f"{data['euler_radius']:.6g} >= 1): the simulated loop diverges even when every "
            "robot broadcasts at every step, so the certificate above is about the "
            "continuous-time loop, not about what is simulated")


def _info_value(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_info_value(v)}" for k, v in value.items() if k != "weights")
    if isinstance(value, list):
        return "[" + ", ".join(_info_value(v) for v in value) + "]"
    return str(value)


def _print_table(title: str, rows: dict[str, Any]) -> None:
    """Print ``rows`` as a two-column table (``rich`` when installed, else plain text)."""
    title = _printable(title)
    cells = {_printable(key): _printable(_info_value(value)) for key, value in rows.items()}
    try:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table
    except ImportError:
        width = max(len(k) for k in cells)
        print(title)
        print("-" * len(title))
        for key, value in cells.items():
            print(f"{key:<{width}}  {value}")
        return
    table = Table(title=escape(title), show_header=False)   # user strings are not markup
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in cells.items():
        table.add_row(escape(key), escape(value))
    Console().print(table)


def _policy(spec: str, trust: bool = False) -> Any:
    from etc_envs.baselines.spec import parse_policy  # at each call: tests replace it

    # trust= only when asked: works with parse_policy before and after it has the keyword
    return parse_policy(spec, trust=True) if trust else parse_policy(spec)


def _bound(policy: Any, scenario: Any, args: argparse.Namespace) -> tuple[Any, Any]:
    """The policy with its base rule bound and the scenario on the policy's hold.

    A learned threshold policy takes ``--base``, else its zip's rule for the scenario; any
    other policy and the scenario come back as they are.
    """
    base = getattr(args, "base", None)
    if base is not None and not getattr(policy, "continuous", False):
        raise UsageError("--base applies to a learned threshold policy (a PATH.zip trained "
                         "with --action threshold)")
    if getattr(policy, "for_scenario", None) is None:   # an analytic rule runs where it is put
        return policy, scenario
    from etc_envs.experiments.metrics import bind

    return bind(policy, scenario, base=base)


def _check_figure(path: str) -> None:
    from etc_envs.experiments.plots import check_figure_path

    check_figure_path(path)


def _check_animation(path: str) -> None:
    from etc_envs.experiments.figures import check_animation_path

    check_animation_path(path)


def _check_dir(path: str, what: str) -> Path:
    from etc_envs.experiments.plots import check_output_dir

    return check_output_dir(path, what)


@contextlib.contextmanager
def _staged(out: Path, what: str) -> Iterator[Path]:
    """A temporary folder whose files become ``out``'s only when the block succeeds.

    The files are written beside ``out`` (same file system) and moved in at the end, after
    every target is checked to be replaceable; on an error or Ctrl-C the temporary folder is
    removed and ``out`` is as it was (not created, if it did not exist).
    """
    import shutil

    out = Path(out)
    anchor = out.parent
    while not anchor.exists():
        anchor = anchor.parent
    tmp = make_staging_dir(anchor, out.name or "out")   # a killed run's stale ones go first
    try:
        yield tmp
        files = sorted(p for p in tmp.rglob("*") if p.is_file())
        for path in files:
            target = out / path.relative_to(tmp)
            if target.is_dir() or (target.exists() and not os.access(target, os.W_OK)):
                raise CLIError(f"cannot write {what} to {out}: {target} exists and cannot be "
                               "replaced (nothing was written)")
        out.mkdir(parents=True, exist_ok=True)
        for path in files:
            target = out / path.relative_to(tmp)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _moved(path: Path, tmp: Path, out: Path) -> Path:
    """Where a file written under the staging folder ``tmp`` ends up under ``out``."""
    try:
        return Path(out) / Path(path).relative_to(tmp)
    except ValueError:
        return Path(path)


# ------------------------------------------------------------------ commands
def _cmd_info(args: argparse.Namespace) -> int:
    data = info_dict(_scenario(args))
    if args.json:
        print(json_text(data))
    else:
        _print_table(f"scenario {data['scenario']}", data)
        warning = _dt_warning(data)
        if warning:
            print(warning)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    # the benchmark module only for the commands that run it; evaluate looked up at each call
    from etc_envs.experiments.benchmark import ESTIMATE_NOTICE_S
    from etc_envs.experiments.cost import check_budget, describe, evaluate_cpu_s
    from etc_envs.experiments.metrics import evaluate

    scenario = _with_links(_scenario(args), args)
    policy, scenario = _bound(_policy(args.policy, args.trust_policy_file), scenario, args)
    cost = evaluate_cpu_s(scenario, args.episodes)
    check_budget(cost, args.max_cpu_hours, "this evaluation")
    if (cost > ESTIMATE_NOTICE_S or args.episodes >= LONG_EVALUATION) and _fits(
            scenario, args.episodes):
        # the set-up alone (about 0.5 ms per episode, its generators) comes before any step
        print(f"etc-envs: evaluating {args.episodes:,} episodes of {scenario.params.num_steps:,} "
              f"steps: about {describe(cost)} for an analytic rule by this machine's measured "
              f"rates (a learned policy takes longer)"
              f"{'' if args.progress else '; --progress shows a bar'}", file=sys.stderr, flush=True)
    result = evaluate(scenario, policy, episodes=args.episodes, seed=args.seed,
                      price=args.price, safety_threshold=args.safety_threshold,
                      progress=args.progress)
    if args.json:   # an EvalResult: a mapping of its JSON
        print(json_text(result))
    else:
        _print_table(f"evaluate {result['policy']} on {scenario.name}", jsonable(result))
    return 0


def _fits(scenario: Scenario, episodes: int) -> bool:
    """Whether ``episodes`` of ``scenario`` fit in this machine's memory (else evaluate says)."""
    from etc_envs.experiments.metrics import rollout_bytes

    have = machine_memory()
    return have is None or rollout_bytes(scenario, episodes) <= have


def _cmd_simulate(args: argparse.Namespace) -> int:
    from etc_envs.experiments.metrics import EvalResult, rollout

    if args.plot:
        _check_figure(args.plot)
    if args.animation:
        _check_animation(args.animation)
    scenario = _with_links(_scenario(args), args)
    policy, scenario = _bound(_policy(args.policy, args.trust_policy_file), scenario, args)
    sim = scenario.make_simulator(num_envs=1, seed=args.seed,
                                  safety_threshold=args.safety_threshold)
    recorder = None
    if args.animation:   # the frames of the episode reported, not of a second run
        from etc_envs.experiments.figures import FrameRecorder

        recorder = FrameRecorder(sim.num_steps)
    ro = rollout(sim, policy, price=args.price, record_positions=bool(args.plot),
                 progress=args.progress, on_step=recorder)
    result = EvalResult.from_rollout(scenario, ro, seed=args.seed,
                                     policy=getattr(policy, "spec", args.policy)).to_json()
    if args.plot:
        from etc_envs.experiments.plots import save_figure, simulation_figure

        save_figure(simulation_figure(scenario, ro, result["policy"]), args.plot)
        result["plot"] = str(args.plot)
    if recorder is not None:
        recorder.save(args.animation)
        result["animation"] = str(args.animation)
    if args.json:
        print(json_text(result))
    else:
        _print_table(f"simulate {result['policy']} on {scenario.name}", jsonable(result))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from etc_envs.experiments import figures

    if args.plot_command == "paper":
        _check_dir(args.out, "the paper's figures")
        with _staged(Path(args.out), "the paper's figures") as tmp:
            written = figures.paper_figures(tmp, seed=args.seed,
                                            horizon_scale=args.horizon_scale)
        files = [str(_moved(p, tmp, Path(args.out))) for p in written]
        if args.json:
            print(json_text({"files": files}))
        else:
            print("\n".join(files))
        return 0
    _check_animation(args.out)
    scenario = _scenario(args)
    policy = _policy(args.policy, args.trust_policy_file)
    path = figures.save_episode_animation(scenario, policy, args.out, seed=args.seed,
                                          fps=args.fps, max_frames=args.max_frames)
    if args.json:
        print(json_text({"scenario": scenario.name, "animation": str(path)}))
    else:
        print(path)
    return 0


def _cmd_robustness(args: argparse.Namespace) -> int:
    from etc_envs.experiments.robustness import (
        default_policies,
        missing_bases,
        robustness_rows,
        write_robustness,
    )

    _check_dir(args.out, "the robustness report")
    names = args.scenario or ["paper-sim-all", "paper-sim-partial", "paper-experiment"]
    _check_names(names)
    for name in names:  # the horizon limit, before any simulation
        make_scenario(name, horizon=args.horizon)
    policies = default_policies()
    skipped = missing_bases(names, policies, base=args.base,
                            trust_policy_file=args.trust_policy_file)
    for name, label in skipped:
        print(f"etc-envs: note: {label} holds no base rule for {name}; its cells are left out "
              "(give one with --base SPEC)", file=sys.stderr)
    rows = robustness_rows(names, policies, episodes=args.episodes, seed=args.seed,
                           horizon=args.horizon, progress=args.progress,
                           trust_policy_file=args.trust_policy_file, base=args.base,
                           skip=skipped)
    with _staged(Path(args.out), "the robustness report") as tmp:
        path = _moved(write_robustness(rows, tmp, skipped), tmp, Path(args.out))
    if args.json:
        print(json_text({"report": str(path), "rows": rows,
                      "skipped": [{"scenario": s, "policy": p} for s, p in skipped]}))
    else:
        print(path.read_text())
    return 0


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from etc_envs.experiments.benchmark import run_benchmark  # see the note on the imports
    from etc_envs.experiments.limit import LIMIT_HORIZON

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"argument --out: {out} exists and is not a folder")
    _check_dir(args.out, "the benchmark")
    _check_ray_flags(args)
    params = _params(args.param)
    names = args.scenario or ["paper-sim-all", "paper-sim-partial", *COMMUNICATION_SCENARIOS]
    _check_names(names)
    families = _families(args.family)
    for folder in args.tables:
        if not Path(folder).is_dir():
            raise CLIError(f"argument --tables: {_quoted(folder)} is not a folder")
    policies = {}
    for item in args.policy:
        label, eq, spec = item.partition("=")
        if not eq or label.startswith(("etc:", "mixed:")) or "," in label or ":" in label:
            label, spec = item, item
        if not label.strip() or not spec.strip():
            raise CLIError(f"argument --policy: expected [LABEL=]SPEC with a non-empty label and "
                           f"spec, got {_quoted(item)}")
        if label in policies:
            raise CLIError(f"argument --policy: label {_quoted(label)} given twice")
        policies[label] = _policy(spec, args.trust_policy_file)  # validated before any work
    scenarios = [make_scenario(name, horizon=args.horizon, **params) for name in names]
    longest = max(sc.horizon for sc in scenarios)
    if args.limit_horizon is not None and args.limit_horizon > longest:
        raise CLIError(f"argument --limit-horizon: {args.limit_horizon:g} s is longer than "
                       f"the episodes it cuts ({longest:g} s at most)")
    limit_horizon = LIMIT_HORIZON if args.limit_horizon is None else args.limit_horizon
    cut = min(limit_horizon, min(sc.horizon for sc in scenarios))
    if args.limit != "off" and args.limit_lookahead > cut:
        raise CLIError(f"argument --limit-lookahead: {args.limit_lookahead:g} s is longer than "
                       f"the limit's episodes ({cut:g} s)")
    with _ray_session(args), _staged(out, "the benchmark") as tmp:
        points, report = run_benchmark(scenarios, tmp, policies=policies, families=families,
                                       tune_episodes=args.tune_episodes,
                                       eval_episodes=args.episodes, quick=args.quick,
                                       limit={"auto": None, "on": True,
                                              "off": False}[args.limit],
                                       limit_episodes=args.limit_episodes,
                                       limit_horizon=limit_horizon,
                                       limit_lookahead=args.limit_lookahead,
                                       limit_futures=args.limit_futures,
                                       progress=args.progress, ray=args.ray,
                                       tables=None if args.retune else table_dirs(args.tables),
                                       max_cpu_hours=args.max_cpu_hours)
    report = _moved(report, tmp, out)
    if args.json:
        summary = json.loads((out / "comparison.json").read_text())
        print(json_text({"report": str(report), "summary": summary}))
    else:
        print(report)
    return 0


def _params(pairs: Sequence[tuple[str, int | float]]) -> dict[str, int | float]:
    """``--scenario-arg KEY=VALUE`` pairs as a dict (a key given twice is an error)."""
    params: dict[str, int | float] = {}
    for key, value in pairs:
        if key in params:
            raise CLIError(f"argument --scenario-arg: {_quoted(key)} given twice")
        params[key] = value
    return params


def _families(names: Sequence[str] | None) -> list[str]:
    """``--family`` values (default: every family), each checked."""
    from etc_envs.experiments.tuning import ENGINEERED_FAMILIES, FAMILIES

    known = FAMILIES + ENGINEERED_FAMILIES
    for fam in names or ():
        if fam not in known:
            raise CLIError(f"unknown family {_quoted(fam)}; choose from {', '.join(known)}")
    return list(names or FAMILIES)


def _cmd_tune(args: argparse.Namespace) -> int:
    from etc_envs.experiments.tuning import DEFAULT_PRICES, TUNE_SEED, write_tuned_table

    names = args.scenario or list(SCENARIO_NAMES)
    _check_names(names)
    families = _families(args.family)
    out = Path(args.out) if args.out is not None else SHIPPED_DIR
    if out.exists() and not out.is_dir():
        raise CLIError(f"argument --out: {out} exists and is not a folder")
    _check_dir(str(out), "the tuned tables")
    params = _params(args.param)
    scenarios = [make_scenario(name, horizon=args.horizon, **params) for name in names]
    settings = TunerSettings(tune_episodes=args.tune_episodes, tune_seed=TUNE_SEED,
                             prices=DEFAULT_PRICES)
    written = []
    for scenario in scenarios:
        path = write_tuned_table(scenario, families, settings=settings, out_dir=out,
                                 progress=args.progress)
        written.append({"scenario": scenario.name, "table": str(path),
                        "fingerprint": scenario.fingerprint})
        if not args.json:
            print(f"{scenario.name}: {path}")
    if args.json:
        print(json_text({"tables": written}))
    return 0


def _check_ray_flags(args: argparse.Namespace) -> None:
    """``benchmark``'s Ray flags: each needs ``--ray``, a valid address form, Ray installed."""
    if not args.ray:
        for flag, value in (("--address", args.address), ("--num-cpus", args.num_cpus)):
            if value is not None:
                raise CLIError(f"argument {flag}: needs --ray (without it the benchmark runs "
                               "here, in one process)")
        return
    try:
        kind = parse_address(args.address)[0]
    except ValueError as exc:
        raise CLIError(f"argument {exc}") from None
    if args.num_cpus is not None and kind != "local":
        raise CLIError("argument --num-cpus: sizes a local Ray instance; the cluster at "
                       f"--address {args.address} has its own CPUs")
    try:
        import ray  # noqa: F401
    except ImportError:
        raise CLIError(f"argument --ray: {RAY_HINT}") from None


@contextlib.contextmanager
def _ray_session(args: argparse.Namespace) -> Iterator[None]:
    """With ``--ray``: Ray started (or joined, ``--address``) for the block, then stopped."""
    if not args.ray:
        yield
        return
    import ray

    owns = not ray.is_initialized()   # else a caller's own Ray (tests, a notebook), as it is
    try:
        if owns:   # start_ray checks the address itself before it joins
            start_ray(args.address, args.num_cpus)
        else:
            check_reachable(args.address)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if not owns:
        yield
        return
    try:
        yield
    finally:
        ray.shutdown()


_COMMANDS = {"info": _cmd_info, "evaluate": _cmd_evaluate, "simulate": _cmd_simulate,
             "plot": _cmd_plot, "robustness": _cmd_robustness, "benchmark": _cmd_benchmark,
             "tune": _cmd_tune}


def is_user_error(exc: BaseException) -> bool:
    """The CLI's rule for a user error (see the module docstring).

    A :class:`etc_envs.checks.UsageError` (every validation of ``etc_envs`` and
    ``etc_envs.baselines`` raises one; :class:`CLIError` is one) or an ``OSError`` (a file that
    cannot be read or written). Anything else, a ``ValueError`` of numpy or a builtin among
    them, is an internal error.
    """
    return isinstance(exc, (UsageError, OSError))


def _from_ctrl_c(exc: BaseException) -> bool:
    """Whether ``exc`` was raised because of a Ctrl-C (a ``KeyboardInterrupt`` in its chain).

    A SIGINT that lands while a C extension initialises (scipy's HiGHS, say) surfaces as that
    module's ``ImportError: initialization failed``, caused by the ``KeyboardInterrupt``.
    """
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line interface.

    Args:
        argv: arguments without the program name (``sys.argv[1:]`` when ``None``).

    Returns:
        0 on success, 2 on a user error (one line ``etc-envs: error: ...`` on stderr), 1 on
        an internal error (one line ``etc-envs: internal error: ...``), 130 on Ctrl-C.
        ``train`` and ``sweep`` return what :func:`etc_envs.main_job.main` and
        :func:`etc_envs.sweep.main` return.
    """
    interruptible()
    args_list = sys.argv[1:] if argv is None else list(argv)
    if args_list and args_list[0] in ("train", "sweep"):
        try:
            if args_list[0] == "train":
                from etc_envs.main_job import main as job
            else:
                from etc_envs.sweep import main as job
        except Exception as exc:
            if not _from_ctrl_c(exc):
                raise
            print(f"{PROG}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        return job(args_list[1:], prog=f"{PROG} {args_list[0]}")
    try:
        args = build_parser().parse_args(args_list)
        return _COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError as exc:  # an input sized far beyond this machine (a safety net)
        print(f"{PROG}: error: {_shorten(f'out of memory: {exc}')}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - sorted into user and internal errors below
        if _from_ctrl_c(exc):
            print(f"{PROG}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        if is_user_error(exc):
            print(f"{PROG}: error: {_shorten(str(exc)) or type(exc).__name__}", file=sys.stderr)
            return EXIT_USAGE
        if os.environ.get("ETC_ENVS_TRACEBACK"):
            import traceback

            traceback.print_exc()
        where = _origin(exc)
        print(f"{PROG}: internal error: {type(exc).__name__}: {_shorten(str(exc), 300)} "
              f"(in {where}; a bug, please report it; ETC_ENVS_TRACEBACK=1 shows the "
              "traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _origin(exc: BaseException) -> str:
    """``file:line`` of the innermost frame of ``exc``'s traceback (``?`` without one)."""
    tb = exc.__traceback__
    if tb is None:
        return "?"
    while tb.tb_next is not None:
        tb = tb.tb_next
    name = Path(tb.tb_frame.f_code.co_filename)
    parts = name.parts
    short = "/".join(parts[-2:]) if len(parts) >= 2 else name.name
    return f"{short}:{tb.tb_lineno}"
