"""The task layer on the simulator's state: observe (observation.py) and Reward (reward.py).

Moved out of tests/sim/test_core.py (issue 28, item 7: the tests mirror the layers); the small
simulator and the pinned Laplacian written out from the edge list are that file's helpers.
"""

from __future__ import annotations

import numpy as np
import pytest

from etc_envs.baselines import PaperETC
from etc_envs.experiments import metrics
from etc_envs.observation import OBS_CLIP, OBS_DIM, OBSERVATION_FEATURES, observe
from etc_envs.reward import Reward
from etc_envs.scenarios import make_scenario
from tests.sim.test_core import pinned_laplacian_from_edges, small_sim

# --------------------------------------------------------------------------- observation


def test_observe_shape_dtype_and_values():
    sim = small_sim()
    assert OBS_DIM == len(OBSERVATION_FEATURES) == 18
    rng = np.random.default_rng(0)
    for _ in range(5):
        sim.step(rng.uniform(size=(3, 6)) < 0.3)
    # big errors on some agents so that the clip is exercised
    sim.x_hat[0, 2] += 5.0
    obs = observe(sim)
    assert obs.shape == (3, 6, OBS_DIM) and obs.dtype == np.float32
    assert np.all(np.abs(obs) <= OBS_CLIP)
    g = 0.02 + 0.05 * np.exp(-0.8 * sim.t)  # (B,)
    e = np.concatenate([(sim.leader_hat - sim.leader_position())[:, None], sim.x_hat - sim.x],
                       axis=1)
    ratio = np.linalg.norm(e, axis=-1) / g[:, None]
    assert ratio[0, 3] > OBS_CLIP and obs[0, 3, 0] == pytest.approx(OBS_CLIP)
    np.testing.assert_allclose(obs[..., 0], np.minimum(ratio, OBS_CLIP), rtol=1e-5)
    np.testing.assert_allclose(obs[..., 3], np.broadcast_to((g / 0.07)[:, None], (3, 6)),
                               rtol=1e-6)
    topo = sim.topology
    np.testing.assert_array_equal(obs[0, :, 8], np.concatenate([[1.0], topo.leader_access]))
    np.testing.assert_array_equal(obs[0, :, 9], [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(obs[:, :, 10], 0.05)
    h = pinned_laplacian_from_edges(topo)
    np.testing.assert_allclose(obs[1, 1:, 11], np.diag(h) / 10, rtol=1e-6)


# --------------------------------------------------------------------------- rewards


@pytest.mark.parametrize("name", ["paper-sim-partial", "paper-experiment"])
def test_team_return_identity(name):
    price = 0.3
    sc = make_scenario(name, horizon=1.0)
    sim = sc.make_simulator(num_envs=2, seed=2)
    ro = metrics.rollout(sim, PaperETC(), price=price)
    n1 = sc.topology.n + 1
    events = ro.sent.sum(axis=(1, 2))
    integral = ro.disagreement[:, 1:].sum(axis=1) * sc.dt
    expected = -integral / sc.length_scale - price * events / n1
    np.testing.assert_allclose(ro.returns, expected, rtol=1e-12)
    np.testing.assert_allclose(ro.returns,
                               -sim.disagreement_integral / sc.length_scale
                               - price * sim.events.sum(axis=1) / n1, rtol=1e-12)
    assert events.min() > 0


def test_team_reward_is_shared_and_local_reward_values():
    sim = small_sim(length_scale=2.0)
    rng = np.random.default_rng(3)
    for _ in range(4):
        sim.step(rng.uniform(size=(3, 6)) < 0.5)
    mask = rng.uniform(size=(3, 6)) < 0.5
    res = sim.step(mask)
    team = Reward(0.2, mode="team").compute(sim, res)
    assert team.shape == (3, 6)
    expected_team = -(res.disagreement * sim.dt / 2.0 + 0.2 * mask.sum(axis=1) / 6)
    np.testing.assert_allclose(team, np.repeat(expected_team[:, None], 6, axis=1), rtol=1e-12)
    local = Reward(0.2, mode="local").compute(sim, res)
    assert local.shape == (3, 6)
    xl = sim.leader_position()
    per = np.array([[np.hypot(*(sim.x[b, i] - xl[b])) for i in range(5)] for b in range(3)])
    per *= sim.dt / 2.0
    hears = np.array(sim.topology.leader_links) - 1
    np.testing.assert_allclose(local[:, 1:], -(per + 0.2 * mask[:, 1:]), rtol=1e-12)
    np.testing.assert_allclose(local[:, 0], -(per[:, hears].mean(axis=1) + 0.2 * mask[:, 0]),
                               rtol=1e-12)
    with pytest.raises(ValueError, match="team"):
        Reward(0.2, mode="global").compute(sim, res)
