"""A trigger policy backed by a saved Stable-Baselines3 model (decentralised execution)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.triggers import TriggerPolicy
from etc_envs.core import OBS_DIM, Simulator

__all__ = ["LearnedTrigger", "load_model", "PRETRAINED", "pretrained_config"]

_ALGORITHMS = ("PPO", "A2C", "DQN")


def load_model(path: str | Path):  # noqa: ANN201 - an SB3 BaseAlgorithm
    """Load an SB3 model zip, trying PPO, A2C and DQN in turn.

    Raises:
        ValueError: the file is missing or is not a loadable SB3 model.
    """
    import stable_baselines3 as sb3

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"policy file not found: {path}")
    errors = []
    for name in _ALGORITHMS:
        try:
            return getattr(sb3, name).load(path, device="cpu")
        except Exception as exc:  # noqa: BLE001 - SB3 raises many kinds on a class mismatch
            errors.append(f"{name}: {type(exc).__name__}")
    raise ValueError(f"{path} is not a loadable SB3 model ({'; '.join(errors)})")


class LearnedTrigger(TriggerPolicy):
    """Each agent feeds its own local observation to the shared policy and acts on it.

    Args:
        path: a model zip trained on :class:`etc_envs.envs.sb3_vec_env.TriggerVecEnv`
            (observation ``(OBS_DIM,)``, action ``Discrete(2)``).
        deterministic: take the policy's most likely action.
    """

    stackable = False

    def __init__(self, path: str | Path, deterministic: bool = True) -> None:
        self.model = load_model(path)
        shape = getattr(self.model.observation_space, "shape", None)
        if shape != (OBS_DIM,):
            raise ValueError(f"{path}: model observation shape {shape}, expected ({OBS_DIM},)")
        self.deterministic = deterministic
        self.spec = str(path)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        obs = sim.observe().reshape(-1, OBS_DIM)
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(action).reshape(sim.num_envs, sim.n + 1).astype(bool)


#: The policy shipped with the package (see ``baselines/pretrained/README.md``).
PRETRAINED = Path(__file__).resolve().parent / "pretrained" / "ppo_trigger.zip"


def pretrained_config() -> dict:
    """The training config saved beside the pretrained policy (``{}`` when absent)."""
    import json

    path = PRETRAINED.with_name("config.json")
    return json.loads(path.read_text()) if path.is_file() else {}
