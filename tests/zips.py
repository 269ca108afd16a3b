"""Edited copies of SB3 model zips, for the tests of what loading refuses (shared helper)."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def rewrite_zip(src: Path, dst: Path | None = None, *,
                edit_data: Callable[[dict], Any] | None = None,
                edit_weights: Callable[[dict], Any] | None = None,
                extra: dict[str, bytes] | None = None,
                replace: dict[str, bytes] | None = None) -> Any:
    """A copy of the model zip ``src`` with its members edited.

    Args:
        src: the zip.
        dst: where to write the copy (``None``: return its bytes instead).
        edit_data: called on the parsed JSON ``data`` entry (edits it in place).
        edit_weights: called on the ``policy.pth`` state dict (edits it in place).
        extra: members to add.
        replace: members whose bytes replace the original's.

    Returns:
        ``dst``, or the bytes of the copy when ``dst`` is ``None``.
    """
    out = io.BytesIO()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for name in zin.namelist():
            raw = zin.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(raw)
                edit_data(data)
                raw = json.dumps(data).encode()
            if name == "policy.pth" and edit_weights is not None:
                import torch

                state = torch.load(io.BytesIO(raw), weights_only=True)
                edit_weights(state)
                buf = io.BytesIO()
                torch.save(state, buf)
                raw = buf.getvalue()
            if replace and name in replace:
                raw = replace[name]
            zout.writestr(name, raw)
        for name, raw in (extra or {}).items():
            zout.writestr(name, raw)
    if dst is None:
        return out.getvalue()
    Path(dst).write_bytes(out.getvalue())
    return dst


def with_meta(src: Path, dst: Path, meta: dict | None) -> Path:
    """A copy of the model zip ``src`` whose ``etc_envs.json`` member is ``meta``.

    Args:
        src: the zip.
        dst: where to write the copy.
        meta: the member's JSON object (``None``: the copy has no such member).

    Returns:
        ``dst``.
    """
    out = io.BytesIO()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for name in zin.namelist():
            if name != "etc_envs.json":
                zout.writestr(name, zin.read(name))
        if meta is not None:
            zout.writestr("etc_envs.json", json.dumps(meta))
    Path(dst).write_bytes(out.getvalue())
    return dst


def read_meta(src: Path) -> dict:
    """The ``etc_envs.json`` member of the model zip ``src`` (``{}`` where it has none)."""
    with zipfile.ZipFile(src) as archive:
        if "etc_envs.json" not in archive.namelist():
            return {}
        return json.loads(archive.read("etc_envs.json"))


def tiny_ppo(**env_kw: Any) -> Any:
    """An untrained PPO (net_arch [16, 16], seed 0) on a 0.1 s paper-sim-all ``TriggerVecEnv``.

    ``env_kw`` go to the env (``action="threshold"`` with its ``base``, say).
    """
    from stable_baselines3 import PPO

    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.scenarios import make_scenario

    env = TriggerVecEnv([make_scenario("paper-sim-all", horizon=0.1)], teams=1, seed=0, **env_kw)
    return PPO("MlpPolicy", env, n_steps=8, batch_size=88, seed=0, device="cpu",
               policy_kwargs={"net_arch": [16, 16]})
