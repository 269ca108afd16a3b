"""Tests of the paper figures and episode animations (``python -m etc_envs plot ...``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from PIL import Image

from etc_envs.baselines import PaperETC
from etc_envs.cli import main
from etc_envs.experiments.figures import PAPER_FIGURES, save_episode_animation
from etc_envs.scenarios import make_scenario


def _is_png(path: Path) -> bool:
    with Image.open(path) as im:
        im.verify()
        return im.format == "PNG"


def test_plot_paper_writes_every_figure(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "figs"
    assert main(["plot", "paper", "--out", str(out), "--horizon-scale", "0.1", "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    assert [Path(f).name for f in files] == list(PAPER_FIGURES)
    for name in PAPER_FIGURES:
        assert (out / name).stat().st_size > 0
        assert _is_png(out / name)


def test_animation_gif_has_several_frames(tmp_path: Path) -> None:
    scenario = make_scenario("paper-experiment", horizon=0.5)
    path = save_episode_animation(scenario, PaperETC(), tmp_path / "ep.gif", max_frames=6)
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert 1 < im.n_frames <= 6


def test_cli_episode_and_simulate_animation(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    gif = tmp_path / "a.gif"
    assert main(["plot", "episode", "--scenario", "paper-sim-all", "--horizon", "0.05",
                 "--out", str(gif), "--max-frames", "4"]) == 0
    with Image.open(gif) as im:
        assert im.n_frames > 1
    gif2 = tmp_path / "b.gif"
    assert main(["simulate", "--scenario", "random-dag", "--horizon", "0.1",
                 "--animation", str(gif2), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["animation"] == str(gif2)
    with Image.open(gif2) as im:
        assert im.n_frames > 1


def test_mp4_without_ffmpeg_is_value_error(tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # imageio-ffmpeg missing, whether or not it is installed here: its import fails
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ImportError):
        import imageio_ffmpeg  # noqa: F401
    scenario = make_scenario("paper-sim-all", horizon=0.05)
    with pytest.raises(ValueError, match="imageio-ffmpeg"):
        save_episode_animation(scenario, PaperETC(), tmp_path / "ep.mp4")


@pytest.mark.parametrize("argv", [
    ["plot", "paper", "--out", "FILE", "--horizon-scale", "0.1"],  # out is a file
    ["plot", "paper", "--out", "DIR", "--horizon-scale", "-1"],
    ["plot", "paper", "--out", "DIR", "--horizon-scale", "nan"],
    ["plot", "paper", "--out", "DIR", "--horizon-scale", "1e-9"],   # a one-step episode
    ["plot", "paper", "--out", "DIR", "--seed", "x"],
    ["plot", "paper"],
    ["plot"],
    ["plot", "episode", "--scenario", "paper-sim-all", "--out", "DIR/x.avi"],
    ["simulate", "--scenario", "paper-sim-all", "--animation", "DIR/x.png"],
])
def test_plot_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                            argv: list[str]) -> None:
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    argv = [a.replace("FILE", str(afile)).replace("DIR", str(tmp_path / "d")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("etc-envs: error: ")
    assert not list(tmp_path.glob("d/*.png"))
    assert not (tmp_path / "d").exists() or not list((tmp_path / "d").iterdir())


def test_simulate_animation_runs_the_reported_episode_once(tmp_path, monkeypatch, capsys):
    import json

    from PIL import Image

    from etc_envs.cli import main
    from etc_envs.sim.core import Simulator

    calls = []
    real_step = Simulator.step

    def counting_step(self, send):
        calls.append(1)
        return real_step(self, send)

    monkeypatch.setattr(Simulator, "step", counting_step)
    path = tmp_path / "episode.gif"
    assert main(["simulate", "--scenario", "paper-sim-all", "--horizon", "0.5", "--seed", "3",
                 "--animation", str(path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert len(calls) == 100 and result["animation"] == str(path)   # 0.5 s at 5 ms: one run
    with Image.open(path) as gif:
        assert gif.n_frames == 101   # reset + every step (<= 200 frames)
