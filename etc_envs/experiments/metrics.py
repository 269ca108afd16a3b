"""Rollouts of a trigger policy on the batched core, and the figures computed from them.

:func:`rollout` runs ``B`` episodes at once and records ``‖δ(t)‖``, the send masks and
(optionally) positions; :meth:`EvalResult.from_rollout` turns a rollout into the figures of
``python -m etc_envs evaluate`` (:meth:`EvalResult.to_json` is its JSON, whose keys are a
public contract); :func:`evaluate` does both.
:func:`pareto_mask` and :func:`interpolate_rate` (which read Pareto fronts) now live in
:mod:`etc_envs.experiments.fronts`; the names here stay for compatibility.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines.triggers import stack_policies
from etc_envs.checks import UsageError, check_memory, integer
from etc_envs.experiments.fronts import interpolate_rate, pareto_mask
from etc_envs.experiments.stats import bootstrap_ci
from etc_envs.reward import Reward
from etc_envs.scenarios import Scenario
from etc_envs.sim.core import MESSAGE_KEYS, Simulator, StepResult
from etc_envs.sim.rng import episode_seeds

__all__ = ["Rollout", "EvalResult", "rollout", "summarize", "evaluate", "inter_event_times",
           "floats_per_broadcast",
           "pareto_mask", "interpolate_rate", "per_episode", "CI_KEYS", "rollout_stats",
           "trapezoid_area", "time_average",
           "evaluate_many", "evaluate_each", "bind"]

Policy = Callable[[Simulator], np.ndarray]


@dataclass
class Rollout:
    """One batched rollout of ``B`` episodes of ``T`` steps.

    Attributes:
        t: sample times ``(T+1,)`` from 0 to the horizon.
        disagreement: ``‖δ(t)‖_F``, ``(B, T+1)``.
        sent: send masks per step, ``(B, T, n+1)`` (column 0: leader; forced included).
        forced: broadcasts forced by the safety cap, ``(B, T, n+1)``.
        returns: team return per episode with the rollout's price, ``(B,)``.
        positions: physical follower points ``(B, T+1, n, 2)`` or ``None``.
        leader: leader positions ``(B, T+1, 2)`` or ``None``.
        initial_disagreement: ``‖δ(0)‖`` per episode, ``(B,)``.
        max_follower_speed: largest commanded follower speed per episode, ``(B,)``.
        min_inter_event: shortest inter-event time per episode and agent, ``(B, n+1)``.
        max_hold_ratio: largest ``‖e_i‖/g(t)`` of an agent that held, per episode, ``(B,)``.
        dt: step (s). price: λ used for ``returns``.
        messages: total ``messages_sent``/``_dropped``/``_delivered`` over the episodes
            (one message per broadcast and listening edge), or ``None``.
        comm_error: ``‖X(t) − X_ideal(t)‖_F`` against the ideal-communication twin,
            ``(B, T+1)``, or ``None`` for a simulator without the twin.
        ideal_disagreement: the twin's ``‖δ_ideal(t)‖_F``, ``(B, T+1)``, or ``None``.
        diverged: episodes the core flagged as diverged, ``(B,)`` bool, or ``None``.
        floats_per_broadcast: the numbers one broadcast carries
            (:func:`floats_per_broadcast`).
    """

    t: np.ndarray
    disagreement: np.ndarray
    sent: np.ndarray
    forced: np.ndarray
    returns: np.ndarray
    positions: np.ndarray | None
    leader: np.ndarray | None
    initial_disagreement: np.ndarray
    max_follower_speed: np.ndarray
    min_inter_event: np.ndarray
    max_hold_ratio: np.ndarray
    dt: float
    price: float
    messages: dict[str, int] | None = None
    comm_error: np.ndarray | None = None
    ideal_disagreement: np.ndarray | None = None
    diverged: np.ndarray | None = None
    floats_per_broadcast: int = 2
    #: per-episode message counts ``(B,)`` behind ``messages`` (for :meth:`block`)
    messages_per_episode: dict[str, np.ndarray] | None = None

    @property
    def horizon(self) -> float:
        """Episode length (s)."""
        return float(self.t[-1])

    def block(self, k: int, size: int, price: float | None = None) -> Rollout:
        """Episodes ``k·size … (k+1)·size − 1`` as a rollout of their own.

        A stacked evaluation (:func:`evaluate_each`) runs several policies as blocks of one
        batch; each block is then the rollout that policy alone would have given.
        ``price``: the block's λ (its ``returns`` were computed with it).
        """
        rows = slice(k * size, (k + 1) * size)

        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[rows]

        per = (None if self.messages_per_episode is None else
               {key: v[rows] for key, v in self.messages_per_episode.items()})
        return dataclasses.replace(
            self, disagreement=self.disagreement[rows], sent=self.sent[rows],
            forced=self.forced[rows], returns=self.returns[rows],
            positions=cut(self.positions), leader=cut(self.leader),
            initial_disagreement=self.initial_disagreement[rows],
            max_follower_speed=self.max_follower_speed[rows],
            min_inter_event=self.min_inter_event[rows],
            max_hold_ratio=self.max_hold_ratio[rows],
            price=self.price if price is None else float(price),
            messages=None if per is None else {key: int(v.sum()) for key, v in per.items()},
            messages_per_episode=per, comm_error=cut(self.comm_error),
            ideal_disagreement=cut(self.ideal_disagreement), diverged=cut(self.diverged))


def floats_per_broadcast(sim: Simulator) -> int:
    """How many numbers one broadcast carries on ``sim``: the payload of a message.

    A position (2); with the first-order hold also the velocity receivers extrapolate with
    (2 more); with leader-velocity feed-forward also the sender's leader-velocity estimate
    (2 more; the leader sends its own velocity).
    """
    return 2 + 2 * bool(sim.first_order) + 2 * bool(sim.feedforward)


def _steps(sim: Simulator, policy: Policy, progress: bool) -> Iterator[StepResult]:
    """Reset the policy, then step the simulator to its horizon under it, yielding results.

    Floating-point warnings are off while it steps: a diverging episode overflows (the
    core flags it, ``diverged``) and must not flood stderr.
    """
    if hasattr(policy, "reset"):
        policy.reset(sim)
    iterator: Iterable[int] = range(sim.num_steps)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="simulating", unit="step", leave=False)
    for _ in iterator:
        with np.errstate(all="ignore"):
            result = sim.step(policy(sim))
        yield result


def rollout(sim: Simulator, policy: Policy, *, price: float = 0.01,
            record_positions: bool = False, progress: bool = False,
            on_step: Callable[[Simulator, int, StepResult | None], None] | None = None,
            block_prices: Sequence[float] | None = None) -> Rollout:
    """Run the simulator's ``B`` episodes from their current (freshly reset) state to the horizon.

    Args:
        sim: a reset simulator.
        policy: ``policy(sim) -> (B, n+1)`` send mask; its ``reset(sim)`` is called if present.
        price: λ for the recorded team return.
        record_positions: also record follower and leader positions (for trajectory plots).
        progress: show a tqdm progress bar.
        on_step: called as ``on_step(sim, k, result)`` after reset (``k = 0``,
            ``result=None``) and after each step ``k`` (e.g. a
            :class:`~etc_envs.experiments.figures.FrameRecorder`).
        block_prices: the batch is ``len(block_prices)`` equal blocks (a stacked
            evaluation) and block ``k``'s returns are at λ ``block_prices[k]`` (``price`` is
            then unused).
    """
    steps, b, n1 = sim.num_steps, sim.num_envs, sim.n + 1
    prices = [float(price)] if block_prices is None else [float(q) for q in block_prices]
    if not prices or b % len(prices):
        raise UsageError(f"{b} episodes are not {len(prices)} equal blocks")
    rewards = {q: Reward(price=q) for q in prices}   # validates λ
    size = b // len(prices)
    rows_of = {q: np.repeat(np.array(prices) == q, size) for q in rewards}
    dis = np.empty((b, steps + 1))
    sent = np.zeros((b, steps, n1), dtype=bool)
    forced = np.zeros((b, steps, n1), dtype=bool)
    returns = np.zeros(b)
    pos = np.empty((b, steps + 1, sim.n, 2)) if record_positions else None
    lead = np.empty((b, steps + 1, 2)) if record_positions else None
    dis[:, 0] = sim.disagreement()
    comm = ideal = None
    if sim.twin:
        comm, ideal = np.empty((b, steps + 1)), np.empty((b, steps + 1))
        comm[:, 0], ideal[:, 0] = sim.comm_error(), sim.ideal_disagreement()
    if pos is not None and lead is not None:
        pos[:, 0], lead[:, 0] = sim.positions(), sim.leader_position()
    if on_step is not None:
        on_step(sim, 0, None)
    for k, result in enumerate(_steps(sim, policy, progress)):
        if on_step is not None:
            on_step(sim, k + 1, result)
        dis[:, k + 1] = result.disagreement
        sent[:, k], forced[:, k] = result.sent, result.forced
        if len(rewards) == 1:
            returns += next(iter(rewards.values())).compute(sim, result)[:, 0]
        else:
            for q, reward in rewards.items():
                rows = rows_of[q]
                returns[rows] += reward.compute(sim, result)[rows, 0]
        if comm is not None and ideal is not None:
            comm[:, k + 1], ideal[:, k + 1] = result.comm_error, result.ideal_disagreement
        if pos is not None and lead is not None:
            pos[:, k + 1], lead[:, k + 1] = sim.positions(), sim.leader_position()
    t = np.arange(steps + 1) * sim.dt
    return Rollout(t=t, disagreement=dis, sent=sent, forced=forced, returns=returns,
                   positions=pos, leader=lead,
                   initial_disagreement=sim.initial_disagreement.copy(),
                   max_follower_speed=sim.max_follower_speed.copy(),
                   min_inter_event=sim.min_inter_event.copy(),
                   max_hold_ratio=sim.max_hold_ratio.copy(), dt=sim.dt, price=prices[0],
                   messages={key: int(getattr(sim, key).sum()) for key in MESSAGE_KEYS},
                   comm_error=comm, ideal_disagreement=ideal, diverged=sim.diverged.copy(),
                   floats_per_broadcast=floats_per_broadcast(sim),
                   messages_per_episode={key: np.array(getattr(sim, key))
                                         for key in MESSAGE_KEYS})


def rollout_bytes(scenario: Scenario, num_envs: int, *, twin: bool = True,
                  record_positions: bool = False) -> int:
    """The memory :func:`rollout` of ``num_envs`` episodes of ``scenario`` needs (estimate).

    The simulator (:meth:`~etc_envs.scenarios.Scenario.batch_bytes`) and the per-step
    records: ``‖δ‖`` (and the twin's two series), the send and forced masks, and positions
    when recorded.
    """
    b, steps, n1 = int(num_envs), scenario.params.num_steps, scenario.topology.n + 1
    per_env = (steps + 1) * 8 * (3 if twin else 1) + 2 * steps * n1
    if record_positions:
        per_env += (steps + 1) * n1 * 2 * 8   # followers' and leader's (x, y)
    return scenario.batch_bytes(b, twin=twin) + b * per_env


def inter_event_times(sent: np.ndarray, dt: float) -> list[np.ndarray]:
    """Inter-event times per agent from one episode's send masks ``(T, n+1)``.

    Times between consecutive broadcasts made in steps (the reset broadcast is not counted),
    as the core's ``min_inter_event`` does.
    """
    return [np.diff(np.flatnonzero(col)) * dt for col in np.asarray(sent, dtype=bool).T]


def valid_bound_curves(scenario: Scenario, ro: Rollout,
                       threshold: ExponentialThreshold | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Paper and valid bounds ``(B, T+1)`` for each episode of a rollout.

    The valid bound adds the overshoot of a trigger checked every ``dt``: the largest
    distance any agent moved in one step (followers: recorded command speed; leader:
    ``c_r``). A diverged episode's curves are NaN. ``threshold`` is the theorem's ``g``
    (default: the scenario's).
    """
    paper, valid = [], []
    diverged = (ro.diverged if ro.diverged is not None
                else np.zeros(ro.initial_disagreement.shape, bool))   # one flag per episode
    for d0, vmax, gone in zip(ro.initial_disagreement, ro.max_follower_speed, diverged,
                              strict=True):
        overshoot = max(float(vmax), scenario.c_r) * ro.dt
        if gone or not (np.isfinite(overshoot) and np.isfinite(d0)):
            # a diverged episode has no bound (its speeds are not finite); NaN never counts
            # as a violation, and diverged_episodes reports it
            nan = np.full(ro.t.shape, np.nan)
            paper.append(nan)
            valid.append(nan)
            continue
        p, v = scenario.bounds(ro.t, float(d0), overshoot=overshoot, threshold=threshold)
        paper.append(p)
        valid.append(v)
    return np.asarray(paper), np.asarray(valid)


@dataclass(frozen=True)
class EvalResult(Mapping[str, Any]):
    """The figures of one policy's evaluation: what ``python -m etc_envs evaluate`` reports.

    Built by one function, :meth:`from_rollout`; :meth:`to_json` is the ``evaluate --json``
    object (its keys are a public contract, pinned by a test). It is also a read-only
    mapping of those keys (``result["comm_error"]``, ``dict(result)``), so code written
    against the JSON reads it unchanged; attribute access is typed (``result.comm_error``;
    ``return`` is :attr:`return_`).

    ``mean_disagreement`` is the time average of ``‖δ(t)‖_F`` averaged over episodes;
    ``events_per_agent_per_s`` counts all broadcasts, leader included, over ``(n+1)·T`` per
    episode, and ``payload_per_agent_per_s`` the numbers they carried (each broadcast
    ``floats_per_broadcast`` of them: 2 for a position, 4 with the first-order hold's velocity,
    2 more with a feed-forward estimate); ``bound_violations`` counts samples where ``‖δ‖``
    exceeds the valid bound of the scenario's paper trigger. That bound is a theorem only when
    every agent that held had ``‖e_i‖ < g(t)`` (``threshold_respected``: true for the paper
    trigger and stricter ones); its overshoot term uses the run's own largest speed, so for a
    run that diverges it grows with the run and ``bound_violations`` cannot flag the divergence:
    look at ``finite`` and ``final_disagreement``. ``messages_sent``/``_dropped``/``_delivered``
    total the radio messages over all episodes (``None`` for a rollout that did not record
    them); the bound assumes ideal links, so it is not a theorem with loss or delay (``loss``,
    ``delay``). ``capacity`` and ``contention`` describe the shared channel (both ``None``
    without one, the paper's broadcast medium).

    With the ideal-communication twin (``evaluate`` always runs it): ``comm_error`` is the time
    average of ``‖X(t) − X_ideal(t)‖_F`` (0 for ``always`` on ideal links; the metric the
    benchmark compares triggers on), ``ideal_disagreement`` the twin's mean ``‖δ‖`` and
    ``excess_disagreement`` the paired difference ``mean_disagreement − ideal_disagreement``,
    each averaged over episodes (``None``, and left out of the JSON, without the twin:
    :attr:`twin` says whether it ran). ``diverged_episodes`` counts episodes the core flagged
    (non-finite or ``‖δ‖ > DIVERGENCE_LIMIT``·ℓ). ``ci95`` holds 95 % bootstrap intervals over
    episodes of ``mean_disagreement``, ``comm_error`` and ``events_per_agent_per_s`` (``None``
    for one episode; every entry is ``None`` when an episode diverged), and ``per_episode`` the
    per-episode values they come from (:func:`per_episode`, the one integrator). A top-level
    figure that is not a finite number is ``None`` and named in ``non_finite``; ``per_episode``
    keeps the raw values (NaN or ±inf where an episode diverged), which strict JSON writers turn
    into ``null``. ``safety_bound_violations`` and ``safety_threshold`` exist only for a run
    under a safety cap, ``seed`` and ``policy`` only where the caller gave them.
    """

    scenario: str
    episodes: int
    horizon: float
    dt: float
    units: str
    n_followers: int
    mean_disagreement: float | None
    final_disagreement: float | None
    events_total: int
    events_per_agent_per_s: float | None
    payload_per_agent_per_s: float | None
    floats_per_broadcast: int
    events_per_agent: list[int]
    forced_events: int
    min_inter_event_time: float | None
    bound_violations: int
    return_: float | None
    price: float | None
    threshold_respected: bool
    finite: bool
    messages_sent: int | None
    messages_dropped: int | None
    messages_delivered: int | None
    loss: float | None
    delay: int
    delay_mode: str
    hold: str
    capacity: int | None
    contention: str | None
    comm_error: float | None
    excess_disagreement: float | None
    ideal_disagreement: float | None
    diverged_episodes: int | None
    ci95: dict[str, Any] | None
    per_episode: dict[str, list[float]]
    non_finite: list[str]
    #: whether the ideal-communication twin ran (else its three figures are not in the JSON)
    twin: bool = True
    safety_bound_violations: int | None = None
    safety_threshold: float | None = None
    seed: int | None = None
    policy: str | None = None

    @classmethod
    def from_rollout(cls, scenario: Scenario, ro: Rollout, *, policy: str | None = None,
                     seed: int | None = None, safety_threshold: float | None = None
                     ) -> EvalResult:
        """The one builder: a rollout's figures (with the twin's, where it ran).

        Args:
            scenario: the scenario the rollout ran (its links, units and bounds).
            ro: the rollout.
            policy: the policy's spec, reported as ``policy``.
            seed: the episodes' seed, reported as ``seed``.
            safety_threshold: the broadcast cap the rollout ran under: the result then also
                has ``safety_bound_violations``, the samples where ``‖δ‖`` exceeds the valid
                bound of the paper's theorem with ``g ≡ safety_threshold`` (a theorem for
                every policy under the cap, on ideal links), and ``safety_threshold``.
        """
        with np.errstate(all="ignore"):   # diverged episodes: inf and NaN are expected here
            values = _figures(scenario, ro)
            if safety_threshold is not None:
                # the cap makes the theorem's hypothesis hold with g ≡ X for ANY policy: at
                # every check an agent with ‖e_i‖ ≥ X broadcasts; the valid bound's overshoot
                # covers a step
                cap = ExponentialThreshold(float(safety_threshold), 0.0, 0.0)
                _, valid = valid_bound_curves(scenario, ro, threshold=cap)
                values["safety_bound_violations"] = int(
                    (ro.disagreement > valid * (1 + 1e-9)).sum())
                values["safety_threshold"] = float(safety_threshold)
        # the one rule for figures that are not numbers: None, named in non_finite
        bad = sorted(k for k, v in values.items() if isinstance(v, float) and not math.isfinite(v))
        values.update(dict.fromkeys(bad, None), non_finite=bad,
                      seed=None if seed is None else int(seed), policy=policy)
        return cls(**values)

    def to_json(self) -> dict[str, Any]:
        """The ``evaluate --json`` object: every contract key, in the order it is written."""
        return dict(self._json)

    @functools.cached_property
    def _json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "twin" or (f.name in _TWIN and not self.twin) or (
                    value is None and f.name in _ONLY_WHEN_SET):
                continue
            out[_JSON_NAMES.get(f.name, f.name)] = value
        return out

    def __getitem__(self, key: str) -> Any:  # noqa: ANN401 (the JSON value of that key)
        return self._json[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._json)

    def __len__(self) -> int:
        return len(self._json)


#: Field names that are not their JSON key (``return`` is a Python keyword).
_JSON_NAMES = {"return_": "return"}
#: The twin's figures: in the JSON where the twin ran (``None`` there if not finite).
_TWIN = ("comm_error", "excess_disagreement", "ideal_disagreement")
#: Keys the JSON has only where they were computed or given (the cap's, the caller's).
_ONLY_WHEN_SET = frozenset({"safety_bound_violations", "safety_threshold", "seed", "policy"})


def summarize(scenario: Scenario, ro: Rollout) -> EvalResult:
    """The figures of a rollout, as :meth:`EvalResult.from_rollout` builds them."""
    return EvalResult.from_rollout(scenario, ro)


def _figures(scenario: Scenario, ro: Rollout) -> dict[str, Any]:
    """The rollout's figures, by :class:`EvalResult` field (before the non-finite rule)."""
    b, _, n1 = ro.sent.shape
    horizon = ro.horizon
    per = per_episode(ro)
    mean_dis = per["mean_disagreement"]
    events = ro.sent.sum(axis=(0, 1))
    min_iet = float(ro.min_inter_event.min())
    _, valid = valid_bound_curves(scenario, ro)
    violations = int((ro.disagreement > valid * (1 + 1e-9)).sum())
    finite = np.isfinite(ro.disagreement).all()
    has_twin = "comm_error" in per
    diverged = ro.diverged is not None and bool(ro.diverged.any())
    ci95 = None if b < 2 else {key: None if diverged else bootstrap_ci(per[key])
                               for key in CI_KEYS if key in per}
    per_json = {key: [float(v) for v in values] for key, values in per.items()}
    return {
        "scenario": scenario.name,
        "episodes": int(b),
        "horizon": horizon,
        "dt": ro.dt,
        "units": scenario.units,
        "n_followers": int(n1 - 1),
        "mean_disagreement": float(mean_dis.mean()),
        "final_disagreement": float(ro.disagreement[:, -1].mean()),
        "events_total": int(events.sum()),
        "events_per_agent_per_s": float(events.sum() / (n1 * horizon * b)),
        "payload_per_agent_per_s": float(per["payload_per_agent_per_s"].mean()),
        "floats_per_broadcast": ro.floats_per_broadcast,
        "events_per_agent": [int(e) for e in events],
        "forced_events": int(ro.forced.sum()),
        "min_inter_event_time": min_iet if np.isfinite(min_iet) else None,
        "bound_violations": violations,
        "return_": float(ro.returns.mean()),
        "price": ro.price,
        "threshold_respected": bool((ro.max_hold_ratio < 1.0).all()),
        "finite": bool(finite),
        **{key: (None if ro.messages is None else ro.messages[key]) for key in MESSAGE_KEYS},
        "loss": scenario.loss,
        "delay": scenario.delay,
        "delay_mode": scenario.delay_mode,
        "hold": scenario.hold,
        "capacity": scenario.params.links.capacity,
        "contention": (None if scenario.params.links.capacity is None
                       else str(scenario.params.links.contention)),
        **{key: float(per[key].mean()) if has_twin else None for key in _TWIN},
        "diverged_episodes": None if ro.diverged is None else int(ro.diverged.sum()),
        "ci95": ci95,
        "per_episode": per_json,
        "twin": has_twin,
    }


#: Keys of the evaluate JSON's ``ci95`` object (95 % bootstrap intervals over episodes).
CI_KEYS = ("mean_disagreement", "comm_error", "events_per_agent_per_s")


def trapezoid_area(prev: Any, now: Any, dt: Any) -> Any:
    """The trapezoid rule's area over one step, ``dt·(prev + now)/2`` (arrays broadcast).

    The one integrator of the time averages (``mean_disagreement``, ``comm_error``,
    ``ideal_disagreement``): :func:`per_episode` sums it over a stored trajectory
    (:func:`time_average`) and :func:`rollout_stats` adds it up as the steps come, so the
    two agree to the order of the floating-point sums. Written as ``numpy.trapezoid``
    writes it (``d·(y₁ + y₀)/2``), so a sum of it over ``np.diff(t)`` is that function's
    result to the bit.
    """
    return dt * (now + prev) / 2.0


def time_average(values: np.ndarray, t: np.ndarray, horizon: float) -> np.ndarray:
    """``(1/T)·∫ values dt`` per row of a ``(B, K+1)`` trajectory sampled at ``t`` ``(K+1,)``.

    The sum over the steps of :func:`trapezoid_area` (``numpy.trapezoid`` to the bit).
    """
    return trapezoid_area(values[:, :-1], values[:, 1:], np.diff(t)).sum(axis=1) / horizon


def per_episode(ro: Rollout) -> dict[str, np.ndarray]:
    """Per-episode figures of a rollout, each ``(B,)``.

    ``mean_disagreement`` and (with the twin) ``comm_error`` and ``ideal_disagreement`` are
    time averages with the trapezoid rule over the recorded samples; ``excess_disagreement``
    is ``mean_disagreement − ideal_disagreement`` (paired: the same episode);
    ``events_per_agent_per_s`` counts every broadcast, leader included, over ``(n+1)·T``, and
    ``payload_per_agent_per_s`` the numbers they carried (:func:`floats_per_broadcast`);
    ``forced_events`` counts the broadcasts the safety cap forced and ``diverged`` is 1 for
    an episode the core flagged (when the rollout recorded it).
    """
    horizon = ro.horizon
    b, _, n1 = ro.sent.shape
    out = {"mean_disagreement": time_average(ro.disagreement, ro.t, horizon),
           "events_per_agent_per_s": ro.sent.sum(axis=(1, 2)) / (n1 * horizon)}
    out["payload_per_agent_per_s"] = out["events_per_agent_per_s"] * ro.floats_per_broadcast
    if ro.comm_error is not None and ro.ideal_disagreement is not None:
        out["comm_error"] = time_average(ro.comm_error, ro.t, horizon)
        out["ideal_disagreement"] = time_average(ro.ideal_disagreement, ro.t, horizon)
        out["excess_disagreement"] = out["mean_disagreement"] - out["ideal_disagreement"]
    out["forced_events"] = ro.forced.sum(axis=(1, 2))
    if ro.diverged is not None:
        out["diverged"] = ro.diverged.astype(float)
    return out


def evaluate(scenario: Scenario, policy: Policy, *, episodes: int = 10, seed: int = 0,
             price: float = 0.01, safety_threshold: float | None = None,
             progress: bool = False) -> EvalResult:
    """Evaluate a trigger policy on ``episodes`` seeded episodes, all run as one batch.

    Args:
        scenario: the scenario.
        policy: ``policy(sim) -> (B, n+1)`` send mask; a policy with a ``hold`` attribute
            (:class:`etc_envs.baselines.Predictive`) runs on the scenario's links with that hold.
        episodes: number of episodes (the batch size).
        seed: seed of the episodes (initial states, random references, noise, losses):
            episode ``k`` has its own generator, spawned by index from ``SeedSequence(seed)``
            (:func:`~etc_envs.sim.rng.episode_seeds`), so it is the same episode whatever
            ``episodes`` is (nested held-out sets).
        price: λ for the reported ``return``.
        safety_threshold: broadcast cap forced by the core; the result then also has
            ``safety_bound_violations``, the samples where ``‖δ‖`` exceeds the valid bound of
            the paper's theorem with ``g ≡ safety_threshold`` (a theorem for every policy
            under the cap, on ideal links), and ``safety_threshold``.
        progress: show a progress bar.
    """
    return evaluate_each(scenario, [policy], episodes=episodes, seed=seed, prices=[price],
                         safety_threshold=safety_threshold, progress=progress)[0]


def evaluate_each(scenario: Scenario, policies: Sequence[Policy], *, episodes: int = 10,
                  seed: int = 0, prices: Sequence[float] | None = None,
                  safety_threshold: float | None = None, max_batch: int = 2048,
                  progress: bool = False) -> list[EvalResult]:
    """:func:`evaluate` of each policy on the same episodes, the stackable ones as one batch.

    Policies that stack (every analytic family, learned policies of one hold, lookaheads of
    one ``H``: the groups of :func:`evaluate_many`) run as the blocks of one batch of
    repeated episodes, in chunks of at most ``max_batch`` environments; each block's
    rollout (:meth:`Rollout.block`) gives that policy's :func:`evaluate` result (equal to
    its own run to 1e-12: the batch's arithmetic may differ by rounding). A lone policy runs
    exactly as :func:`evaluate` runs it.

    Args:
        scenario: the scenario.
        policies: the policies.
        episodes: episodes per policy.
        seed: seed of the episodes (the same for every policy: paired).
        prices: λ of each policy's ``return`` (default: 0.01 each).
        safety_threshold: the broadcast cap of every policy (see :func:`evaluate`).
        max_batch: most environments in one batch.
        progress: a progress bar per batch.
    """
    episodes = integer(episodes, "episodes", minimum=1)   # 2.5 or True is not a count
    prices = [0.01] * len(policies) if prices is None else [float(q) for q in prices]
    if len(prices) != len(policies):
        raise UsageError(f"{len(policies)} policies but {len(prices)} prices")
    pairs = [bind(pol, scenario) for pol in policies]
    bound = [pol for pol, _ in pairs]
    out: list[EvalResult | None] = [None] * len(bound)
    seeds: list[np.random.SeedSequence] | None = None   # drawn once a memory check passed
    for key, chunk in _stacked_jobs(bound, episodes, max_batch):
        pols = [bound[k] for k in chunk]
        sc = pairs[chunk[0]][1]   # a batch's policies share one hold (its group key)
        check_memory(rollout_bytes(sc, len(chunk) * episodes),
                     f"evaluating {episodes} episodes of {scenario.name} at once"
                     + (f" for each of {len(chunk)} policies" if len(chunk) > 1 else ""))
        if seeds is None:
            seeds = episode_seeds(seed, episodes)
        if key[0] == "single":
            policy, repeats = pols[0], 1
        else:
            policy, repeats = stack_policies(pols, episodes), len(pols)
        sim = sc.make_simulator(num_envs=repeats * episodes, seed=seeds,
                                safety_threshold=safety_threshold, twin=True, repeats=repeats)
        ro = rollout(sim, policy, price=prices[chunk[0]], progress=progress,
                     block_prices=[prices[k] for k in chunk] if repeats > 1 else None)
        for j, k in enumerate(chunk):
            block = ro if repeats == 1 else ro.block(j, episodes, prices[k])
            out[k] = EvalResult.from_rollout(
                sc, block, policy=getattr(bound[k], "spec", repr(bound[k])), seed=seed,
                safety_threshold=safety_threshold)
    return out  # type: ignore[return-value]


def _stacked_jobs(policies: Sequence[Policy], episodes: int, max_batch: int
                  ) -> list[tuple[tuple[Any, ...], list[int]]]:
    """The batches of a paired evaluation: ``(group key, policy indices)`` per batch.

    Policies of one stackable group (``stack_key()``, else class and hold) share a batch,
    at most ``max_batch // episodes`` of them; any other policy runs alone
    (``("single", k)``).
    """
    groups: dict[tuple[Any, ...], list[int]] = {}
    for k, pol in enumerate(policies):
        if not getattr(pol, "stackable", False):
            key: tuple[Any, ...] = ("single", k)
        elif hasattr(pol, "stack_key"):   # a lookahead or a learned policy
            key = pol.stack_key()
        else:
            key = (type(pol), getattr(pol, "hold", None))
        groups.setdefault(key, []).append(k)
    per_chunk = max(1, max_batch // episodes)
    return [(key, members[start:start + per_chunk]) for key, members in groups.items()
            for start in range(0, len(members), per_chunk)]


def bind(policy: Policy, scenario: Scenario, *, base: Any = None
         ) -> tuple[Policy, Scenario]:
    """``(policy.for_scenario(scenario), scenario on that policy's hold)``.

    A learned threshold policy binds its base rule for the scenario (``base``, a learned
    threshold policy's ``--base``, in place of its own); a policy without ``for_scenario``
    comes back as it is (a ``base`` for it is a ``TypeError``). A learned policy carries the
    hold it was trained on (a threshold policy its base rule's): the scenario comes back on
    that hold (``with_links(hold=...)``) where it differs, else as it is, as does a policy
    with no hold of its own.
    """
    for_scenario = getattr(policy, "for_scenario", None)
    if for_scenario is None and base is not None:
        raise TypeError(f"base applies to a learned threshold policy, not {policy!r}")
    if for_scenario is not None:
        policy = for_scenario(scenario) if base is None else for_scenario(scenario, base=base)
    hold = getattr(policy, "hold", None)
    if hold and scenario.hold != hold:
        scenario = scenario.with_links(hold=hold)
    return policy, scenario


def rollout_stats(sim: Simulator, policy: Policy, *, progress: bool = False
                  ) -> dict[str, np.ndarray]:
    """Run a reset simulator to the horizon keeping only per-episode figures, each ``(B,)``.

    The same figures as :func:`per_episode` of a :func:`rollout` (trapezoid time averages,
    so equal to them up to the order of the floating-point sums), plus ``forced`` events and
    ``diverged``, in memory that does not grow with the horizon.
    """
    b, n1 = sim.num_envs, sim.n + 1
    dt, horizon = sim.dt, sim.num_steps * sim.dt
    acc = {"mean_disagreement": np.zeros(b)}
    last = {"mean_disagreement": sim.disagreement()}
    if sim.twin:
        acc["comm_error"], acc["ideal_disagreement"] = np.zeros(b), np.zeros(b)
        last["comm_error"], last["ideal_disagreement"] = (sim.comm_error(),
                                                          sim.ideal_disagreement())
    events = np.zeros(b, dtype=np.int64)
    forced = np.zeros(b, dtype=np.int64)
    for result in _steps(sim, policy, progress):
        events += result.sent.sum(axis=1)
        forced += result.forced.sum(axis=1)
        now = {"mean_disagreement": result.disagreement}
        if sim.twin:
            now["comm_error"] = result.comm_error
            now["ideal_disagreement"] = result.ideal_disagreement
        for key, value in now.items():
            acc[key] += trapezoid_area(last[key], value, dt)
            last[key] = value.copy()
    out = {key: value / horizon for key, value in acc.items()}
    out["events_per_agent_per_s"] = events / (n1 * horizon)
    out["payload_per_agent_per_s"] = out["events_per_agent_per_s"] * floats_per_broadcast(sim)
    if sim.twin:
        out["excess_disagreement"] = out["mean_disagreement"] - out["ideal_disagreement"]
    out["forced_events"] = forced
    out["diverged"] = sim.diverged.copy()
    return out


def evaluate_many(scenario: Scenario, policies: list, *, episodes: int, seed: int,
                  safety_threshold: float | None = None, max_batch: int = 2048,
                  progress: bool = False) -> list[dict[str, np.ndarray]]:
    """Per-episode figures of many trigger policies on the same seeded episodes (paired).

    Policies of one stackable class (every analytic family, :func:`etc_envs.baselines.triggers.
    stack_policies`) run together as one batch of ``len(group)·episodes`` environments
    made of repeated episodes (``Simulator(repeats=...)``), in chunks of at most
    ``max_batch`` environments; any other policy (a learned one) runs alone. Episode ``e``
    is the same for every policy and is the episode ``e`` of ``evaluate(scenario, policy,
    episodes=episodes, seed=seed)``. The ideal-communication twin runs throughout.

    Returns:
        One :func:`rollout_stats` dict per policy, in the order given.
    """
    episodes = int(episodes)
    largest = max(episodes, min(max_batch, len(policies) * episodes))   # envs in one batch
    check_memory(scenario.batch_bytes(largest, twin=True),
                 f"evaluating {episodes} episodes of {scenario.name} per policy")
    out: list[dict[str, np.ndarray] | None] = [None] * len(policies)
    pairs = [bind(pol, scenario) for pol in policies]
    policies = [pol for pol, _ in pairs]
    seeds = episode_seeds(seed, episodes)
    jobs: Iterable[tuple[tuple[Any, ...], list[int]]] = _stacked_jobs(policies, episodes,
                                                                       max_batch)
    if progress:
        from tqdm.auto import tqdm

        jobs = tqdm(jobs, desc=f"policies on {scenario.name}", unit="batch", leave=False)
    for key, chunk in jobs:
        pols = [policies[k] for k in chunk]
        sc = pairs[chunk[0]][1]   # a batch's policies share one hold (its group key)
        if key[0] == "single":
            policy, repeats = pols[0], 1
        else:
            policy, repeats = stack_policies(pols, episodes), len(pols)
        sim = sc.make_simulator(num_envs=repeats * episodes, seed=seeds,
                                safety_threshold=safety_threshold, twin=True,
                                repeats=repeats)
        stats = rollout_stats(sim, policy)
        for j, k in enumerate(chunk):
            rows = slice(j * episodes, (j + 1) * episodes)
            out[k] = {name: values[rows] for name, values in stats.items()}
    return out  # type: ignore[return-value]
