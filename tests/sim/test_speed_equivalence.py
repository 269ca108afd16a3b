"""The optimized core gives the same results as the plain per-step formulas.

``PlainCore`` below is the straightforward implementation of one step (the code the core
had before it was optimized: (B, n, 2) arrays, ``np.matmul(H, x̂)``, the leader reference
evaluated wherever it is needed, masked updates). It starts from a copy of a simulator's
state (its own copies of the reference, dynamics, links and generator) and is stepped with
the same send masks; every step the two must agree: events, sends and message counts
exactly, floats to 1e-12 relative (in practice they are bit-identical).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from etc_envs.baselines.triggers import PaperETC, RelativeThreshold
from etc_envs.scenarios import make_scenario
from etc_envs.sim.references import RandomSmoothReference

RTOL = 1e-12


class PlainCore:
    """The per-step formulas written plainly, on (B, n, 2) arrays (see the module doc)."""

    def __init__(self, sim) -> None:
        self.sim_dt, self.n, self.b = sim.dt, sim.n, sim.num_envs
        self.reference = copy.deepcopy(sim.reference)
        self.dynamics = copy.deepcopy(sim.dynamics)
        self.links = copy.deepcopy(sim.links)
        self.rng = copy.deepcopy(sim.rng)
        self.threshold, self.safety = sim.threshold, sim.safety_threshold
        self.H = np.array(sim.pinned_laplacian)
        self.leader_gain = (sim.topology.alpha * sim.topology.leader_access)[None, :, None]
        self.gains = np.array(sim.gains)
        self.own_gain = np.array(sim.in_weights)[..., None]  # Σ_j w_ij + α m_i
        self.first_order = sim.first_order
        self.noise = sim.position_noise.copy()
        for key in ("t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "events",
                    "forced_events", "min_inter_event", "disagreement_integral",
                    "max_follower_speed", "max_hold_ratio", "broadcast_velocity",
                    "messages_sent", "messages_dropped", "messages_delivered", "x_measured"):
            setattr(self, key, np.array(getattr(sim, key)))
        self.has_event = np.array(sim.has_broadcast)

    def leader_position(self):
        return self.reference.position(self.t)

    def sampling_error(self):
        e = np.empty((self.b, self.n + 1, 2))
        e[:, 0] = self.leader_hat - self.leader_position()
        np.subtract(self.x_hat, self.x_measured, out=e[:, 1:])
        if self.first_order:
            e += self.broadcast_velocity * (self.t[:, None] - self.last_event)[..., None]
        return e

    def control(self):
        if not self.links.active:
            u = -np.matmul(self.H, self.x_hat)
            u += self.leader_gain * self.leader_hat[:, None, :]
            return u
        own = self.x_hat
        if self.first_order:
            ext = self.broadcast_velocity * (self.t[:, None] - self.last_event)[..., None]
            own = own + ext[:, 1:]
        subscripts = "bij,bijk->bik" if self.gains.ndim == 3 else "ij,bijk->bik"
        u = np.einsum(subscripts, self.gains, self.links.received(self.t))
        u -= self.own_gain * own
        return u

    def step(self, send):
        send = np.asarray(send).astype(bool)
        x_l = self.leader_position()
        err = np.linalg.norm(self.sampling_error(), axis=-1)
        if self.safety is not None:
            forced = (err >= self.safety) & ~send
            send = send | forced
        else:
            forced = np.zeros_like(send)
        g = np.asarray(self.threshold(self.t), dtype=float)
        held = np.where(send, 0.0, err / g[:, None]).max(axis=1)
        np.maximum(self.max_hold_ratio, held, out=self.max_hold_ratio)
        np.copyto(self.leader_hat, x_l, where=send[:, :1])
        np.copyto(self.x_hat, self.x_measured, where=send[:, 1:, None])
        t_now = self.t[:, None]
        gaps = np.where(send & self.has_event, t_now - self.last_event, np.inf)
        self.has_event |= send
        np.minimum(self.min_inter_event, gaps, out=self.min_inter_event)
        np.copyto(self.last_event, np.broadcast_to(t_now, send.shape), where=send)
        self.events += send
        self.forced_events += forced
        if self.links.active:
            values = np.concatenate([self.leader_hat[:, None], self.x_hat], axis=1)
            n_sent, n_dropped, n_delivered = self.links.transmit(
                send, values, self.broadcast_velocity, self.steps, self.t, self.rng)
        else:
            n_sent = send @ self.links.listeners
            n_dropped = np.zeros(self.b, dtype=np.int64)
            n_delivered = n_sent
        self.messages_sent += n_sent
        self.messages_dropped += n_dropped
        self.messages_delivered += n_delivered
        self.u = self.control()
        if self.first_order:   # a message carries the velocity applied from now on
            vel = np.concatenate([self.reference.velocity(self.t)[:, None], self.u], axis=1)
            np.copyto(self.broadcast_velocity, vel, where=send[..., None])
            if self.links.active:
                self.links.revise_velocity(vel, self.steps)
        speed = np.linalg.norm(self.u, axis=-1).max(axis=1)
        np.maximum(self.max_follower_speed, speed, out=self.max_follower_speed)
        self.dynamics.advance(self.x, self.u, self.sim_dt)
        if self.noise.any():
            self.x_measured = self.x + self.rng.standard_normal(self.x.shape) * self.noise[
                :, None, None]
        else:
            self.x_measured = self.x
        self.t += self.sim_dt
        self.steps += 1
        d = self.x - self.leader_position()[:, None, :]
        dis = np.sqrt(np.einsum("bij,bij->b", d, d))
        self.disagreement_integral += dis * self.sim_dt
        return send, forced, dis, (n_sent, n_dropped, n_delivered)


def _scenarios():
    dag = make_scenario("random-dag", n=10, topology_seed=0)
    return {
        "paper-sim-all": (make_scenario("paper-sim-all"), 3, None),
        "paper-sim-partial": (make_scenario("paper-sim-partial"), 3, None),
        "paper-experiment": (make_scenario("paper-experiment"), 2, None),
        "dag-weights": (make_scenario("random-dag", n=10, topology_seed=1,
                                      randomize={"weights": (0.5, 3.0)}), 5, None),
        "dag-loss-delay": (make_scenario("random-dag", n=8, topology_seed=2).with_links(
            loss=0.2, delay=2, delay_mode="random"), 4, None),
        "dag-first-order": (make_scenario("random-dag", n=6).with_links(
            loss=0.1, delay=1, hold="first_order"), 3, None),
        "dag-noise": (make_scenario("random-dag", n=10, randomize={"noise": (0.001, 0.02)}),
                      4, None),
        "robot": (make_scenario("paper-sim-partial").with_robot(
            control_period=0.05, position_noise=0.002, lag=0.05), 2, None),
        "dag-safety": (dag, 6, 0.012),
        "dag-n10": (dag, 16, None),
    }


SCENARIOS = _scenarios()


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind in "biu":
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=0.0, err_msg=what)


@pytest.mark.parametrize("policy", ["etc", "random:0.5"])
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_optimized_core_matches_plain_formulas(name: str, policy: str) -> None:
    sc, b, safety = SCENARIOS[name]
    sim = sc.make_simulator(num_envs=b, seed=3, safety_threshold=safety)
    plain = PlainCore(sim)
    etc = PaperETC()
    masks = np.random.default_rng(11)
    for k in range(250):
        if policy == "etc":
            send = etc(sim)
            plain_send = np.linalg.norm(plain.sampling_error(), axis=-1) >= np.asarray(
                etc.threshold_for(sim)(plain.t))[:, None]
            np.testing.assert_array_equal(send, plain_send, err_msg=f"{name} step {k}")
        else:
            send = masks.uniform(size=(b, sim.n + 1)) >= 0.5
        res = sim.step(send)
        sent, forced, dis, msgs = plain.step(send)
        _close(res.sent, sent, "sent")
        _close(res.forced, forced, "forced")
        _close(res.disagreement, dis, "disagreement")
        _close(np.stack([res.messages_sent, res.messages_dropped, res.messages_delivered]),
               np.stack(msgs), "messages")
        for key in ("x", "x_hat", "leader_hat", "u", "events", "forced_events", "t",
                    "min_inter_event", "max_hold_ratio", "max_follower_speed",
                    "disagreement_integral", "messages_sent", "x_measured", "last_event"):
            _close(getattr(sim, key), getattr(plain, key), f"{name} step {k}: {key}")
    assert sim.events.sum() > 0


def test_public_state_arrays_are_writable_views() -> None:
    sc = make_scenario("random-dag", n=5, topology_seed=2)
    sim = sc.make_simulator(num_envs=3, seed=0)
    for key in ("x", "x_hat", "u"):
        assert getattr(sim, key).shape == (3, 5, 2)
    assert sim.leader_hat.shape == (3, 2)
    etc = PaperETC()
    etc(sim)  # fills the per-step cache
    sim.t[:] = [0.3, 0.4, 0.5]  # a write to t is noticed by every cache
    np.testing.assert_array_equal(sim.leader_position(), sim.reference.position(sim.t))
    sim.x_hat[...] = sim.x + 0.5
    sim.leader_hat[...] = sim.leader_position()
    sim.invalidate_cache()  # state written in place between a trigger and the step
    err = sim.sampling_error_norm()
    np.testing.assert_allclose(err[:, 1:], np.sqrt(0.5), rtol=1e-12)
    np.testing.assert_array_equal(err[:, 0], 0.0)
    np.testing.assert_array_equal(err, np.linalg.norm(sim.sampling_error(), axis=-1))
    assert etc(sim).all(axis=1).sum() == 0 and etc(sim)[:, 1:].all()
    sim.x = np.zeros((3, 5, 2))  # assignment writes in place, too
    assert not sim.x.any() and np.shares_memory(sim.x, sim.agent_major_positions)
    sim.step(np.zeros((3, 6), dtype=bool))  # nobody sends: u from the x̂ written above
    lead = (sc.topology.alpha * sc.topology.leader_access)[None, :, None]
    expected = -np.matmul(sim.pinned_laplacian, sim.x_hat) + lead * sim.leader_hat[:, None, :]
    np.testing.assert_allclose(sim.u, expected, rtol=1e-12)


def test_relative_threshold_uses_the_same_error_norms() -> None:
    sc = make_scenario("random-dag", n=6)
    sim = sc.make_simulator(num_envs=4, seed=1)
    policy = RelativeThreshold(0.4)
    for _ in range(30):
        err = np.linalg.norm(sim.sampling_error(), axis=-1)
        np.testing.assert_array_equal(sim.sampling_error_norm(), err)
        sim.step(policy(sim))


@pytest.mark.parametrize("k", range(1, 10))
def test_random_reference_fast_path_matches_the_formula(k: int) -> None:
    ref = RandomSmoothReference(batch_size=50, num_components=k, seed=k)
    t = np.random.default_rng(k).uniform(0.0, 80.0, size=50)
    amp, freq, phase, drift = ref._params(t)
    plain = (amp * np.sin(freq * t[:, None, None] + phase)).sum(-1) + drift * t[:, None]
    np.testing.assert_array_equal(ref.position(t), plain)
    np.testing.assert_array_equal(ref.position(t[:, None])[:, 0], plain)  # the general path


def test_copies_and_pickles_keep_the_views_on_their_own_buffers() -> None:
    import pickle

    sim = make_scenario("random-dag", n=5, randomize={"noise": (0.01, 0.02)}).make_simulator(
        num_envs=2, seed=0)
    for how in (copy.deepcopy, lambda s: pickle.loads(pickle.dumps(s))):
        twin = how(sim)
        assert np.shares_memory(twin.x, twin.agent_major_positions)
        assert not np.shares_memory(twin.x, sim.agent_major_positions)
        assert not np.shares_memory(twin.x_measured, sim.x_measured)
        for _ in range(5):
            send = np.ones((2, 6), dtype=bool)
            np.testing.assert_array_equal(sim.step(send).disagreement,
                                          twin.step(send).disagreement)
        np.testing.assert_array_equal(twin.x_hat, sim.x_hat)
        sim = twin
