"""Report a train.py run's *last* PPO weights beside its tuned families (not the kept ones).

``python studies/last_weights.py RUN_DIR [EPISODES]`` evaluates, for every (λ, seed) of a
run made with ``--select tuning``, its most-trained snapshot in ``RUN_DIR/candidates/`` on the
run's held-out episodes (default 32, the run's own count), adds the rows to the run's
``points.json`` families and writes ``RUN_DIR/last_weights/report.md``: what PPO itself made of
the start, where the kept policy may be the start. Prints one line per evaluated row.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from etc_envs import make_scenario
from etc_envs.experiments.benchmark import evaluate_policy_row
from etc_envs.experiments.report import write_report
from etc_envs.experiments.tuning import EVAL_SEED


def _steps(path: Path) -> int:
    match = re.search(r"_(\d+)_steps\.zip$", path.name)
    return int(match.group(1)) if match else 0


def main(argv: list[str]) -> int:
    """Evaluate the last snapshots of ``argv[0]`` and write their report."""
    run = Path(argv[0])
    episodes = int(argv[1]) if len(argv) > 1 else 32
    points = json.loads((run / "points.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    rows = [p for p in points if p["family"] != "learned"]
    scenarios = {name: make_scenario(name) for name in cfg["eval_scenarios"]}
    for folder in sorted((run / "candidates").iterdir()):
        match = re.match(r"lambda([0-9.e-]+)(?:_seed(\d+))?$", folder.name)
        if match is None:
            continue
        lam, seed = float(match.group(1)), int(match.group(2) or cfg["seed"])
        last = max(folder.glob("*_steps.zip"), key=_steps)
        for name, sc in scenarios.items():
            row = evaluate_policy_row(sc, str(last), label=f"last λ={lam:g} seed={seed}",
                                      episodes=episodes, seed=EVAL_SEED, price=lam)
            row.update({"lambda": lam, "train_seed": seed, "train_scenario": "last weights"})
            rows.append(row)
            print(f"λ={lam:g} seed={seed} {name}: {row['events_per_agent_per_s']:.4g} "
                  f"events/agent/s, comm_error {row['comm_error']:.4g}", flush=True)
    report = write_report(rows, run / "last_weights", scenarios,
                          title=f"{run.name}: PPO's last weights")
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
