"""The n = 10, B = 4,096 core rate of the etc_envs in a given checkout (a script, not a test).

Compares two revisions back to back without installing either::

    git worktree add /tmp/etc_base 03ac12f
    for i in 1 2 3; do
        for root in /tmp/etc_base .; do python studies/core_rate.py $root --twin; done
    done

An editable install's import finder is dropped first, so it does not shadow ``ROOT``. Prints
one JSON line: agent-steps/s of ``Simulator.step`` with the paper trigger over 3 s.
"""

import json
import sys
import time
from pathlib import Path

root = str(Path(sys.argv[1]).resolve())
sys.path.insert(0, root)
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()]
twin = "--twin" in sys.argv[2:]

import etc_envs  # noqa: E402
from etc_envs.baselines.triggers import PaperETC  # noqa: E402
from etc_envs.scenarios import make_scenario  # noqa: E402

if not etc_envs.__file__.startswith(root):
    sys.exit(f"etc_envs came from {etc_envs.__file__}, not {root}")
sim = make_scenario("random-dag", n=10, topology_seed=0).make_simulator(
    num_envs=4096, seed=0, twin=twin)
trigger = PaperETC()
for _ in range(20):
    sim.step(trigger(sim))
steps, start, cpu = 0, time.perf_counter(), time.process_time()
while time.perf_counter() - start < 3.0:
    sim.step(trigger(sim))
    steps += 1
wall = time.perf_counter() - start
print(json.dumps({"root": root, "twin": twin, "agent_steps_per_s": round(steps * 4096 * 11 / wall),
                  "cpu_per_wall": round((time.process_time() - cpu) / wall, 2)}))
