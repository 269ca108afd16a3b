"""studies/mappo_room.py's pieces: the actor starts at the base rule, scaled rules are actions.

Needs the ``benchmarl`` extra (the script's own venv, ``.ci/benchmarl``); skipped without it,
as ``tests/envs/test_benchmarl.py`` is, unless ``ETC_ENVS_REQUIRE_BENCHMARL=1``.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest
from paths import ROOT

import etc_envs.integrations.benchmarl  # noqa: F401, I001  (first, as test_benchmarl.py)

if os.environ.get("ETC_ENVS_REQUIRE_BENCHMARL") == "1":
    import benchmarl  # noqa: F401
else:
    pytest.importorskip("benchmarl")

import torch  # noqa: E402

from etc_envs.baselines import parse_policy  # noqa: E402
from etc_envs.experiments.metrics import evaluate_many  # noqa: E402
from etc_envs.integrations.benchmarl import SHARED_GROUP, make_experiment  # noqa: E402
from etc_envs.task import TaskSpec  # noqa: E402

_SPEC = importlib.util.spec_from_file_location("mappo_room", ROOT / "studies" / "mappo_room.py")
mappo_room = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(mappo_room)

HORIZON = 0.5   # 100 steps of noisy-sensing


def _task() -> TaskSpec:
    return TaskSpec.from_kwargs("noisy-sensing", horizon=HORIZON, action="threshold",
                                base=parse_policy(mappo_room.BASE).rule(), price=1e-4,
                                objective="fidelity")


def test_the_actor_starts_at_the_base_rule(tmp_path):
    torch.set_num_threads(1)
    task = _task()
    kwargs = {"action": "threshold", "base": task.base, "price": 1e-4, "objective": "fidelity"}
    exp = make_experiment("mappo", scenario="noisy-sensing", horizon=HORIZON,
                          env_kwargs=kwargs, max_frames=100, frames_per_batch=100,
                          minibatch_size=50, minibatch_iters=1, hidden=(16, 16),
                          save_folder=tmp_path)
    assert exp.losses[SHARED_GROUP].critic_network.in_keys == ["state"]
    actor = mappo_room.ActorTrigger(exp.policy, task, "untrained")
    evaluate_many(task.scenario, [actor], episodes=1, seed=3)
    assert actor.largest_action > 0   # a random output layer does not act 0
    actor.largest_action = 0.0

    mappo_room.start_at_base(exp, 0.3)

    zero, started = evaluate_many(task.scenario, [mappo_room.ZeroAction(task), actor],
                                  episodes=2, seed=3)
    assert actor.largest_action == 0.0   # what it saw after the zeroing (reset below)
    for key in ("events_per_agent_per_s", "comm_error"):
        np.testing.assert_array_equal(started[key], zero[key])
    obs = exp.test_env.reset()
    scale = exp.policy(obs)[SHARED_GROUP, "scale"]
    np.testing.assert_allclose(scale.detach().numpy(), 0.3, rtol=1e-6)
    # the loss trains the same parameters (shared storage): they are zero there too
    last = exp.algorithm.get_parameters(SHARED_GROUP)["loss_objective"][-2:]
    assert not any(bool(p.detach()[: p.shape[0] // 2].abs().sum()) for p in last)


@pytest.mark.parametrize(("scenario", "base"), [
    ("noisy-sensing", mappo_room.BASE),
    ("bursty-team", "resend:0.000883883,8,share=0.840896,leader=2.76214e-05"),
])
def test_a_scaled_spec_is_the_constant_action(scenario, base):
    task = TaskSpec.from_kwargs(scenario, horizon=HORIZON, action="threshold",
                                base=parse_policy(base).rule(), price=1e-4,
                                objective="fidelity")

    class Constant:
        def __init__(self, a: float) -> None:
            self.a, self.hold = a, task.hold

        def __call__(self, sim):
            return task.action.send_mask(sim, np.full((sim.num_envs, sim.n + 1), self.a))

    for a in (0.1, -0.2):
        spec = mappo_room.scaled_spec(base, task.action.range ** a)
        got, want = evaluate_many(task.scenario, [parse_policy(spec), Constant(a)],
                                  episodes=2, seed=5)
        for key in ("events_per_agent_per_s", "comm_error"):
            np.testing.assert_array_equal(got[key], want[key])
