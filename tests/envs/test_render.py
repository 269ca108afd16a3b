"""Tests for etc_envs.render and the envs' render modes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from etc_envs.envs import LeaderFollowerEnv, LeaderFollowerVectorEnv, parallel_env
from etc_envs.render import Renderer, render_frame
from etc_envs.scenarios import make_scenario


def stepped_sim(name="paper-sim-partial", num_envs=1, steps=5):
    sim = make_scenario(name, horizon=0.5).make_simulator(num_envs, seed=0)
    for _ in range(steps):
        sim.step(np.zeros((num_envs, sim.n + 1), dtype=bool))
    return sim


def assert_frame(frame, shape=(400, 400, 3)):
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8 and frame.shape == shape
    assert frame.min() < frame.max()


@pytest.mark.parametrize("name", ["paper-sim-partial", "paper-experiment", "random-dag"])
def test_render_frame(name):
    sim = stepped_sim(name, num_envs=2)
    assert_frame(render_frame(sim, env_index=1, width=320, height=240), (240, 320, 3))


def test_flash_changes_pixels():
    sim = stepped_sim()
    renderer = Renderer()
    plain = renderer.render(sim)
    leader_only = np.zeros(sim.n + 1, dtype=bool)
    leader_only[0] = True
    flashed = renderer.render(sim, flash=leader_only)
    assert (plain != flashed).any()
    np.testing.assert_array_equal(renderer.render(sim), plain)  # artists are reused cleanly
    batched = renderer.render(sim, flash=leader_only[None])
    np.testing.assert_array_equal(batched, flashed)


def test_heading_ticks_drawn_for_unicycles():
    sim = stepped_sim("paper-experiment")
    renderer = Renderer()
    before = renderer.render(sim)
    sim.dynamics.headings += np.pi / 2
    assert (renderer.render(sim) != before).any()


def test_render_validation():
    sim = stepped_sim(num_envs=2)
    with pytest.raises(ValueError, match="env_index"):
        render_frame(sim, env_index=2)
    with pytest.raises(ValueError, match="flash"):
        render_frame(sim, flash=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="16x16"):
        Renderer(width=8)


def test_renderer_reuses_one_figure():
    # speed is a benchmark matter; what a test can check is that frames reuse one figure
    sim = stepped_sim()
    renderer = Renderer()
    first = renderer.render(sim)
    fig = renderer.figure
    sim.step(np.ones((sim.num_envs, sim.n + 1), dtype=bool))
    second = renderer.render(sim)
    assert renderer.figure is fig and first.shape == second.shape


def test_env_rgb_array_modes():
    pz_env = parallel_env(scenario="paper-experiment", horizon=0.1, render_mode="rgb_array")
    pz_env.reset(seed=0)
    first = pz_env.render()
    assert_frame(first)
    pz_env.step(dict.fromkeys(pz_env.agents, 1))
    assert (pz_env.render() != first).any()
    pz_env.close()

    gym_env = gym.make("etc_envs/LeaderFollower-v0", scenario="random-dag", horizon=0.1,
                       render_mode="rgb_array")
    gym_env.reset(seed=0)
    assert_frame(gym_env.render())
    gym_env.close()

    venv = LeaderFollowerVectorEnv(2, scenario="paper-sim-all", horizon=0.1,
                                   render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.ones((2, 11), dtype=np.int8))
    frames = venv.render()  # VectorEnv convention: a tuple of frames, one per sub-env
    assert isinstance(frames, tuple) and len(frames) == 2
    for frame in frames:
        assert_frame(frame)
    assert not np.array_equal(frames[0], frames[1])  # each sub-env its own team
    venv.close()

    assert LeaderFollowerEnv(horizon=0.1).render() is None


def test_human_mode_headless_warns_once(monkeypatch):
    plt = pytest.importorskip("matplotlib.pyplot")
    from matplotlib.backends import BackendFilter, backend_registry

    if plt.get_backend().lower() in backend_registry.list_builtin(BackendFilter.INTERACTIVE):
        pytest.skip("a GUI backend is available")
    monkeypatch.setattr(Renderer, "_warned_headless", False)
    gym_env = LeaderFollowerEnv(scenario="paper-experiment", horizon=0.1, render_mode="human")
    with pytest.warns(RuntimeWarning, match="interactive matplotlib backend"):
        gym_env.reset(seed=0)
    with pytest.warns() as record:
        import warnings

        warnings.warn("sentinel", UserWarning, stacklevel=1)
        assert gym_env.render() is None
        gym_env.step(np.zeros(5, dtype=np.int8))
    assert [str(w.message) for w in record] == ["sentinel"]
    gym_env.close()
