"""The opt-in channel-feedback observation (``observation="feedback"``, etc_envs.observation)."""

from __future__ import annotations

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.checks import UsageError
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.observation import (
    FEEDBACK_FEATURES,
    OBS_DIM,
    OBSERVATION_FEATURES,
    Observation,
    feedback_features,
    obs_dim,
    observation_features,
    observe,
)
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.task import TaskSpec
from etc_envs.topology import random_digraph

DELIVERY, COLLIDED, NEIGHBOURS = range(3)


def small_sim(matrix: str = "auto", **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=1.0, links=LinkConfig(**links), matrix=matrix)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params,
                     num_envs=2, seed=0)


def mask(sim: Simulator, *agents: int) -> np.ndarray:
    send = np.zeros((sim.num_envs, sim.n + 1), dtype=bool)
    send[:, list(agents)] = True
    return send


def heard(sim: Simulator) -> np.ndarray:
    """Agents somebody listens to (a delivery outcome means something only for them)."""
    return sim.links.listeners > 0


# ------------------------------------------------------------------ the default is unchanged


def test_the_default_observation_is_the_feedback_one_without_its_last_three_columns():
    sim = small_sim(loss=0.3, delay=1)
    rng = np.random.default_rng(1)
    for _ in range(15):
        sim.step(rng.random((2, sim.n + 1)) < 0.3)
        plain, default = observe(sim), observe(sim, None, "default")
        fed = observe(sim, None, "feedback")
        assert plain.shape[-1] == OBS_DIM and fed.shape[-1] == OBS_DIM + 3
        np.testing.assert_array_equal(plain, default)
        np.testing.assert_array_equal(fed[..., :OBS_DIM], plain)
        assert plain.dtype == fed.dtype == np.float32


def test_the_default_task_env_and_spaces_are_todays():
    task = TaskSpec.from_kwargs("paper-sim-all")
    assert task.observation == "default" and task.obs_dim == OBS_DIM
    assert "observation" not in repr(task.scenario)      # the scenario (its fingerprint) is
    assert task.scenario.fingerprint == TaskSpec.from_kwargs(   # the same either way
        "paper-sim-all", observation="feedback").scenario.fingerprint
    env = TriggerVecEnv(task, teams=2, seed=3)
    assert env.observation_space.shape == (OBS_DIM,)
    obs = env.reset()
    want = np.concatenate([observe(s, None).reshape(-1, OBS_DIM) for s in env.sims])
    np.testing.assert_array_equal(obs, want)
    assert observation_features() == OBSERVATION_FEATURES and obs_dim() == OBS_DIM


def test_the_feedback_task_reaches_every_adapter():
    from etc_envs.envs.gym_env import LeaderFollowerEnv, LeaderFollowerVectorEnv
    from etc_envs.envs.leader_follower_v0 import LeaderFollowerParallelEnv

    task = TaskSpec.from_kwargs("paper-sim-all", observation="feedback")
    assert task.obs_dim == OBS_DIM + 3
    assert observation_features("feedback") == OBSERVATION_FEATURES + FEEDBACK_FEATURES
    env = TriggerVecEnv(task, teams=2, seed=3)
    assert env.observation_space.shape == (OBS_DIM + 3,)
    obs = env.reset()
    assert obs.shape == (env.num_envs, OBS_DIM + 3)
    obs, *_ = env.step(np.ones(env.num_envs, dtype=np.int64))
    assert obs.shape == (env.num_envs, OBS_DIM + 3)
    gym_env = LeaderFollowerEnv(task)
    assert gym_env.observation_space.shape[-1] == OBS_DIM + 3
    assert gym_env.reset(seed=0)[0].shape[-1] == OBS_DIM + 3
    vec = LeaderFollowerVectorEnv(2, task)
    assert vec.reset(seed=0)[0].shape == (2, vec.sim.n + 1, OBS_DIM + 3)
    assert vec.single_observation_space.shape[-1] == OBS_DIM + 3
    pz = LeaderFollowerParallelEnv(task)
    first = pz.reset(seed=0)[0]
    assert all(v.shape == (OBS_DIM + 3,) for v in first.values())
    assert pz.state_space.shape == ((pz.sim.n + 1) * (OBS_DIM + 3),)


def test_an_unknown_observation_is_refused_in_one_line():
    with pytest.raises(UsageError, match="observation must be 'default' or 'feedback'"):
        TaskSpec.from_kwargs("paper-sim-all", observation="feedbak")
    with pytest.raises(UsageError):
        observe(small_sim(), None, "bogus")
    assert Observation.parse("feedback") is Observation.FEEDBACK


def test_tasks_of_one_vec_env_share_their_observation():
    a = TaskSpec.from_kwargs("paper-sim-all")
    b = TaskSpec.from_kwargs("paper-sim-partial", observation="feedback")
    with pytest.raises(UsageError, match="shares its observation"):
        TriggerVecEnv([a, b], teams=1)


# ------------------------------------------------------------ each feature, a hand-built case


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_loss_one_delivers_nothing_and_loss_zero_everything(matrix):
    lossy = small_sim(loss=0.5, matrix=matrix)
    lossy.links.loss[:] = 1.0            # every message lost (LinkConfig takes loss < 1)
    ideal = small_sim(loss=0.0, matrix=matrix)
    for sim, expect in ((lossy, 0.0), (ideal, 1.0)):
        f = feedback_features(sim)
        np.testing.assert_array_equal(f[..., DELIVERY], 1.0)   # the reset broadcast reached all
        sim.step(mask(sim, 0, 1, 2, 3, 4, 5))
        f = feedback_features(sim)
        np.testing.assert_array_equal(f[:, heard(sim), DELIVERY], expect)
        np.testing.assert_array_equal(f[:, ~heard(sim), DELIVERY], 1.0)
        np.testing.assert_array_equal(f[..., COLLIDED], 0.0)   # no channel: no collision
    assert not heard(lossy).all() or heard(lossy).any()


def test_delivery_is_the_share_of_listeners_reached_and_counts_messages_in_flight():
    sim = small_sim(loss=0.5, delay=2)
    sender = int(np.flatnonzero(sim.links.listeners >= 2)[0])
    sim.step(mask(sim, sender))
    rows = np.flatnonzero(sim.links.edges[:, sender])
    # nothing has arrived yet (delay 2): the messages still in flight are the ones not lost
    in_flight = (sim.links._count[:, :, rows, sender] > 0).any(axis=1).sum(axis=1)
    f = feedback_features(sim)
    np.testing.assert_allclose(f[:, sender, DELIVERY], in_flight / rows.size, rtol=1e-6)
    assert sim.stats.messages_delivered.sum() == 0
    for _ in range(3):   # after they arrive the outcome is the same
        sim.step(mask(sim))
    np.testing.assert_allclose(feedback_features(sim)[:, sender, DELIVERY],
                               in_flight / rows.size, rtol=1e-6)
    ideal_late = small_sim(delay=2)
    ideal_late.step(mask(ideal_late, sender))
    np.testing.assert_array_equal(feedback_features(ideal_late)[..., DELIVERY], 1.0)


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_a_collision_is_felt_by_its_senders_for_one_step(matrix):
    sim = small_sim(capacity=2, matrix=matrix)
    sim.step(mask(sim, 1, 2, 3))                      # three senders over capacity two
    f = feedback_features(sim)
    np.testing.assert_array_equal(f[..., COLLIDED], mask(sim, 1, 2, 3))
    lost = mask(sim, 1, 2, 3) & heard(sim)
    np.testing.assert_array_equal(f[..., DELIVERY][lost], 0.0)
    sim.step(mask(sim))                               # nobody sends: no collision last step
    f = feedback_features(sim)
    assert sim.collided[:, 1:4].all()                 # (the channel's flag holds its value)
    np.testing.assert_array_equal(f[..., COLLIDED], 0.0)
    np.testing.assert_array_equal(f[..., DELIVERY][lost], 0.0)   # still the last outcome
    sim.step(mask(sim, 1, 2))                         # within capacity: through, no collision
    f = feedback_features(sim)
    np.testing.assert_array_equal(f[..., COLLIDED], 0.0)
    np.testing.assert_array_equal(f[:, 1:3, DELIVERY], 1.0)


def test_neighbour_broadcasts_are_the_share_of_in_neighbours_that_sent_last_step():
    sim = small_sim()
    np.testing.assert_array_equal(feedback_features(sim), np.tile([1.0, 0.0, 0.0], (2, 6, 1)))
    send = mask(sim, 0, 2, 4)
    sim.step(send)
    listens = np.zeros((sim.n + 1, sim.n + 1), dtype=bool)   # [i, j]: i hears j
    listens[1:] = sim.links.edges
    want = np.zeros((sim.num_envs, sim.n + 1))
    for i in range(sim.n + 1):
        hears = np.flatnonzero(listens[i])
        if hears.size:
            want[:, i] = send[:, hears].sum(axis=1) / hears.size
    f = feedback_features(sim)
    np.testing.assert_allclose(f[..., NEIGHBOURS], want, rtol=1e-6)
    assert (want > 0).any() and (want < 1).any()
    sim.step(mask(sim))                 # a step with no broadcast: nobody heard any
    np.testing.assert_array_equal(feedback_features(sim)[..., NEIGHBOURS], 0.0)
    for _ in range(30):                 # times summed in dt: "last step" stays exact
        sim.step(mask(sim, 1))
    f = feedback_features(sim)
    np.testing.assert_array_equal(f[:, :, NEIGHBOURS] > 0, np.broadcast_to(listens[:, 1],
                                                                           (2, sim.n + 1)))


def test_feedback_draws_nothing_and_leaves_the_episode_as_it_was():
    a, b = small_sim(loss=0.3, delay=1, capacity=3), small_sim(loss=0.3, delay=1, capacity=3)
    rng = np.random.default_rng(5)
    for _ in range(20):
        send = rng.random((2, a.n + 1)) < 0.4
        a.step(send.copy())
        b.step(send.copy())
        feedback_features(b)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.rng.random(3), b.rng.random(3))
