"""No memory growth: a B = 64 core stepped for many steps keeps a flat resident set size.

The core preallocates its workspaces; what a step allocates (its StepResult, a few index
arrays) is freed by the next one. Resident memory is read from ``/proc/self/statm`` (Linux).
The test runs the issue's 10⁵ steps (50 episodes with auto-reset; about 15 s on a 2-core
machine); ``ETC_MEMORY_STEPS`` overrides the count.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from etc_envs.baselines.triggers import PaperETC
from etc_envs.scenarios import make_scenario

STEPS = int(os.environ.get("ETC_MEMORY_STEPS", "100000"))
WARMUP = 2000
MARGIN_MB = 4.0


def rss_mb() -> float:
    """Current resident set size in MB."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/statm")
def test_core_memory_stays_flat() -> None:
    sc = make_scenario("random-dag", n=10, topology_seed=0)
    sim = sc.make_simulator(num_envs=64, seed=0)
    trigger = PaperETC()
    samples = []
    events = 0
    for k in range(STEPS):
        res = sim.step(trigger(sim))
        events += int(res.sent.sum())
        done = np.flatnonzero(res.truncated)
        if done.size:  # auto-reset, as the RL adapters do
            sim.reset(done)
        if k >= WARMUP and k % 1000 == 0:
            samples.append(rss_mb())
    assert events > 0
    growth = max(samples) - samples[0]
    assert growth < MARGIN_MB, f"RSS grew by {growth:.1f} MB over {STEPS} steps: {samples}"
