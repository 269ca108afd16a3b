"""Tests for etc_envs.sim.references (analytic derivatives, speed bounds) and
etc_envs.sim.dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etc_envs.analysis import reference_speed_bound
from etc_envs.scenarios import make_scenario
from etc_envs.sim.dynamics import SingleIntegrator, Unicycle, make_dynamics
from etc_envs.sim.references import (
    Circle,
    ExperimentSinusoid,
    Lemniscate,
    Line,
    PaperSimulationReference,
    RandomSmoothReference,
    make_reference,
)

# --------------------------------------------------------------------------- references

UNBATCHED = {
    "paper-sim": PaperSimulationReference(),
    "experiment": ExperimentSinusoid(),
    "experiment-fast": ExperimentSinusoid(time_scale=30.0),
    "circle": Circle(),
    "circle-custom": Circle(radius=1.5, angular_speed=-0.7, center=(1.0, -2.0)),
    "lemniscate": Lemniscate(),
    "lemniscate-custom": Lemniscate(scale=0.5, angular_speed=1.3),
    "line": Line(),
    "line-custom": Line(start=(2.0, -1.0), direction=(-0.2, 0.45)),
}

H_FD = 1e-5


def central_difference(position, t):
    t = np.asarray(t, dtype=float)
    return (position(t + H_FD) - position(t - H_FD)) / (2 * H_FD)


@pytest.mark.parametrize("name", sorted(UNBATCHED))
def test_velocity_matches_finite_difference_arrays(name):
    ref = UNBATCHED[name]
    t = np.linspace(0.0, 60.0, 48).reshape(4, 12)
    v = ref.velocity(t)
    assert v.shape == (4, 12, 2)
    assert ref.position(t).shape == (4, 12, 2)
    np.testing.assert_allclose(v, central_difference(ref.position, t), atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("name", sorted(UNBATCHED))
@pytest.mark.parametrize("t", [0.0, 0.37, 12.5, 48.9])
def test_velocity_matches_finite_difference_scalar(name, t):
    ref = UNBATCHED[name]
    v = ref.velocity(t)
    p = ref.position(t)
    assert v.shape == (2,) and p.shape == (2,)
    np.testing.assert_allclose(v, central_difference(ref.position, t), atol=1e-6, rtol=1e-6)


def test_make_reference_names_and_errors():
    assert isinstance(make_reference("paper-sim"), PaperSimulationReference)
    assert isinstance(make_reference("experiment"), ExperimentSinusoid)
    assert make_reference("circle", radius=3.0).radius == 3.0
    assert isinstance(make_reference("lemniscate"), Lemniscate)
    assert isinstance(make_reference("line"), Line)
    assert make_reference("random", batch_size=3).batch_size == 3
    with pytest.raises(ValueError, match="unknown reference"):
        make_reference("spiral")
    with pytest.raises(ValueError, match="bad arguments"):
        make_reference("circle", wobble=1.0)


def test_random_reference_batched_velocity_matches_finite_difference():
    b = 5
    ref = RandomSmoothReference(batch_size=b, max_speed=0.7, num_components=4, seed=11)
    t1 = np.linspace(0.0, 30.0, b)
    assert ref.position(t1).shape == (b, 2)
    assert ref.velocity(t1).shape == (b, 2)
    np.testing.assert_allclose(ref.velocity(t1), central_difference(ref.position, t1),
                               atol=1e-7)
    t2 = np.linspace(0.0, 40.0, b * 33).reshape(b, 33)
    assert ref.velocity(t2).shape == (b, 33, 2)
    np.testing.assert_allclose(ref.velocity(t2), central_difference(ref.position, t2),
                               atol=1e-7)
    # rows are independent trajectories: row k at time s equals row k of a (B,) query
    np.testing.assert_array_equal(ref.position(t2)[:, 7], ref.position(t2[:, 7]))
    np.testing.assert_array_equal(ref.velocity(t2)[:, 7], ref.velocity(t2[:, 7]))


def test_random_reference_rejects_unbatched_times():
    ref = RandomSmoothReference(batch_size=3, seed=0)
    with pytest.raises(ValueError, match="leading axis 3"):
        ref.position(np.zeros(4))
    with pytest.raises(ValueError):
        ref.velocity(0.5)


@pytest.mark.parametrize("max_speed", [0.05, 0.4, 3.0])
def test_random_reference_speed_bound_on_dense_grid(max_speed):
    b = 8
    ref = RandomSmoothReference(batch_size=b, max_speed=max_speed, max_frequency=2.0, seed=3)
    t = np.broadcast_to(np.linspace(0.0, 200.0, 20001), (b, 20001))
    speed = np.linalg.norm(ref.velocity(t), axis=-1)
    assert speed.max() <= max_speed * (1 + 1e-12)
    # the bound is not vacuous: the trajectories do move at a sizeable fraction of it
    assert speed.max() > 0.2 * max_speed


def test_random_reference_deterministic_per_seed():
    t = np.linspace(0.0, 10.0, 4 * 50).reshape(4, 50)
    a = RandomSmoothReference(batch_size=4, seed=7)
    b = RandomSmoothReference(batch_size=4, seed=7)
    c = RandomSmoothReference(batch_size=4, seed=8)
    np.testing.assert_array_equal(a.position(t), b.position(t))
    assert not np.allclose(a.position(t), c.position(t))
    # resample with equal generators gives equal trajectories too
    a.resample(np.random.default_rng(5))
    b.resample(np.random.default_rng(5))
    np.testing.assert_array_equal(a.velocity(t), b.velocity(t))


def test_random_reference_resample_changes_only_given_rows():
    ref = RandomSmoothReference(batch_size=5, seed=1)
    t = np.broadcast_to(np.linspace(0.0, 20.0, 101), (5, 101))
    before = ref.position(t)
    ref.resample(np.random.default_rng(99), np.array([1, 3]))
    after = ref.position(t)
    for k in (0, 2, 4):
        np.testing.assert_array_equal(after[k], before[k])
    for k in (1, 3):
        assert not np.allclose(after[k], before[k])
    # the speed bound still holds for the new rows
    assert np.linalg.norm(ref.velocity(t), axis=-1).max() <= ref.max_speed * (1 + 1e-12)


@pytest.mark.parametrize("kwargs", [{"batch_size": 0}, {"max_speed": 0.0},
                                    {"max_speed": float("nan")}, {"num_components": 0},
                                    {"max_frequency": -1.0}])
def test_random_reference_bad_args(kwargs):
    with pytest.raises(ValueError):
        RandomSmoothReference(**kwargs)


def _paper_sim_position(t):
    """The paper's sec. IV reference, written out independently of the library."""
    t = np.asarray(t, dtype=float)
    common = np.sin(0.2 * t) * np.exp(0.007 * t) + 0.7 * np.sin(0.04 * t)
    x = (common + 5 * np.exp(-0.001 * t) + 0.07 * t) * np.exp(0.005 * t)
    y = (common + 10 * np.exp(-0.001 * t)) * np.exp(-0.005 * t)
    return np.stack([x, y], axis=-1)


def test_paper_simulation_reference_formula_and_speed_claim():
    ref = PaperSimulationReference()
    t = np.linspace(0.0, 60.0, 60001)
    np.testing.assert_allclose(ref.position(t), _paper_sim_position(t), rtol=1e-13, atol=1e-13)
    speed_fd = np.linalg.norm(central_difference(_paper_sim_position, t), axis=-1)
    np.testing.assert_allclose(np.linalg.norm(ref.velocity(t), axis=-1), speed_fd, atol=1e-7)
    early = np.linspace(0.0, 29.9, 29901)
    late = np.linspace(29.9, 60.0, 30101)
    early_top = np.linalg.norm(ref.velocity(early), axis=-1).max()
    assert early_top <= 0.43  # the paper's c_r holds on [0, 29.9] ...
    assert np.linalg.norm(ref.velocity(late), axis=-1).max() > 0.43  # ... and not after
    # the library's c_r estimate agrees with the dense grid
    assert reference_speed_bound(ref.velocity, 29.9) == pytest.approx(early_top, abs=1e-6)


def test_experiment_sinusoid_top_speed():
    # |ẋ| = sqrt((20·0.018·sin(0.018 t))² + 0.14²), increasing on [0, 49] (0.018·49 < π/2)
    top = math.hypot(20 * 0.018 * math.sin(0.018 * 49), 0.14)
    assert top == pytest.approx(0.311, abs=5e-4)
    ref = ExperimentSinusoid()
    t = np.linspace(0.0, 49.0, 49001)
    speed = np.linalg.norm(ref.velocity(t), axis=-1)
    assert speed.max() == pytest.approx(top, rel=1e-12)
    assert int(np.argmax(speed)) == t.size - 1
    assert reference_speed_bound(ref.velocity, 49.0) == pytest.approx(top, rel=1e-9)
    assert make_scenario("paper-experiment").c_r == pytest.approx(top, rel=1e-9)


# --------------------------------------------------------------------------- dynamics


def test_single_integrator_exact():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3, 4, 2))
    u = rng.normal(size=(3, 4, 2))
    expected = pts + 0.05 * u
    SingleIntegrator().advance(pts, u, 0.05)
    np.testing.assert_array_equal(pts, expected)


def test_unicycle_wheel_commands_formula():
    uni = Unicycle(lookahead=0.3)
    theta = np.array([[0.0, np.pi / 2, -2.0]])
    u = np.array([[[1.0, 0.0], [1.0, 0.0], [0.4, -0.7]]])
    v, omega = uni.wheel_commands(u, theta)
    c, s = np.cos(theta), np.sin(theta)
    np.testing.assert_allclose(v, c * u[..., 0] + s * u[..., 1], atol=1e-15)
    np.testing.assert_allclose(omega, (-s * u[..., 0] + c * u[..., 1]) / 0.3, atol=1e-14)
    assert v[0, 0] == pytest.approx(1.0) and omega[0, 0] == pytest.approx(0.0)
    assert v[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert omega[0, 1] == pytest.approx(-1.0 / 0.3)


@pytest.mark.parametrize("substeps", [1, 4])
def test_unicycle_unsaturated_point_is_single_integrator(substeps):
    rng = np.random.default_rng(1)
    b, n, dt = 4, 5, 0.02
    uni = Unicycle(lookahead=0.15, substeps=substeps)
    uni.reset(b, n, rng)
    heads0 = uni.headings.copy()
    assert np.all((heads0 >= -np.pi) & (heads0 <= np.pi)) and heads0.std() > 0.5
    pts = rng.normal(size=(b, n, 2))
    ref = pts.copy()
    for _ in range(25):
        u = rng.normal(scale=2.0, size=(b, n, 2))
        uni.advance(pts, u, dt)
        ref += dt * u
        np.testing.assert_allclose(pts, ref, atol=1e-12)
    # headings turned (the robots are unicycles, not points) and stay wrapped
    assert not np.allclose(uni.headings, heads0)
    assert np.all((uni.headings >= -np.pi) & (uni.headings < np.pi))


def test_unicycle_saturation_speed_bound():
    # point velocity ṗ = v[cosθ, sinθ] + aω[−sinθ, cosθ] (orthonormal), so
    # ‖ṗ‖ = sqrt(v² + (aω)²) ≤ sqrt(v_max² + (a·ω_max)²), and ≤ ‖u‖ since clipping shrinks both
    rng = np.random.default_rng(2)
    a, v_max, w_max, dt = 0.1, 0.5, 2.0, 0.05
    uni = Unicycle(lookahead=a, v_max=v_max, omega_max=w_max, substeps=4)
    b, n = 3, 6
    uni.reset(b, n, rng)
    bound = math.sqrt(v_max**2 + (a * w_max) ** 2)
    saturated = 0
    for _ in range(30):
        u = rng.normal(scale=1.5, size=(b, n, 2))
        pts = np.zeros((b, n, 2))
        uni.advance(pts, u, dt)
        dist = np.linalg.norm(pts, axis=-1)
        assert np.all(dist <= dt * bound * (1 + 1e-12))
        assert np.all(dist <= dt * np.linalg.norm(u, axis=-1) * (1 + 1e-12))
        saturated += int((dist < 0.99 * dt * np.linalg.norm(u, axis=-1)).sum())
    assert saturated > 0  # the limits were actually active


def test_unicycle_v_max_only_bound():
    # only v limited: ‖ṗ‖² = clip(v)² + (aω)² with (aω)² = ‖u‖² − v², never above ‖u‖
    rng = np.random.default_rng(3)
    uni = Unicycle(lookahead=0.2, v_max=0.3, substeps=2)
    uni.reset(2, 4, rng)
    u = rng.normal(scale=2.0, size=(2, 4, 2))
    theta = uni.headings.copy()
    v, omega = uni.wheel_commands(u, theta)
    assert np.all(np.abs(v) <= 0.3)
    perp = -np.sin(theta) * u[..., 0] + np.cos(theta) * u[..., 1]
    np.testing.assert_allclose(0.2 * omega, perp, atol=1e-12)  # ω not clipped


def test_unicycle_reset_indices_only():
    rng = np.random.default_rng(4)
    uni = Unicycle()
    uni.reset(3, 4, rng)
    before = uni.headings.copy()
    uni.reset(3, 4, rng, np.array([1]))
    np.testing.assert_array_equal(uni.headings[[0, 2]], before[[0, 2]])
    assert not np.allclose(uni.headings[1], before[1])


@pytest.mark.parametrize("kwargs", [
    {"lookahead": 0.0}, {"lookahead": -1.0}, {"lookahead": float("nan")},
    {"lookahead": float("inf")}, {"v_max": 0.0}, {"v_max": -2.0}, {"v_max": float("nan")},
    {"omega_max": 0.0}, {"omega_max": float("inf")}, {"substeps": 0},
])
def test_unicycle_bad_args(kwargs):
    with pytest.raises(ValueError):
        Unicycle(**kwargs)


def test_make_dynamics():
    assert isinstance(make_dynamics("single_integrator"), SingleIntegrator)
    uni = make_dynamics("unicycle", lookahead=0.2, v_max=1.0)
    assert isinstance(uni, Unicycle) and uni.lookahead == 0.2 and uni.v_max == 1.0
    with pytest.raises(ValueError, match="unknown dynamics"):
        make_dynamics("bicycle")
    with pytest.raises(ValueError, match="bad arguments"):
        make_dynamics("unicycle", wheelbase=0.1)
