"""Can a learned trigger imitate the limit? DAgger from the clairvoyant and the causal limit.

A script, not a test. On ``paper-sim-all`` with ``position_noise=0.001``
(:func:`studies.causal_room.task_scenario`), where the causal limit leaves room at
λ = 1e-4 (README: 0.298× the re-tuned predictive rule's events), it

1. tunes (or reads) the best base rule at λ (:func:`etc_envs.training.base_spec`, on the
   tuning seeds);
2. for each teacher, the clairvoyant ``lookahead:H,price=λ:BASE`` and the causal
   ``lookahead:H,price=λ,futures=K:BASE``, trains a fresh threshold-action policy (a
   residual on the base rule: its untrained mean action 0 is the rule) by DAgger
   (:func:`etc_envs.training.warm_start`: round 1 the teacher acts, later rounds the
   student, every state labelled by the teacher);
3. evaluates each student and the base rule on the same held-out episodes (paired) and
   prints the agreement with the teacher (on the DAgger data), the student's J_λ,
   comm_error and rate, the base rule's, and the paired J difference with its 95 %
   bootstrap interval; with ``--teacher-episodes`` also each teacher itself on the first
   held-out episodes (the room there is to take).

    python studies/imitate_limit.py       # 1238 CPU-s measured (37 min wall, loaded)
    python studies/imitate_limit.py --steps 250 --rounds 2 --teacher-episodes 0  # 164 s

``--task`` takes another task (:func:`studies.causal_room.task_scenario`), ``--teachers``
the limits to imitate (``acks``: the causal limit knowing bursty links only from the
acknowledgements, ``links=acks``), ``--observation feedback`` the channel-feedback
observation; on ``bursty-team`` the base is best given as the best rule's SPEC (``resend``
is an engineered family, which ``--base best`` does not tune)::

    python studies/imitate_limit.py --task bursty-team --teachers causal,acks \
        --observation feedback --base resend:0.000883883,8,share=0.840896,leader=2.76214e-05

Most of it is the causal teacher (0.13 CPU-s per step on 8 teams, 4× the clairvoyant's)
and the refits on all DAgger data so far (they grow with every round).

Episodes are cut to ``--horizon`` seconds (5, as the limit's figures in the README), so
that a round of ``--steps`` 1000 covers whole episodes.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from etc_envs import training  # noqa: E402
from studies.causal_room import task_scenario  # noqa: E402

TASK = "paper-sim-all:position_noise=0.001"
#: The limits a student may imitate: what each adds to ``lookahead:H,price=λ`` (``k``: K).
TEACHERS = {"clairvoyant": "", "causal": ",futures={k}", "acks": ",futures={k},links=acks"}


def _say(text: str) -> None:
    print(f"[{time.process_time():6.0f} CPU-s] {text}", flush=True)


def figures(stats: dict, price: float, ell: float) -> dict:
    """Per-episode ``J_λ`` and the means of one policy's :func:`evaluate_many` dict."""
    error = np.asarray(stats["comm_error"], dtype=float)
    rate = np.asarray(stats["events_per_agent_per_s"], dtype=float)
    j = error / ell + price * rate
    return {"j": j, "J": float(np.mean(j)), "comm_error": float(np.mean(error)),
            "rate": float(np.mean(rate))}


def _row(name: str, f: dict, base: dict | None) -> str:
    line = (f"{name:<22} J_λ {f['J']:.5g}  comm_error {f['comm_error']:.4g}  "
            f"rate {f['rate']:.3f} events/agent/s")
    if base is not None:
        same = base["j"][:f["j"].size]   # the base rule on the same (first) episodes
        d, ci = training.paired_gain(f["j"], same, minimum=2)   # a teacher's few episodes
        rel = d / float(np.mean(same))
        where = "n/a" if ci is None else f"[{ci[0]:+.3g}, {ci[1]:+.3g}]"
        line += f"  dJ vs base {d:+.3g} {where} ({rel:+.1%})"
        if same.size < base["j"].size:
            line += f", base J_λ {float(np.mean(same)):.5g} on these {same.size} episodes"
    return line


def main(argv: list[str] | None = None) -> int:
    """Run both teachers and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--price", type=float, default=1e-4, help="λ (default 1e-4)")
    parser.add_argument("--horizon", type=float, default=5.0, help="episode length (s)")
    parser.add_argument("--lookahead", type=float, default=0.1, help="the limit's H (s)")
    parser.add_argument("--futures", type=int, default=4, help="the causal limit's K")
    parser.add_argument("--base", default="best",
                        help="the base rule: predictive, mixed, best (tuned) or a SPEC")
    parser.add_argument("--teams", type=int, default=8, help="teams of the DAgger env")
    parser.add_argument("--steps", type=int, default=1000, help="steps per DAgger round")
    parser.add_argument("--rounds", type=int, default=3, help="DAgger rounds")
    parser.add_argument("--episodes", type=int, default=32, help="held-out episodes")
    parser.add_argument("--teacher-episodes", type=int, default=4,
                        help="held-out episodes each teacher itself runs (0: none)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--task", default=TASK, help=f"the task (default {TASK})")
    parser.add_argument("--teachers", default="clairvoyant,causal",
                        help=f"comma-separated limits from {','.join(TEACHERS)} "
                             "(default: clairvoyant,causal)")
    parser.add_argument("--observation", default="default", choices=("default", "feedback"),
                        help="the students' observation")
    args = parser.parse_args(argv)
    chosen = [t.strip() for t in args.teachers.split(",") if t.strip()]
    if not chosen or any(t not in TEACHERS for t in chosen):
        parser.error(f"--teachers: comma-separated names from {', '.join(TEACHERS)}, got "
                     f"{args.teachers!r}")

    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs.baselines.learned import LearnedTrigger
    from etc_envs.baselines.spec import parse_policy
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.experiments.metrics import evaluate_many
    from etc_envs.runs import save_model_atomic

    price = args.price
    sc = task_scenario(args.task).with_horizon(args.horizon)
    ell = sc.length_scale
    work = Path(tempfile.mkdtemp(prefix="imitate_limit_"))
    cfg = training.Config(scenarios=("paper-sim-all",), eval_scenarios=("paper-sim-all",),
                          lambdas=(price,), base=args.base, seed=args.seed, teams=args.teams,
                          horizon=args.horizon, progress=False, out=str(work),
                          observation=args.observation)
    _say(f"{sc.name}, {args.horizon:g} s episodes, λ = {price:g}: tuning the base rule "
         f"({args.base}) on the tuning seeds")
    base = training.base_spec(cfg, sc, price)
    tasks = training.task_specs(cfg, price, [sc])
    _say(f"base rule: {base}")
    head = f"lookahead:{args.lookahead:g},price={price:g}"
    teachers = {name: f"{head}{TEACHERS[name].format(k=args.futures)}:{base}"
                for name in chosen}
    students, fits = {}, {}
    for name, spec in teachers.items():
        _say(f"DAgger from the {name} limit {spec}: {args.rounds} rounds of {args.steps} "
             f"steps on {args.teams} teams")
        env = TriggerVecEnv(tasks, teams=args.teams, seed=args.seed)
        model = training.build_model(cfg, VecMonitor(env), work)
        fits[name] = training.warm_start(model, env, spec, args.steps, args.seed,
                                         rounds=args.rounds,
                                         log=lambda line: _say("  " + line))
        path = work / f"student_{name}.zip"
        save_model_atomic(model, path, meta=training.policy_meta(cfg, price, tasks))
        students[name] = LearnedTrigger(path)
        _say(f"  agreement {fits[name]['accuracy']:.4f} (the base rule's "
             f"{fits[name]['base_accuracy']:.4f}); sends "
             f"{fits[name]['predicted_send_fraction']:.4f} of the checks "
             f"(teacher {fits[name]['send_fraction']:.4f})")
    _say(f"held-out: the base rule and the students on {args.episodes} episodes")
    stats = evaluate_many(sc, [parse_policy(base), *students.values()],
                          episodes=args.episodes, seed=training.EVAL_SEED)
    rows = {"base rule": figures(stats[0], price, ell)}
    for name, s in zip(students, stats[1:], strict=True):
        rows[f"student ({name})"] = figures(s, price, ell)
    if args.teacher_episodes > 0:
        for name, spec in teachers.items():
            _say(f"held-out: the {name} limit itself on {args.teacher_episodes} episodes")
            (s,) = evaluate_many(sc, [parse_policy(spec)], episodes=args.teacher_episodes,
                                 seed=training.EVAL_SEED)
            rows[f"teacher ({name})"] = figures(s, price, ell)
    print(f"\n{sc.name}, λ = {price:g}, base {base}; held-out episodes: {args.episodes} "
          f"(teachers: their first {args.teacher_episodes}); dJ: paired mean difference to "
          "the base rule on the same episodes, 95 % bootstrap interval")
    for name, f in rows.items():
        print(_row(name, f, None if name == "base rule" else rows["base rule"]))
    for name, fit in fits.items():
        print(f"agreement with the {name} teacher (DAgger data, {args.rounds} rounds): "
              f"{fit['accuracy']:.4f} (the base rule's on the same states "
              f"{fit['base_accuracy']:.4f}); student sends "
              f"{fit['predicted_send_fraction']:.4f} of the checks, teacher "
              f"{fit['send_fraction']:.4f}")
    if any(not math.isfinite(f["J"]) for f in rows.values()):
        print("note: a non-finite J_λ (a diverged episode)")
    _say(f"done (work folder {work})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
