"""Shared pytest setup: make the in-tree packages importable without an install."""

from __future__ import annotations

import os
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
if str(ROOT) not in sys.path:
    # `pytest` from a checkout (no `pip install -e .`) still finds etc_envs
    sys.path.insert(0, str(ROOT))
# The test files live in one folder per layer (tests/sim/, tests/contracts/, ...), each a
# package below the package `tests` (every folder has an __init__.py), so pytest imports them
# as `tests.sim.test_core` and two folders may hold files of the same name. The shared
# helpers stay at the top (paths.py, oracles.py, processes.py, zips.py) and are imported by
# their bare names (`from oracles import oracle`): tests/ goes on sys.path right after the
# root, so that the root's own names (train.py, sweep.py, the `baselines` link) come first.
if str(TESTS) not in sys.path:
    sys.path.insert(sys.path.index(str(ROOT)) + 1, str(TESTS))

# One thread per test process: `pytest -n auto` gives every core a worker, and BLAS's or
# torch's own threads would then fight the other workers for the cores (a tiny torch MLP on
# two contended threads ran 7x slower). Set before numpy or torch is imported; subprocesses
# inherit it.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# The numpy path is the reference the tests check (planted bugs included): the optional numba
# kernels stay off unless a developer asks for them (ETC_ENVS_NUMBA=1 python -m pytest runs
# the whole suite on them); tests/sim/test_fast.py turns them on and checks them against numpy.
os.environ.setdefault("ETC_ENVS_NUMBA", "0")

# Hypothesis profiles: "ci" (the default, what the README's test command runs) and "deep" (a
# developer's longer search:
# HYPOTHESIS_PROFILE=deep python -m pytest tests/analysis/test_properties.py).
# The property tests set no max_examples of their own, so the profile decides.
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("ci", max_examples=25, deadline=None, derandomize=False,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("deep", max_examples=400, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
