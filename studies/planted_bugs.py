"""Plant each of the known bugs of the metrics layer once and check that the tests catch it.

Each bug is one textual change to a fresh copy of the checkout (``git ls-files``, so only
tracked files); the copy's tests then run against the copy's code (``tests/conftest.py``
puts the copy first on ``sys.path``). A bug is *caught* when the tests fail. Prints one line
per bug and a summary; exits 1 if any bug survives.

    python studies/planted_bugs.py            # every bug, tests/experiments/test_oracles.py
    python studies/planted_bugs.py --list
    python studies/planted_bugs.py --only comm-x2 --tests tests/sim/test_twin.py
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (file, original text, planted text); the original must occur exactly once.
BUGS: dict[str, tuple[str, str, str]] = {
    "comm-x2": (
        "etc_envs/sim/twin.py",
        'return np.sqrt(np.einsum("ibk,ibk->b", d, d))',
        'return 2 * np.sqrt(np.einsum("ibk,ibk->b", d, d))'),
    "comm-sum-of-norms": (
        "etc_envs/sim/twin.py",
        'return np.sqrt(np.einsum("ibk,ibk->b", d, d))',
        'return np.sqrt(np.einsum("ibk,ibk->ib", d, d)).sum(axis=0)'),
    "bound-violations-0": (
        "etc_envs/experiments/metrics.py",
        "violations = int((ro.disagreement > valid * (1 + 1e-9)).sum())",
        "violations = 0"),
    "safety-violations-0": (
        "etc_envs/experiments/metrics.py",
        'values["safety_bound_violations"] = int(\n'
        "                    (ro.disagreement > valid * (1 + 1e-9)).sum())",
        'values["safety_bound_violations"] = 0'),
    "disturbances-zeroed": (
        "etc_envs/sim/core.py",
        "kick *= self.params.motion_noise * np.sqrt(self.dt)",
        "kick *= 0.0 * self.params.motion_noise * np.sqrt(self.dt)"),
    "stack-wrong-order": (
        "etc_envs/baselines/triggers.py",
        "values = [getattr(p, name) for p in policies]",
        "values = [getattr(p, name) for p in policies][::-1]"),
    "stack-rows-tiled": (
        "etc_envs/baselines/triggers.py",
        "setattr(new, name, np.repeat(np.asarray(values, dtype=float), repeats))",
        "setattr(new, name, np.tile(np.asarray(values, dtype=float), repeats))"),
    "stack-etc-strict": (
        "etc_envs/baselines/triggers.py",
        "send = err >= self._stacked_threshold(sim)[:, None]",
        "send = err > self._stacked_threshold(sim)[:, None]"),
    "stack-etc-wrong-order": (
        "etc_envs/baselines/triggers.py",
        "new._stacked = [dict(p.params) for p in etcs]",
        "new._stacked = [dict(p.params) for p in etcs][::-1]"),
    "evaluate-many-rows": (
        "etc_envs/experiments/metrics.py",
        "out[k] = {name: values[rows] for name, values in stats.items()}",
        "out[k] = {name: values[rows][::-1] for name, values in stats.items()}"),
}

#: name -> (file, original text, planted text, the tests that must catch it): bugs in what
#: the first-order hold, the nested episodes, the tuner's front shift, the limit, and the
#: statistics layer.
TARGETED: dict[str, tuple[str, str, str, list[str]]] = {
    "foh-stale-velocity": (
        "etc_envs/sim/core.py",
        "            self.broadcasts.carry_velocity(send, self.u, self._leader_velocity_now(),\n"
        "                                           self.steps)",
        "            pass",
        ["tests/sim/test_links.py"]),
    "foh-queued-velocity": (
        "etc_envs/sim/links.py",
        "np.copyto(self._velocity, velocities[:, None, None], where=queued[..., None])",
        "pass",
        ["tests/sim/test_links.py"]),
    "episodes-not-nested": (
        "etc_envs/experiments/metrics.py",
        "if seeds is None:\n            seeds = episode_seeds(seed, episodes)",
        "if seeds is None:\n            seeds = seed",
        ["tests/sim/test_reliability.py"]),
    "seed-sequence-shared": (
        "etc_envs/sim/rng.py",
        "np.random.default_rng(_fresh(s))",
        "np.random.default_rng(s)",
        ["tests/sim/test_reliability.py"]),
    "front-shift-error-only": (
        "etc_envs/experiments/tuning.py",
        "return float(np.max(np.minimum(by_error, by_rate)))",
        "return float(np.max(by_error))",
        ["tests/experiments/test_pareto.py"]),
    "limit-not-restored": (
        "etc_envs/baselines/lookahead.py",
        "        finally:\n            sim.restore(snap)",
        "        finally:\n            pass",
        ["tests/baselines/test_triggers.py"]),
    "threshold-range-ignored": (
        "etc_envs/actions.py",
        "return np.exp(np.clip(a, -1.0, 1.0) * math.log(self.range))",
        "return np.exp(np.clip(a, -1.0, 1.0))",
        ["tests/task/test_actions.py"]),
    "threshold-leader-level": (
        "etc_envs/actions.py",
        "        out[:, 0] = self.leader\n",
        "        out[:, 0] = self.level\n",
        ["tests/task/test_actions.py"]),
    "base-ratio-on-g": (
        "etc_envs/observation.py",
        "np.divide(np.multiply(obs[..., 0], gc), base.thresholds(sim), out=obs[..., 12])",
        "np.copyto(obs[..., 12], obs[..., 0])",
        ["tests/task/test_actions.py"]),
    "failed-ignores-drift": (
        "etc_envs/experiments/pareto.py",
        "    if not row[\"comm_error\"] <= ell:   # NaN fails too",
        "    if False:",
        ["tests/experiments/test_pareto.py"]),
    # the statistics layer: every reported interval goes through it
    "interval-at-90": (
        "etc_envs/experiments/stats.py",
        "    alpha = (1 - CONFIDENCE) / 2",
        "    alpha = (1 - 0.90) / 2",
        ["tests/experiments/test_stats.py"]),
    "iqm-cuts-a-fifth": (
        "etc_envs/experiments/stats.py",
        "    low = int(0.25 * x.size)",
        "    low = int(0.2 * x.size)",
        ["tests/experiments/test_stats.py"]),
    "stratified-seeds-only": (
        "etc_envs/experiments/stats.py",
        "drawn = [arrays[k][rng.integers(0, arrays[k].size, size=arrays[k].size)]",
        "drawn = [arrays[k][np.arange(arrays[k].size)]",
        ["tests/experiments/test_stats.py"]),
    "bootstrap-ci-level": (
        "etc_envs/experiments/stats.py",
        "confidence_level=CONFIDENCE,",
        "confidence_level=0.9,",
        ["tests/experiments/test_stats.py"]),
}
BUGS.update({name: bug[:3] for name, bug in TARGETED.items()})


def _copy_checkout(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            target = dest / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def plant(name: str, tests: list[str], timeout: float) -> tuple[bool, float, str]:
    """Run ``tests`` on a copy with bug ``name`` planted: (caught, seconds, last line)."""
    path, old, new = BUGS[name]
    with tempfile.TemporaryDirectory(prefix=f"planted-{name}-") as tmp:
        copy = Path(tmp)
        _copy_checkout(copy)
        source = (copy / path).read_text()
        if source.count(old) != 1:
            raise SystemExit(f"{name}: the original text occurs {source.count(old)} times in "
                             f"{path}; update BUGS")
        (copy / path).write_text(source.replace(old, new))
        start = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
            cwd=copy, capture_output=True, text=True, timeout=timeout)
        lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
        return proc.returncode != 0, time.perf_counter() - start, lines[-1] if lines else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", choices=sorted(BUGS), help="bugs to plant")
    parser.add_argument("--tests", nargs="*", default=None,
                        help="test files or node ids to run (default: "
                             "tests/experiments/test_oracles.py, or the bug's own tests for the "
                             "targeted ones)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="per bug (s)")
    parser.add_argument("--list", action="store_true", help="list the bugs and exit")
    args = parser.parse_args(argv)
    if args.list:
        for name, (path, _, new) in BUGS.items():
            print(f"{name:24s} {path}: {new.splitlines()[0].strip()}")
        return 0
    survived = []
    for name in args.only or list(BUGS):
        tests = args.tests if args.tests is not None else (
            TARGETED[name][3] if name in TARGETED else ["tests/experiments/test_oracles.py"])
        caught, seconds, last = plant(name, tests, args.timeout)
        print(f"{name:24s} {'caught' if caught else 'SURVIVED':9s} {seconds:6.1f} s  {last}",
              flush=True)
        if not caught:
            survived.append(name)
    total = len(args.only or BUGS)
    print(f"{total - len(survived)} of {total} planted bugs caught"
          + (f"; survived: {', '.join(survived)}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    raise SystemExit(main())
