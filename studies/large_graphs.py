"""Time the stability analysis on large graphs (a script that prints figures, not a test).

The tests check that the sparse analysis of large chains is right (``tests/cli/test_cli.py::
test_info_on_the_largest_chain``, ``tests/analysis/test_analysis.py::
test_large_chain_analysis_matches_dense``); how long it takes depends on the machine's load,
so it is measured here:

    python studies/large_graphs.py [--json]

Prints CPU and wall seconds of ``certificate + log_norm + norm_A`` on a 1,200-robot chain
(above the dense limit) and of ``python -m etc_envs info`` on the largest chain the topology
loader accepts. Before the sparse path, the latter took more than 300 s.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from etc_envs.analysis import certificate, log_norm, norm_A
from etc_envs.cli import main as cli_main
from etc_envs.topology import MAX_ROBOTS, chain


def _timed(fn) -> tuple[float, float]:  # noqa: ANN001
    cpu, wall = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - cpu, time.perf_counter() - wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    topo = chain(1200, seed=3)
    h = np.asarray(topo.pinned_laplacian)
    out = {}
    out["analysis_chain_1200"] = _timed(lambda: (certificate(h), log_norm(-h), norm_A(h)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "chain.json"
        chain(MAX_ROBOTS, seed=0).save(path)
        with contextlib.redirect_stdout(io.StringIO()):
            out[f"info_chain_{MAX_ROBOTS}"] = _timed(lambda: cli_main(
                ["info", "--scenario", "paper-sim-all", "--topology", str(path), "--json"]))
            # the 10,000-robot DAG, built and analysed sparse (target: 60 s wall)
            out["info_large_dag_10000"] = _timed(lambda: cli_main(
                ["info", "--scenario", "large-dag", "--scenario-arg", "n=10000", "--json"]))
    if args.json:
        print(json.dumps({k: {"cpu_s": c, "wall_s": w} for k, (c, w) in out.items()}))
    else:
        for key, (cpu, wall) in out.items():
            print(f"{key:24s} cpu {cpu:7.2f} s   wall {wall:7.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
