"""Throughput benchmarks for etc-envs (a script, not a test).

Usage::

    python studies/throughput.py            # readable table, >= 2 s per measurement
    python studies/throughput.py --quick    # >= 0.5 s per measurement, under a minute
    python studies/throughput.py --json     # one JSON object on stdout
    python studies/throughput.py --scaling studies/scaling.png   # n = 10 ... 10,000

See studies/README.md for what each number means and the project's targets.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # run from a checkout without an install

from etc_envs.baselines.triggers import PaperETC  # noqa: E402
from etc_envs.scenarios import make_scenario  # noqa: E402

N = 10
BATCH_SIZES = (1, 64, 1024, 4096)
#: Team sizes and batch of the large-team measurements.
LARGE_N = (100, 200)
LARGE_BATCH = 256


def timed_rate(fn: Callable[[], int], budget: float, warmup: int) -> float:
    """Call ``fn`` ``warmup`` times, then until ``budget`` seconds pass; units per second.

    ``fn`` returns how many units (agent-steps, env steps, ...) one call did.
    """
    for _ in range(warmup):
        fn()
    units = 0
    start = time.perf_counter()
    while True:
        units += fn()
        elapsed = time.perf_counter() - start
        if elapsed >= budget:
            return units / elapsed


def scenario():
    return make_scenario("random-dag", n=N, topology_seed=0)


# ---------------------------------------------------------------- core and roofline
def bench_core(batch: int, budget: float, twin: bool = False, n: int = N,
               matrix: str = "auto") -> float:
    """Agent-steps/s of ``Simulator.step`` with the paper trigger decided every step.

    ``twin=True`` also runs the ideal-communication twin (what ``evaluate`` and the
    ``excess`` / ``fidelity`` objectives use); ``n`` followers (a ``large-dag`` graph when
    ``n`` is not the default 10); ``matrix``: the core's dense or sparse path (``auto``: the
    simulator's own choice).
    """
    sc = scenario() if n == N else make_scenario("large-dag", n=n, topology_seed=0)
    sim = sc.with_params(matrix=matrix).make_simulator(num_envs=batch, seed=0, twin=twin)
    trigger = PaperETC()
    per_step = batch * (sim.n + 1)

    def step() -> int:
        sim.step(trigger(sim))
        return per_step

    return timed_rate(step, budget, warmup=20)


def bench_roofline(batch: int, budget: float) -> float:
    """Agent-steps/s of a bare in-place ``X += dt * (-H @ X)`` on ``(B, n, 2)`` arrays."""
    return _bare_update_rate((batch, N, 2), budget)


def bench_roofline_flat(batch: int, budget: float) -> float:
    """Agent-steps/s of the same update on the agent-major ``(n, 2B)`` layout.

    That is the layout the core uses: one ``(n, n) @ (n, 2B)`` product per step instead of
    B tiny ones.
    """
    return _bare_update_rate((N, 2 * batch), budget)


def _bare_update_rate(shape: tuple[int, ...], budget: float) -> float:
    """Agent-steps/s of ``X += dt·(−H @ X)`` in place on an array of ``shape`` (B·n per step)."""
    sc = scenario()
    neg_h = -np.ascontiguousarray(sc.topology.pinned_laplacian)
    dt = sc.dt
    x = np.random.default_rng(0).standard_normal(shape)
    tmp = np.empty_like(x)
    per_step = x.size // 2

    def step() -> int:
        np.matmul(neg_h, x, out=tmp)
        np.multiply(tmp, dt, out=tmp)
        np.add(x, tmp, out=x)
        return per_step

    return timed_rate(step, budget, warmup=20)


SUBPROCESS_SCRIPT = """
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
from etc_envs.baselines.triggers import PaperETC
from etc_envs.scenarios import make_scenario
start = time.perf_counter()
name = "random-dag" if {n} == 10 and not {large} else "large-dag"
sc = make_scenario(name, n={n}, topology_seed=0).with_params(matrix="{matrix}")
sim = sc.make_simulator(num_envs={b}, seed=0, twin={twin})
trigger = PaperETC()
for _ in range(3):
    sim.step(trigger(sim))
build = time.perf_counter() - start
steps, start = 0, time.perf_counter()
while steps < {steps} or time.perf_counter() - start < {budget}:
    sim.step(trigger(sim))
    steps += 1
rate = steps * sim.num_envs * (sim.n + 1) / (time.perf_counter() - start)
try:  # VmHWM: this process's own peak (ru_maxrss can carry the parent's over fork/exec)
    with open("/proc/self/status") as fh:
        kb = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({{"rate": rate, "rss_mb": kb / 1024, "sparse": bool(sim.sparse),
                  "build_s": build, "steps": steps}}))
"""


def core_in_subprocess(n: int, batch: int, matrix: str = "auto", twin: bool = False,
                       steps: int = 200, budget: float = 0.0, large: bool = False) -> dict:
    """A fresh process runs a core of ``batch`` teams of ``n`` with the paper trigger.

    Returns ``{"rate": agent-steps/s, "rss_mb": peak RSS (VmHWM, imports included; torch /
    SB3 not loaded), "sparse": the path taken, "build_s", "steps"}``: at least ``steps``
    steps and ``budget`` seconds after 3 warm-up steps. ``n = 10`` uses the random-dag graph
    of the other measurements unless ``large``; other ``n`` the large-dag graph.
    """
    import subprocess

    code = SUBPROCESS_SCRIPT.format(n=n, b=batch, matrix=matrix, twin=twin, steps=steps,
                                    budget=budget, large=large)
    out = subprocess.run([sys.executable, "-c", code, str(ROOT)], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def peak_rss_core(batch: int = 4096, steps: int = 200) -> float:
    """Peak RSS (MB) of a fresh process running a B = ``batch`` core with the paper trigger.

    Imports included; torch / SB3 are not loaded.
    """
    return core_in_subprocess(N, batch, steps=steps)["rss_mb"]


#: Team sizes of the scaling figure (``--scaling``), at batch SCALING_BATCH, twin on.
SCALING_N = (10, 30, 100, 300, 1000, 3000, 10000)
SCALING_BATCH = 8


def scaling(budget: float, repeats: int = 3) -> dict:
    """Agent-steps/s and peak RSS against ``n`` on the dense and the sparse path (large-dag).

    Each point is the fastest of ``repeats`` fresh processes (:func:`core_in_subprocess`,
    twin on, B = SCALING_BATCH), the two paths alternating, so a busy moment of a shared
    machine does not make one path look slow; ``rates`` keeps every run.
    """
    out: dict = {"batch": SCALING_BATCH, "n": list(SCALING_N), "repeats": repeats,
                 "dense": {}, "sparse": {}}
    for n in SCALING_N:
        runs: dict[str, list[dict]] = {"dense": [], "sparse": []}
        for _ in range(repeats):
            for matrix in ("dense", "sparse"):
                runs[matrix].append(core_in_subprocess(n, SCALING_BATCH, matrix, twin=True,
                                                       steps=5, budget=budget, large=True))
        for matrix, results in runs.items():
            res = dict(max(results, key=lambda r: r["rate"]))
            res["rates"] = [r["rate"] for r in results]
            out[matrix][str(n)] = res
            print(f"  n={n:>6} {matrix:>6}: {res['rate']:.3g} agent-steps/s, "
                  f"{res['rss_mb']:.0f} MB peak", file=sys.stderr, flush=True)
    return out


def plot_scaling(res: dict, path: Path) -> None:
    """The scaling figure: agent-steps/s and peak RSS against ``n``, dense and sparse."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rate, ax_mem) = plt.subplots(1, 2, figsize=(10, 4))
    for matrix, style in (("dense", "o-"), ("sparse", "s-")):
        ns = [int(n) for n in res[matrix]]
        ax_rate.loglog(ns, [res[matrix][str(n)]["rate"] for n in ns], style, label=matrix)
        ax_mem.loglog(ns, [res[matrix][str(n)]["rss_mb"] for n in ns], style, label=matrix)
    ax_rate.set(xlabel="followers n", ylabel="agent-steps/s",
                title=f"core + twin, paper trigger, B = {res['batch']}")
    ax_mem.set(xlabel="followers n", ylabel="peak RSS (MB)", title="peak memory (fresh process)")
    for ax in (ax_rate, ax_mem):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------- wrappers
def bench_parallel_env(budget: float) -> float:
    """PettingZoo parallel env steps/s with random actions, auto-reset at episode end."""
    from etc_envs.envs.leader_follower_v0 import parallel_env

    env = parallel_env(scenario=scenario())
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    agents = env.possible_agents

    def step() -> int:
        if not env.agents:
            env.reset()
        bits = rng.integers(0, 2, len(agents))
        env.step({a: int(b) for a, b in zip(agents, bits, strict=True)})
        return 1

    return timed_rate(step, budget, warmup=50)


def bench_vecenv(budget: float, teams: int) -> float:
    """``TriggerVecEnv`` sub-env steps/s (steps x num_envs) with random actions."""
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    venv = TriggerVecEnv(scenario(), teams=teams, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)

    def step() -> int:
        venv.step(rng.integers(0, 2, venv.num_envs))
        return venv.num_envs

    return timed_rate(step, budget, warmup=10)


def bench_ppo(budget: float, teams: int, n_steps: int) -> tuple[float, float]:
    """PPO agent-steps/s of ``learn`` on ``TriggerVecEnv`` and the env's share of wall time."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    class EnvTimer(VecEnvWrapper):
        """Accumulates the seconds spent in the wrapped env's ``reset`` and ``step_wait``."""

        def __init__(self, venv):
            super().__init__(venv)
            self.env_time = 0.0

        def reset(self):
            start = time.perf_counter()
            obs = self.venv.reset()
            self.env_time += time.perf_counter() - start
            return obs

        def step_async(self, actions):
            self.venv.step_async(actions)

        def step_wait(self):
            start = time.perf_counter()
            out = self.venv.step_wait()
            self.env_time += time.perf_counter() - start
            return out

    venv = EnvTimer(TriggerVecEnv(scenario(), teams=teams, seed=0))
    rollout = n_steps * venv.num_envs
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(rollout, 1024),
                n_epochs=2, device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=rollout)  # warm-up: one rollout and update
    venv.env_time = 0.0
    start_steps = model.num_timesteps
    start = time.perf_counter()
    while True:
        model.learn(total_timesteps=rollout, reset_num_timesteps=False)
        elapsed = time.perf_counter() - start
        if elapsed >= budget:
            break
    steps = model.num_timesteps - start_steps
    return steps / elapsed, venv.env_time / elapsed


# ---------------------------------------------------------------- other suites
def bench_mpe2(budget: float) -> float:
    """mpe2 ``simple_spread_v3`` parallel env with 10 agents, steps/s, random actions."""
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=10, continuous_actions=False)
    env.reset(seed=0)

    def step() -> int:
        if not env.agents:
            env.reset()
        env.step({a: env.action_space(a).sample() for a in env.agents})
        return 1

    return timed_rate(step, budget, warmup=20)


def bench_vmas(budget: float, num_envs: int = 64) -> float:
    """VMAS ``simple_spread`` with 10 agents on cpu: agent-steps/s (num_envs x agents)."""
    import torch
    import vmas

    env = vmas.make_env("simple_spread", num_envs=num_envs, device="cpu", n_agents=10,
                        continuous_actions=True, seed=0)
    env.reset()

    def step() -> int:
        env.step([torch.rand(num_envs, 2) * 2 - 1 for _ in env.agents])
        return num_envs * len(env.agents)

    return timed_rate(step, budget, warmup=5)


def importable(name: str) -> bool:
    try:
        __import__(name)
    except Exception:
        return False
    return True


# ---------------------------------------------------------------- main
def run(quick: bool, budget: float | None = None) -> dict:
    budget = (0.5 if quick else 2.0) if budget is None else budget
    teams = 16 if quick else 64
    notes = [
        "core: Simulator.step with the paper trigger PaperETC()(sim) computed every step "
        "(trigger decision included); agent-steps = B*(n+1) per step; no resets "
        "(episodes run past the horizon).",
        "roofline: bare in-place numpy X += dt*(-H @ X) on (B, n, 2), H = L + alpha*M of the "
        "same random-dag graph; agent-steps = B*n per step.",
        "roofline_flat: the same update on the agent-major (n, 2B) layout the core uses "
        "(one GEMM per step).",
        "peak_rss_mb: VmHWM of a fresh subprocess running a B=4096 core with PaperETC "
        "for 200 steps; process_peak_rss_mb: this benchmark process (torch/SB3 included).",
        "parallel_env: PettingZoo parallel env, random dict actions, auto-reset when "
        "agents is empty.",
        f"sb3_vecenv: TriggerVecEnv teams={teams} ({teams * (N + 1)} sub-envs), "
        "random actions; counts steps x num_envs.",
        f"ppo: SB3 PPO MlpPolicy device=cpu on TriggerVecEnv teams={teams}, n_steps=32, "
        "n_epochs=2; env fraction = time in reset/step_wait / learn wall time.",
    ]
    notes.append("core_twin: the same with the ideal-communication twin on (twin=True); "
                 "twin_ratio = core_twin / core, measured back to back.")
    out: dict = {"core": {}, "core_twin": {}, "twin_ratio": {}, "roofline": {},
                 "roofline_flat": {}}
    for b in BATCH_SIZES:
        out["core"][str(b)] = bench_core(b, budget)
        out["core_twin"][str(b)] = bench_core(b, budget, twin=True)
        out["twin_ratio"][str(b)] = out["core_twin"][str(b)] / out["core"][str(b)]
        out["roofline"][str(b)] = bench_roofline(b, budget)
        out["roofline_flat"][str(b)] = bench_roofline_flat(b, budget)
    out["core_large"] = {str(n): bench_core(LARGE_BATCH, budget, n=n) for n in LARGE_N}
    notes.append(f"core_large: the core at B={LARGE_BATCH} on large-dag graphs of n "
                 f"followers, n in {list(LARGE_N)} (agent-steps/s, paper trigger).")
    out["parallel_env_steps_per_s"] = bench_parallel_env(budget)
    out["sb3_vecenv_agent_steps_per_s"] = bench_vecenv(budget, teams)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppo_rate, ppo_frac = bench_ppo(budget, teams, n_steps=32)
    out["ppo_agent_steps_per_s"] = ppo_rate
    out["ppo_env_time_fraction"] = ppo_frac
    if importable("mpe2"):
        out["mpe2_simple_spread_steps_per_s"] = bench_mpe2(budget)
        notes.append("mpe2: simple_spread_v3 parallel env, N=10, random actions, steps/s.")
    else:
        notes.append("mpe2 not importable: mpe2 measurement omitted.")
    if importable("vmas"):
        out["vmas_simple_spread_agent_steps_per_s"] = bench_vmas(budget)
        notes.append("vmas: simple_spread, 10 agents, 64 envs on cpu, agent-steps/s.")
    else:
        notes.append("vmas not installed: vmas measurement omitted.")
    out["peak_rss_mb"] = peak_rss_core(4096)
    # swarm targets: core + twin, paper trigger every step, large-dag graphs
    swarm = {"n1000_b64": core_in_subprocess(1000, 64, twin=True, steps=20, budget=budget),
             "n10000_b8": core_in_subprocess(10000, 8, twin=True, steps=20, budget=budget)}
    out["swarm"] = swarm
    notes.append("swarm: fresh processes running the core with the twin on large-dag graphs "
                 "(n=1000, B=64 and n=10000, B=8; the path the simulator picks, 'auto'); "
                 "rate in agent-steps/s, rss_mb its VmHWM.")
    out["process_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["machine"] = {"cpu_count": os.cpu_count(), "numpy": np.__version__,
                      "python": platform.python_version()}
    out["quick"] = quick
    out["n"] = N
    out["notes"] = " ".join(notes)
    return out


def fmt(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else str(x)


def print_table(res: dict) -> None:
    print(f"etc-envs throughput (n={res['n']} followers, quick={res['quick']})")
    print(f"{'B':>6} {'core agent-steps/s':>20} {'roofline':>14} {'core/roofline':>14}"
          f" {'roofline_flat':>14} {'core+twin':>12} {'twin ratio':>11}")
    for b in res["core"]:
        c, r, f = res["core"][b], res["roofline"][b], res["roofline_flat"][b]
        print(f"{b:>6} {fmt(c):>20} {fmt(r):>14} {c / r:>14.3f} {fmt(f):>14}"
              f" {fmt(res['core_twin'][b]):>12} {res['twin_ratio'][b]:>11.3f}")
    rows = [*((f"core at B={LARGE_BATCH}, n={n} (agent-steps/s)", v)
              for n, v in res["core_large"].items()),
            ("PettingZoo parallel env steps/s", res["parallel_env_steps_per_s"]),
            ("TriggerVecEnv agent-steps/s", res["sb3_vecenv_agent_steps_per_s"]),
            ("PPO learn agent-steps/s", res["ppo_agent_steps_per_s"]),
            ("PPO env time fraction", res["ppo_env_time_fraction"])]
    for key in ("mpe2_simple_spread_steps_per_s", "vmas_simple_spread_agent_steps_per_s"):
        if key in res:
            rows.append((key, res[key]))
    rows.append(("peak RSS, B=4096 core (MB)", res["peak_rss_mb"]))
    for key, label in (("n1000_b64", "n=1000, B=64"), ("n10000_b8", "n=10000, B=8")):
        point = res["swarm"][key]
        path = "sparse" if point["sparse"] else "dense"
        rows.append((f"core+twin {label} ({path}) agent-steps/s", point["rate"]))
        rows.append((f"core+twin {label} peak RSS (MB)", point["rss_mb"]))
    rows.append(("peak RSS, this process (MB)", res["process_peak_rss_mb"]))
    for name, value in rows:
        print(f"{name:<36} {fmt(value):>12}")
    m = res["machine"]
    print(f"machine: {m['cpu_count']} cpus, numpy {m['numpy']}, python {m['python']}")
    print(f"notes: {res['notes']}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=">= 0.5 s per measurement (default >= 2 s); under a minute")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--budget", type=float, default=None, metavar="S",
                        help="seconds per measurement instead (a smoke run of the script: "
                             "tests/contracts/test_throughput_script.py takes 0.05; its "
                             "figures are then noise)")
    parser.add_argument("--scaling", metavar="PNG", type=Path,
                        help="only the scaling measurement (n = 10 ... 10,000, dense and "
                             "sparse): write its figure to PNG and print its JSON")
    args = parser.parse_args(argv)
    if args.scaling:
        res = scaling(0.5 if args.quick else 2.0)
        plot_scaling(res, args.scaling)
        print(json.dumps(res))
        return
    res = run(args.quick, args.budget)
    if args.json:
        print(json.dumps(res))
    else:
        print_table(res)


if __name__ == "__main__":
    main()
