"""What the ``acks`` limit does differently from its base rule on ``bursty-team``: a tally.

A script, not a test. It runs the base rule (``--base``, the best rule at λ = 1e-4 by
default) and the ``acks`` limit over it (``lookahead:H,price=λ,futures=K,links=acks:BASE``)
on the same episodes, each on its own trajectory, and splits every follower broadcast in two
kinds:

* after a broadcast that some listener missed (the sender's acknowledgement share below 1):
  how many checks after it (the rule's retries wait exactly ``R``);
* the others: at what sampling error, in units of the rule's threshold Δ (the rule sends at
  about 1·Δ).

    python studies/acks_decisions.py                 # 2 episodes of 5 s: ~220 CPU-s
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from etc_envs.baselines.spec import parse_policy  # noqa: E402
from etc_envs.scenarios import make_scenario  # noqa: E402
from etc_envs.sim.rng import episode_seeds  # noqa: E402

BASE = "resend:0.000883883,8,share=0.840896,leader=2.76214e-05"


def run(sc, spec: str, seeds: list) -> dict[str, np.ndarray]:
    """Per check: each agent's send, sampling error, checks since and delivery of its last
    broadcast, ``(steps, B, n+1)`` each."""
    sim = sc.make_simulator(num_envs=len(seeds), seed=seeds, twin=True)
    policy = parse_policy(spec)
    if hasattr(policy, "reset"):
        policy.reset(sim)
    out: dict[str, list[np.ndarray]] = {"send": [], "error": [], "since": [], "delivery": []}
    for _ in range(sim.num_steps):
        out["error"].append(np.array(sim.sampling_error_norm()))
        out["since"].append(sim.steps[:, None] - sim.last_event_step)
        out["delivery"].append(np.array(sim.delivery))
        send = np.array(policy(sim), dtype=bool)
        out["send"].append(send)
        sim.step(send)
    return {k: np.array(v)[:, :, 1:] for k, v in out.items()}   # the followers


def main(argv: list[str] | None = None) -> int:
    """Run both policies and print the tally."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=BASE, help="the base rule (a resend SPEC)")
    ap.add_argument("--price", type=float, default=1e-4)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--horizon", type=float, default=5.0)
    ap.add_argument("--futures", type=int, default=4)
    ap.add_argument("--seed", type=int, default=123, help="the episodes' seed")
    args = ap.parse_args(argv)
    sc = make_scenario("bursty-team", horizon=args.horizon).with_links(hold="first_order")
    seeds = episode_seeds(args.seed, args.episodes)
    delta = parse_policy(args.base).delta
    limit = f"lookahead:0.1,price={args.price:g},futures={args.futures},links=acks:{args.base}"
    for name, spec in (("base rule", args.base), ("acks limit", limit)):
        r = run(sc, spec, seeds)
        send = r["send"]
        missed, other = send & (r["delivery"] < 1), send & (r["delivery"] >= 1)
        since, level = r["since"][missed], r["error"][other] / delta
        print(f"{name} ({spec}): {send.sum()} follower broadcasts in {args.episodes} "
              f"episodes of {args.horizon:g} s")
        print(f"  after a broadcast some listener missed: {missed.sum()}, checks after it: "
              f"median {np.median(since):.0f}, quartiles {np.percentile(since, 25):.0f}-"
              f"{np.percentile(since, 75):.0f}")
        print(f"  the others: {other.sum()}, at error/Δ median {np.median(level):.2f}, "
              f"quartiles {np.percentile(level, 25):.2f}-{np.percentile(level, 75):.2f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
