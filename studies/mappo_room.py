"""MAPPO (a centralised critic, decentralised actors) on the room: does it take any of it?

A script, not a test; it needs the ``benchmarl`` extra, so it runs with the BenchMARL venv's
python (``.ci/benchmarl`` builds one; the extra pins ``torchrl<0.12``, never the main venv).
On ``noisy-sensing`` at λ = 1e-4 (``--scenario``, ``--price``), where the causal limit needs
0.537× the best rule's events, PPO, PPO with channel feedback and RecurrentPPO (one shared
policy, local observations, a *local* value function: ``studies/learners_room.py``) took
none of the room. This script trains BenchMARL's MAPPO on the same residual threshold action
(``action="threshold"`` over the tuner's base rule, ``--base``: ``train.py --base best`` picks
``predictive:0.00402623,leader=0.00052556`` there): one actor shared by every agent (the
leader included, ``group_map="all_in_one"``) on its local observation, and a critic on the
env's global state (every agent's observation), through
:func:`etc_envs.integrations.benchmarl.make_experiment`, on the CPU, csv logger only.

The actor's output layer starts at zero, so the untrained deterministic actor acts 0: the
base rule exactly (as ``train.py``'s threshold policies start); its exploration starts at a
pre-tanh standard deviation ``--init-std``.

Reward and J_λ. The env's team reward is ``−(E/ℓ)·dt − λ·broadcasts/(n+1)`` each step
(``etc_envs/reward.py``); with ``--objective fidelity`` (the default, as ``train.py``'s)
``E = ‖X − X_ideal‖_F``, so an episode's negative return over its length is
``≈ comm_error/ℓ + λ·events_per_agent_per_s`` (right-endpoint sums), which is the
``J_λ`` that ``train.py``'s selection and the benchmark's rank use (trapezoid time averages
of :func:`etc_envs.experiments.metrics.evaluate_many`). That ``J_λ`` is what is reported:
per held-out episode (``--episodes`` from the benchmark's ``EVAL_SEED``, the same episodes
for every policy: paired), for each seed's trained deterministic actor (``tanh`` of the
mean) and for the base rule (action 0 everywhere). The verdict is the paired difference
``J(actor) − J(base)`` with a 95 % bootstrap interval over the episodes
(:func:`etc_envs.experiments.stats.bootstrap_ci` of the per-episode differences), its share
of the base rule's ``J_λ``, and the events and comm_error of both. A policy that stops
communicating on some episode (0 events), or whose comm_error exceeds ℓ, fails whatever its
``J_λ``.

A seed whose folder under ``--out`` holds ``policy.pt`` and ``train.json`` (a run with
``--train-only``, one process a seed: several trainings in one process ran ~5× slower a
frame from the second on) is loaded, not trained again.

It prints the verdict first, then each seed's lines, the training curve (the csv logger's
episode returns, read back), and CPU/wall times of training and evaluation. Usage::

    /tmp/bmvenv/bin/python studies/mappo_room.py --frames 60000 --seeds 0 1 2 --out /tmp/mappo

On ``bursty-team`` the base is the best rule there, ``resend`` (``--base``), and
``--observation feedback`` gives the actors (and so the critic's state) the channel's
feedback, the acknowledgements of their last broadcast among it; ``--room`` is the limit's
ratio the verdict quotes.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# first: it imports benchmarl (and aliases a collector a newer TorchRL renamed)
from etc_envs.integrations.benchmarl import SHARED_GROUP, make_experiment  # noqa: E402, I001
from etc_envs.baselines import parse_policy  # noqa: E402
from etc_envs.experiments.metrics import evaluate_many  # noqa: E402
from etc_envs.experiments.stats import bootstrap_ci  # noqa: E402
from etc_envs.experiments.tuning import EVAL_SEED  # noqa: E402
from etc_envs.observation import observe  # noqa: E402
from etc_envs.task import TaskSpec  # noqa: E402

#: The base rule ``train.py --action threshold --base best`` picks on noisy-sensing at 1e-4.
BASE = "predictive:0.00402623,leader=0.00052556"
#: The causal limit's events ratio to the best rule on noisy-sensing at λ = 1e-4.
ROOM = 0.537


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def start_at_base(exp: Any, init_std: float) -> None:
    """Zero the actor's output layer (mean 0: the base rule), pre-tanh std ``init_std``.

    The shared actor is one ``MultiAgentMLP`` whose parameters the PPO loss shares (the same
    storage), so the in-place change reaches both the collecting policy and the loss.
    """
    import torch

    mlps = [m for m in exp.policy.modules() if type(m).__name__ == "MultiAgentMLP"]
    if len(mlps) != 1:
        raise RuntimeError(f"expected one MultiAgentMLP in the policy, found {len(mlps)}")
    params = mlps[0].params
    last = str(max(int(key[0]) for key in params.keys(include_nested=True, leaves_only=True)))
    with torch.no_grad():
        params[last, "weight"].zero_()
        params[last, "bias"].zero_()
        # NormalParamExtractor: the first half of the outputs is the mean, the second the
        # scale's pre-activation; find the pre-activation that gives init_std by bisection
        mapping = [m for m in exp.policy.modules()
                   if type(m).__name__ == "NormalParamExtractor"][0].scale_mapping
        lo, hi = -20.0, 20.0
        for _ in range(60):
            mid = (lo + hi) / 2
            if float(mapping(torch.tensor([mid]))[0]) < init_std:
                lo = mid
            else:
                hi = mid
        half = params[last, "bias"].shape[-1] // 2
        params[last, "bias"][..., half:] = (lo + hi) / 2


class ActorTrigger:
    """A trained BenchMARL actor as a trigger policy ``policy(sim) -> (B, n+1)`` send mask.

    Its deterministic action (``ExplorationType.DETERMINISTIC``: ``tanh`` of the mean) on
    :func:`etc_envs.observation.observe` of the task's base rule, turned into broadcasts by
    the task's threshold :class:`~etc_envs.actions.Action`, exactly as the env does.
    """

    def __init__(self, policy: Any, task: TaskSpec, label: str) -> None:
        self.policy, self.task, self.label = policy, task, label
        self.hold = task.hold
        self.largest_action = 0.0

    def __call__(self, sim: Any) -> np.ndarray:  # noqa: D102
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        obs = observe(sim, self.task.base, self.task.observation)   # (B, n+1, D)
        td = TensorDict({(SHARED_GROUP, "observation"): torch.as_tensor(obs, dtype=torch.float32)},
                        batch_size=[obs.shape[0]])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            action = self.policy(td)[SHARED_GROUP, "action"].numpy()[..., 0].astype(float)
        self.largest_action = max(self.largest_action, float(np.abs(action).max()))
        return self.task.action.send_mask(sim, action)


class ZeroAction:
    """Action 0 for every agent: the threshold action's base rule exactly."""

    def __init__(self, task: TaskSpec) -> None:
        self.task, self.hold = task, task.hold

    def __call__(self, sim: Any) -> np.ndarray:  # noqa: D102
        return self.task.action.send_mask(sim, np.zeros((sim.num_envs, sim.n + 1)))


def training_curve(folder: Path) -> list[tuple[int, float]]:
    """``(frames, mean episode return)`` rows of the csv logger, where an episode ended."""
    frames = {}
    rows: list[tuple[int, float]] = []
    for path in folder.rglob("*.csv"):
        name = path.stem
        if name == "counters_total_frames":
            with path.open() as f:
                frames = {int(r[0]): int(float(r[1])) for r in csv.reader(f) if r}
    for path in folder.rglob("collection_agents_reward_episode_reward_mean.csv"):
        with path.open() as f:
            for r in csv.reader(f):
                if r and r[1] not in ("nan", ""):
                    rows.append((frames.get(int(r[0]), int(r[0])), float(r[1])))
    return sorted(rows)


#: Per family, the SPEC items a threshold action does not scale (by position or key):
#: ``resend``'s wait ``R`` and share ``Q`` are its retries, which the action leaves.
UNSCALED = {"resend": {1, "share"}}


def scaled_spec(spec: str, factor: float) -> str:
    """A ``predictive``/``mixed``/``resend`` SPEC with its thresholds scaled by ``factor``.

    A constant threshold action ``a`` multiplies every agent's threshold by ``R^a``; for a
    base rule whose threshold is linear in its numbers (``predictive:C,leader=C_L``) that is
    the rule with those numbers scaled, and every other item (:data:`UNSCALED`) kept
    (checked against the constant action's figures by ``tests/envs/test_mappo_room.py``).
    """
    family, _, rest = spec.partition(":")
    keep = UNSCALED.get(family, set())
    parts = []
    for index, item in enumerate(rest.split(",")):
        key, eq, value = item.rpartition("=")
        if index in keep or key in keep:
            parts.append(item)
        else:
            parts.append(f"{key}{eq}{float(value) * factor:.9g}")
    return f"{family}:{','.join(parts)}"


def figures(stats: dict[str, np.ndarray], price: float, ell: float) -> dict[str, Any]:
    """Per-episode J_λ, comm_error and rate of one policy, and whether it failed."""
    rate = np.asarray(stats["events_per_agent_per_s"], dtype=float)
    err = np.asarray(stats["comm_error"], dtype=float)
    return {"J": err / ell + price * rate, "comm_error": err, "rate": rate,
            "failed": bool((rate <= 0).any() or not np.mean(err) <= ell
                           or np.asarray(stats["diverged"]).any())}


def main(argv: list[str] | None = None) -> int:
    """Train, evaluate, print the verdict first."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="noisy-sensing")
    ap.add_argument("--price", type=float, default=1e-4)
    ap.add_argument("--base", default=BASE, help="the threshold action's base rule (a SPEC)")
    ap.add_argument("--observation", default="default", choices=("default", "feedback"),
                    help="the agents' observation (feedback: the channel's, appended)")
    ap.add_argument("--room", type=float, default=ROOM,
                    help="the causal limit's events ratio to the best rule, for the verdict")
    ap.add_argument("--objective", default="fidelity",
                    help="the reward's error term (tracking, excess, fidelity)")
    ap.add_argument("--frames", type=int, default=60_000, help="team steps per seed")
    ap.add_argument("--frames-per-batch", type=int, default=6000)
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--minibatch-size", type=int, default=500)
    ap.add_argument("--minibatch-iters", type=int, default=10, help="epochs per batch")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--init-std", type=float, default=0.5,
                    help="the actor's starting pre-tanh standard deviation")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--episodes", type=int, default=16, help="held-out episodes")
    ap.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    ap.add_argument("--controls", type=float, nargs="*",
                    default=[-0.2, -0.1, -0.05, 0.05, 0.1, 0.2],
                    help="constant actions evaluated as rules (the base family's front)")
    ap.add_argument("--train-only", action="store_true",
                    help="train (and save) the seeds, evaluate nothing; a later run with the "
                         "same --out reuses each seed's saved policy.pt and train.json")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--out", default="/tmp/mappo-room")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rule = parse_policy(args.base).rule()
    env_kwargs = {"action": "threshold", "base": rule, "price": args.price,
                  "objective": args.objective, "observation": args.observation}
    task = TaskSpec.from_kwargs(args.scenario, **env_kwargs)
    ell = task.scenario.length_scale

    runs = []
    for seed in args.seeds:
        exp = make_experiment(
            "mappo", scenario=args.scenario, horizon=None, env_kwargs=env_kwargs,
            max_frames=args.frames, frames_per_batch=args.frames_per_batch, n_envs=args.n_envs,
            minibatch_size=args.minibatch_size, minibatch_iters=args.minibatch_iters,
            hidden=tuple(args.hidden), lr=args.lr, seed=seed,
            save_folder=out / f"seed{seed}", loggers=["csv"])
        critic_in = exp.losses[SHARED_GROUP].critic_network.in_keys
        assert critic_in == ["state"], critic_in   # the centralised critic, on the state
        start_at_base(exp, args.init_std)
        folder = out / f"seed{seed}"
        saved, record = folder / "policy.pt", folder / "train.json"
        if saved.is_file() and record.is_file():   # trained before (--train-only): reuse it
            exp.policy.load_state_dict(torch.load(saved))
            done = json.loads(record.read_text())
        else:
            print(f"seed {seed}: training {args.frames} frames ...", file=sys.stderr,
                  flush=True)
            cpu, wall = cpu_seconds(), time.time()
            exp.run()
            done = {"cpu": cpu_seconds() - cpu, "wall": time.time() - wall,
                    "frames": exp.total_frames, "iters": exp.n_iters_performed}
            torch.save(exp.policy.state_dict(), saved)
            record.write_text(json.dumps(done))
        runs.append({"seed": seed, "exp": exp, **done, "curve": training_curve(folder)})
    if args.train_only:
        return 0

    print("evaluating ...", file=sys.stderr, flush=True)
    actors = [ActorTrigger(r["exp"].policy, task, f"mappo seed {r['seed']}") for r in runs]
    cpu, wall = cpu_seconds(), time.time()
    stats = evaluate_many(task.scenario, [ZeroAction(task), *actors], episodes=args.episodes,
                          seed=args.eval_seed)
    eval_cpu, eval_wall = cpu_seconds() - cpu, time.time() - wall
    base = figures(stats[0], args.price, ell)
    # the zero action is the base rule itself: the same episodes through the rule's policy
    rule_stats = evaluate_many(task.scenario, [parse_policy(args.base)],
                               episodes=args.episodes, seed=args.eval_seed)[0]
    same = bool(np.array_equal(rule_stats["events_per_agent_per_s"],
                               stats[0]["events_per_agent_per_s"]))
    # the base family's own front: constant actions a (every threshold × R^a), as rules
    controls = [(a, scaled_spec(args.base, task.action.range ** a)) for a in args.controls]
    control_stats = evaluate_many(task.scenario, [parse_policy(spec) for _, spec in controls],
                                  episodes=args.episodes, seed=args.eval_seed)
    control_rows = []
    for (a, spec), st in zip(controls, control_stats, strict=True):
        fig = figures(st, args.price, ell)
        diff = fig["J"] - base["J"]
        control_rows.append((a, spec, fig, float(np.mean(diff)), bootstrap_ci(diff)))

    rows = []
    for run, actor, st in zip(runs, actors, stats[1:], strict=True):
        fig = figures(st, args.price, ell)
        diff = fig["J"] - base["J"]
        rows.append({"run": run, "actor": actor, "fig": fig, "diff": float(np.mean(diff)),
                     "ci": bootstrap_ci(diff), "rel": float(np.mean(diff) / np.mean(base["J"]))})

    def interval(ci: tuple[float, float] | None) -> str:
        return "none" if ci is None else f"[{ci[0]:+.4g}, {ci[1]:+.4g}]"

    wins = [r for r in rows if not r["fig"]["failed"] and r["ci"] is not None and r["ci"][1] < 0]
    losses = [r for r in rows if r["fig"]["failed"] or (r["ci"] is not None and r["ci"][0] > 0)]
    print(f"VERDICT ({args.scenario}, λ = {args.price:g}, base {args.base}, MAPPO with a "
          f"centralised critic, {len(rows)} seed(s) × {args.frames} frames, "
          f"{args.episodes} held-out episodes from seed {args.eval_seed}):")
    if wins:
        best = min(wins, key=lambda r: r["diff"])
        print(f"  MAPPO beats the base rule on {len(wins)} of {len(rows)} seeds (paired J_λ "
              f"interval below 0); best: seed {best['run']['seed']}, ΔJ_λ {best['diff']:+.4g} "
              f"{interval(best['ci'])} ({100 * best['rel']:+.2f} % of the base's J_λ)")
    else:
        print(f"  MAPPO does not beat the base rule: no seed's paired J_λ interval is below 0 "
              f"({len(losses)} of {len(rows)} significantly worse or failed)")
    for r in rows:
        f = r["fig"]
        print(f"  seed {r['run']['seed']}: ΔJ_λ = J(actor) − J(base) = {r['diff']:+.4g} "
              f"{interval(r['ci'])} ({100 * r['rel']:+.2f} %); events/agent/s "
              f"{np.mean(f['rate']):.4g} vs {np.mean(base['rate']):.4g} (ratio "
              f"{np.mean(f['rate']) / np.mean(base['rate']):.3f}); comm_error "
              f"{np.mean(f['comm_error']):.4g} vs {np.mean(base['comm_error']):.4g}"
              f"{'; FAILED (stopped communicating or diverged)' if f['failed'] else ''}")
    if control_rows:
        a, spec, f, d, ci = min(control_rows, key=lambda r: r[3])
        print(f"  the base family's own front (constant action a on these episodes, chosen on "
              f"them): best a = {a:+g}, ΔJ_λ {d:+.4g} {interval(ci)}, events/agent/s "
              f"{np.mean(f['rate']):.4g}, comm_error {np.mean(f['comm_error']):.4g}")
    if not math.isnan(args.room):   # --room nan: no events ratio (a flat front, bursty-team)
        print(f"  the room: the causal limit needs {args.room}× the best rule's events at this "
              "λ; a trigger taking it would show fewer events at no more comm_error")
    print()
    print(f"J_λ = comm_error/ℓ + λ·events_per_agent_per_s per episode (ℓ = {ell:g}); the reward "
          f"trained on: team, objective {args.objective!r} (−return/T ≈ that J_λ for fidelity)")
    print(f"base rule (action 0): J_λ {np.mean(base['J']):.6g}, events/agent/s "
          f"{np.mean(base['rate']):.5g}, comm_error {np.mean(base['comm_error']):.5g}; "
          f"equal to the rule run as itself: {same}")
    for r in rows:
        run, f = r["run"], r["fig"]
        print(f"seed {run['seed']}: J_λ {np.mean(f['J']):.6g}; {run['frames']} frames in "
              f"{run['iters']} iterations; training CPU {run['cpu']:.0f} s, wall "
              f"{run['wall']:.0f} s ({run['frames'] / run['wall']:.0f} frames/s); largest "
              f"|action| on the held-out episodes {r['actor'].largest_action:.3f}")
        curve = run["curve"]
        if curve:
            shown = ", ".join(f"{fr}: {v:.4g}" for fr, v in curve)
            print(f"  training curve (frames: mean episode return, −return/T = J_λ·T/T): {shown}")
    for a, spec, f, d, ci in control_rows:
        print(f"constant action {a:+g} ({spec}): ΔJ_λ {d:+.4g} {interval(ci)}, events/agent/s "
              f"{np.mean(f['rate']):.4g}, comm_error {np.mean(f['comm_error']):.4g}")
    print(f"evaluation ({len(stats)} policies × {args.episodes} episodes): CPU {eval_cpu:.0f} s, "
          f"wall {eval_wall:.0f} s")
    print(f"settings: frames_per_batch {args.frames_per_batch}, n_envs {args.n_envs}, "
          f"minibatch {args.minibatch_size} × {args.minibatch_iters} epochs, hidden "
          f"{args.hidden}, lr {args.lr:g}, init_std {args.init_std:g}, torch threads "
          f"{args.threads}")
    summary = {"base": {k: np.asarray(v).tolist() for k, v in base.items()},
               "seeds": [{"seed": r["run"]["seed"], "diff": r["diff"], "ci": r["ci"],
                          "cpu": r["run"]["cpu"], "wall": r["run"]["wall"],
                          **{k: np.asarray(v).tolist() for k, v in r["fig"].items()}}
                         for r in rows],
               "eval_cpu": eval_cpu, "args": vars(args)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0 if all(math.isfinite(r["diff"]) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
