"""A trigger policy backed by a saved Stable-Baselines3 model (decentralised execution).

Trust model: an SB3 zip stores most of its settings as cloudpickle payloads, and SB3's own
loader unpickles every one of them, which runs whatever code the file's author put there. By
default :func:`load_model` unpickles nothing: it reads the zip's ``data`` entry as JSON,
refuses entries SB3's PPO, A2C and DQN do not write, checks the spaces from the readable
fields SB3 stores beside each pickle, hands SB3 the spaces, policy class and schedules from
this module (``custom_objects``), and reads the weights with ``torch.load(weights_only=True)``.
A file that cannot be loaded that way raises ``ValueError`` naming the opt-in
(``--trust-policy-file`` on the command line, ``trust=True`` in Python), which uses SB3's
pickle loader: only for files from someone you trust.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
import pickle
import re
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeGuard, cast

import numpy as np

from etc_envs.actions import MAX_ACTION_RANGE, MIN_ACTION_RANGE, Action, ActionKind, ThresholdRule
from etc_envs.baselines import families
from etc_envs.baselines.triggers import TriggerPolicy
from etc_envs.checks import UsageError, read_regular_file, short
from etc_envs.observation import (
    OBS_DIM,
    OBSERVATION_FEATURES,
    obs_dim,
    observation_features,
    observe,
    observe_bases,
)
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import Hold

if TYPE_CHECKING:   # SB3 loads only when a model does
    from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = ["LearnedTrigger", "load_model", "read_model_data", "read_policy_meta", "PRETRAINED",
           "pretrained_config", "pretrained_policies", "pretrained_path", "read_policy_zip",
           "TRUST_HINT", "POLICY_META", "MAX_POLICY_BYTES", "MAX_MEMBER_BYTES",
           "MAX_UNZIPPED_BYTES"]

_ALGORITHMS = ("PPO", "A2C", "DQN", "RecurrentPPO")

#: How the opt-in is named in errors about files that cannot be loaded without unpickling.
TRUST_HINT = ("if you trust the file, load it with --trust-policy-file (trust=True in Python), "
              "which unpickles it and runs any code stored in it")

#: The zip member etc-envs adds to a model: what the policy needs besides its weights.
POLICY_META = "etc_envs.json"
#: The files SB3 writes into a model zip (and :data:`POLICY_META`).
_ZIP_MEMBERS = frozenset({"data", "policy.pth", "policy.optimizer.pth", "pytorch_variables.pth",
                          "_stable_baselines3_version", "system_info.txt", POLICY_META})

# The ``data`` keys SB3 2.x writes, per algorithm (checked against SB3 2.9's PPO, A2C, DQN).
_BASE_KEYS = frozenset({
    "policy_class", "verbose", "policy_kwargs", "num_timesteps", "_total_timesteps",
    "_num_timesteps_at_start", "seed", "action_noise", "start_time", "learning_rate",
    "tensorboard_log", "_last_obs", "_last_episode_starts", "_last_original_obs",
    "_episode_num", "use_sde", "sde_sample_freq", "_current_progress_remaining",
    "_stats_window_size", "ep_info_buffer", "ep_success_buffer", "_n_updates",
    "observation_space", "action_space", "n_envs", "lr_schedule"})
_ON_POLICY_KEYS = _BASE_KEYS | {"n_steps", "gamma", "gae_lambda", "ent_coef", "vf_coef",
                                "max_grad_norm", "rollout_buffer_class",
                                "rollout_buffer_kwargs", "normalize_advantage"}
_DATA_KEYS = {
    "A2C": _ON_POLICY_KEYS,
    "PPO": _ON_POLICY_KEYS | {"batch_size", "n_epochs", "clip_range", "clip_range_vf",
                              "target_kl"},
    "DQN": _BASE_KEYS | {"n_steps", "gamma", "max_grad_norm", "buffer_size", "learning_starts",
                         "batch_size", "tau", "train_freq", "gradient_steps",
                         "replay_buffer_class", "replay_buffer_kwargs",
                         "optimize_memory_usage", "use_sde_at_warmup", "_n_calls",
                         "exploration_initial_eps", "exploration_final_eps",
                         "exploration_fraction", "target_update_interval",
                         "exploration_rate", "exploration_schedule", "batch_norm_stats",
                         "batch_norm_stats_target"},
}
#: The policy class each algorithm may name (module, class).
_POLICY_CLASSES = {
    "A2C": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "PPO": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "DQN": ("stable_baselines3.dqn.policies", "DQNPolicy"),
    "RecurrentPPO": ("sb3_contrib.common.recurrent.policies", "RecurrentActorCriticPolicy"),
}
#: sb3-contrib's RecurrentPPO writes PPO's ``data`` keys (its LSTM states are not saved).
_DATA_KEYS["RecurrentPPO"] = _DATA_KEYS["PPO"]
#: The LSTM's keyword arguments, accepted from a RecurrentPPO file only.
_LSTM_KWARGS = frozenset({"lstm_hidden_size", "n_lstm_layers", "shared_lstm",
                          "enable_critic_lstm", "lstm_kwargs"})
#: Pickled entries that only hold run-time state: SB3 rebuilds them (or needs none to predict).
_STATE_KEYS = frozenset({"_last_obs", "_last_episode_starts", "_last_original_obs",
                         "ep_info_buffer", "ep_success_buffer", "exploration_schedule",
                         "lr_schedule"})
#: Policy keyword arguments accepted from a file (plain JSON values, or a class below).
_POLICY_KWARGS = frozenset({
    "net_arch", "activation_fn", "ortho_init", "log_std_init", "full_std", "use_expln",
    "squash_output", "share_features_extractor", "normalize_images", "optimizer_class",
    "optimizer_kwargs", "features_extractor_class", "features_extractor_kwargs"})
_SCHEDULE_DEFAULTS = {"learning_rate": 3e-4, "clip_range": 0.2, "clip_range_vf": None}


#: Largest policy zip read. This package's models are ~100 KiB; an SB3 MLP of a few million
#: weights is tens of MiB.
MAX_POLICY_BYTES = 256 * 2**20
#: Largest size one member of a policy zip may expand to, and all members together. Checked on
#: the zip's directory before anything is decompressed, so a zip bomb is refused unread
#: (Python's zipfile never inflates a member past the size the directory declares).
MAX_MEMBER_BYTES = 256 * 2**20
MAX_UNZIPPED_BYTES = 512 * 2**20


class _Unsafe(UsageError):
    """The file needs SB3's pickle loader (the message names the opt-in)."""


def _known_classes() -> dict[str, type]:
    """Classes a policy's keyword arguments may name, by the ``str(cls)`` SB3 stores."""
    import torch
    from stable_baselines3.common.torch_layers import FlattenExtractor

    classes: list[type] = [torch.nn.ReLU, torch.nn.Tanh, torch.nn.ELU, torch.nn.LeakyReLU,
                           torch.nn.SiLU, torch.nn.GELU, torch.nn.Sigmoid, torch.nn.Identity,
                           torch.optim.Adam, torch.optim.AdamW, torch.optim.RMSprop,
                           torch.optim.SGD, FlattenExtractor]
    try:
        from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

        classes.append(RMSpropTFLike)
    except ImportError:  # pragma: no cover - present in every SB3 2.x
        pass
    return {str(cls): cls for cls in classes}


def _is_pickled(value: object) -> TypeGuard[dict[str, Any]]:
    return isinstance(value, dict) and ":serialized:" in value


def _class_name(entry: dict[str, Any]) -> tuple[object, object]:
    """``(module, name)`` of a pickled class from the readable fields SB3 stores beside it."""
    match = re.match(r"<function (\w+)\.__init__ at ", str(entry.get("__init__", "")))
    return entry.get("__module__"), match.group(1) if match else None


def _int_field(value: object) -> int | None:
    """An integer stored as JSON or as its ``str`` (NumPy scalars are stored that way)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, str) and re.fullmatch(r"-?\d+", value.strip()):
        return int(value)
    return None


def _space_name(entry: object) -> str:
    """A short description of a stored space for error messages."""
    if not isinstance(entry, dict):
        return repr(entry)[:60]
    kind = re.sub(r"^<class '(?:gymnasium\.spaces\.\w+\.)?([\w.]+)'>$", r"\1",
                  str(entry.get(":type:", "?")))
    if kind == "Discrete":
        return f"Discrete({entry.get('n')})"
    shape = entry.get("_shape")
    return f"{kind} of shape {tuple(shape)}" if isinstance(shape, list) else kind


_BOX = "<class 'gymnasium.spaces.box.Box'>"


def _declared_action(data: dict) -> str:
    """The action kind a model's readable action space declares.

    ``"threshold"`` for a ``Box`` of shape ``(1,)`` (what ``TriggerVecEnv(action="threshold")``
    trains on), ``"binary"`` for anything else (:func:`_check_spaces` then says what it is).
    """
    act = data.get("action_space")
    if isinstance(act, dict) and act.get(":type:") == _BOX and act.get("_shape") == [1]:
        return "threshold"
    return "binary"


def _check_spaces(data: dict, where: str, continuous: bool = False, said: str = "",
                  dim: int = OBS_DIM) -> None:
    """Observation ``Box`` ``(dim,)``, action ``Discrete(2)`` or ``Box`` ``(1,)``.

    ``said`` ends the action-space message: where the expected action kind came from;
    ``dim``: the features per agent (``OBS_DIM``, ``OBS_DIM + 3`` with channel feedback).
    """
    obs, act = data.get("observation_space"), data.get("action_space")
    if not (isinstance(obs, dict) and isinstance(act, dict)):
        raise UsageError(f"{where}: the model stores no readable observation and action spaces")
    if (obs.get(":type:") != "<class 'gymnasium.spaces.box.Box'>"
            or obs.get("_shape") != [dim]):
        raise UsageError(f"{where}: model observation space is {_space_name(obs)}, expected a "
                         f"Box of shape ({dim},) (the agents' local observations)")
    if continuous:
        if act.get(":type:") != "<class 'gymnasium.spaces.box.Box'>" or act.get("_shape") != [1]:
            raise UsageError(f"{where}: model action space is {_space_name(act)}, expected a "
                             f"Box of shape (1,) (a threshold action){said}")
        return
    start = act.get("start", 0)
    if (act.get(":type:") != "<class 'gymnasium.spaces.discrete.Discrete'>"
            or _int_field(act.get("n")) != 2 or _int_field(start) != 0):
        raise UsageError(f"{where}: model action space is {_space_name(act)}, expected "
                         f"Discrete(2) (hold / broadcast){said}")


def read_model_data(path: str | Path) -> dict[str, Any]:
    """The JSON ``data`` entry of an SB3 model zip, parsed without unpickling anything.

    Pickled entries stay as SB3 stored them (dicts with ``":serialized:"``); plain entries such
    as ``num_timesteps`` are ordinary JSON values.

    Raises:
        ValueError: the file is missing, is not a zip archive or has no JSON ``data`` entry.
    """
    return _read_data(read_policy_zip(path), str(path))[1]


def read_policy_zip(path: str | Path) -> bytes:
    """The bytes of a policy zip, checked before any member is decompressed.

    The file must be a regular file (a FIFO or a device is refused, not waited on) of at most
    :data:`MAX_POLICY_BYTES`, a zip archive, and its directory must declare no member larger
    than :data:`MAX_MEMBER_BYTES` and no more than :data:`MAX_UNZIPPED_BYTES` in all. Every
    reader of policy zips here (:func:`load_model`, :func:`read_model_data`,
    :func:`read_policy_meta`) goes through it.

    Raises:
        ValueError: the file is missing (the message says where the shipped policies are),
            not a regular file, too large, not a zip, or a member expands past the limits.
    """
    if not os.path.lexists(path):
        raise UsageError(f"no such policy file: {path}; {_SHIPPED_HINT}")
    raw = read_regular_file(path, "policy file", MAX_POLICY_BYTES)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            members = archive.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError) as exc:
        raise UsageError(f"{path}: not a readable zip archive ({exc}); the file is damaged "
                         "or not an SB3 model") from None
    for info in members:
        if info.file_size > MAX_MEMBER_BYTES:
            raise UsageError(f"{path}: zip member {info.filename[:60]!r} expands to "
                             f"{info.file_size / 2**20:.0f} MiB, more than the "
                             f"{MAX_MEMBER_BYTES // 2**20} MiB a policy member may hold")
    total = sum(info.file_size for info in members)
    if total > MAX_UNZIPPED_BYTES:
        raise UsageError(f"{path}: the zip expands to {total / 2**20:.0f} MiB, more than the "
                         f"{MAX_UNZIPPED_BYTES // 2**20} MiB a policy zip may hold")
    encrypted = [info.filename for info in members if info.flag_bits & 0x1]
    if encrypted:
        raise UsageError(f"{path}: zip member {encrypted[0][:60]!r} is encrypted; an SB3 model "
                         "is not")
    try:   # every member inflates with a method Python knows and its CRC matches
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            bad = archive.testzip()
    except _ZIP_ERRORS as exc:
        raise UsageError(f"{path}: a zip member cannot be read ({type(exc).__name__}: {exc}); "
                         "the file is damaged or not an SB3 model") from None
    if bad is not None:
        raise UsageError(f"{path}: zip member {bad[:60]!r} is damaged (its CRC does not match)")
    return raw


#: What reading a member of a damaged or foreign zip may raise (an unknown compression
#: method is NotImplementedError, an encrypted member RuntimeError, bad deflate data zlib.error).
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, NotImplementedError,
               RuntimeError, zlib.error)


def _read_data(raw: bytes, where: str) -> tuple[list[str], dict[str, Any]]:
    """The member names and the parsed ``data`` entry of a model zip held in memory."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            names = archive.namelist()
            if "data" not in names:
                raise UsageError(f"{where}: not an SB3 model (the zip has no 'data' entry)")
            text = archive.read("data")
    except _ZIP_ERRORS as exc:
        raise UsageError(f"{where}: not a readable zip archive ({exc}); the file is damaged "
                         "or not an SB3 model") from None
    return names, _json_object(text, f"{where}: the model's 'data' entry")


def _json_object(text: bytes, what: str) -> dict[str, Any]:
    """``text`` parsed as a JSON object; ``ValueError`` starting with ``what`` otherwise."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise UsageError(f"{what} is nested too deeply to be an SB3 model's") from None
    except ValueError as exc:   # JSONDecodeError, bad UTF-8, an integer of 5,000 digits
        raise UsageError(f"{what} is not JSON an SB3 model writes ({str(exc)[:120]})") from None
    if not isinstance(value, dict):
        raise UsageError(f"{what} is not a JSON object")
    return value


def _schedule(entry: object, default: float | None) -> float | None:
    """A constant schedule's value from a plain number or a pickle's readable fields."""
    if isinstance(entry, (int, float)) and not isinstance(entry, bool):
        return float(entry)
    if entry is None:
        return None
    if isinstance(entry, dict):
        if isinstance(entry.get("val"), (int, float)):
            return float(entry["val"])
        match = re.fullmatch(r"ConstantSchedule\(val=([^)]+)\)",
                             str(entry.get("value_schedule", "")))
        if match:
            try:
                value = float(match.group(1))
            except ValueError:
                return default
            return value if math.isfinite(value) else default
    return default


def _policy_kwargs(entry: object, where: str, recurrent: bool = False) -> dict[str, Any]:
    """The policy's keyword arguments from plain JSON or a pickle's readable fields.

    ``recurrent``: a RecurrentPPO file, whose LSTM settings are accepted too.
    """
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise _Unsafe(f"{where}: unreadable policy_kwargs {entry!r}")
    items = {k: v for k, v in entry.items() if not k.startswith(":")}
    unknown = sorted(set(items) - _POLICY_KWARGS - (_LSTM_KWARGS if recurrent else set()))
    if unknown:
        raise _Unsafe(f"{where}: policy_kwargs has entries this loader does not know "
                      f"({', '.join(unknown)})")
    classes = _known_classes()
    kwargs: dict[str, Any] = {}
    for key, value in items.items():
        if key in ("activation_fn", "optimizer_class", "features_extractor_class"):
            if not isinstance(value, str) or value not in classes:
                raise _Unsafe(f"{where}: policy_kwargs {key} is {value!r}, not a class this "
                              "loader knows")
            kwargs[key] = classes[value]
        elif key in ("optimizer_kwargs", "features_extractor_kwargs", "lstm_kwargs"):
            if not isinstance(value, dict):
                raise _Unsafe(f"{where}: policy_kwargs {key} is {value!r}, not plain JSON")
            kwargs[key] = value
        else:
            kwargs[key] = value
    return kwargs


def _custom_objects(algo: str, data: dict, where: str, continuous: bool = False,
                    dim: int = OBS_DIM) -> dict[str, Any]:
    """Stand-ins from this module for every pickled entry of ``data`` (or ``_Unsafe``)."""
    import gymnasium as gym

    from etc_envs.envs._common import agent_observation_space

    objects: dict[str, Any] = {
        "observation_space": agent_observation_space(dim),
        "action_space": (gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if continuous
                         else gym.spaces.Discrete(2)),
    }
    entry = data.get("policy_class")
    module, name = _class_name(entry) if _is_pickled(entry) else (None, entry)
    if (module, name) == _POLICY_CLASSES[algo] or entry in ("MlpPolicy", "MlpLstmPolicy"):
        policy_class: type
        if algo == "RecurrentPPO":
            from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

            policy_class = RecurrentActorCriticPolicy
        elif algo == "DQN":
            from stable_baselines3.dqn.policies import DQNPolicy

            policy_class = DQNPolicy
        else:
            from stable_baselines3.common.policies import ActorCriticPolicy

            policy_class = ActorCriticPolicy
        objects["policy_class"] = policy_class
    elif (module, name) in _POLICY_CLASSES.values():   # SB3's, but another algorithm's
        raise UsageError(f"{where}: the model's data names the policy class {name} but its "
                         f"other entries are {algo}'s, whose policy class is "
                         f"{_POLICY_CLASSES[algo][1]}")
    else:
        raise _Unsafe(f"{where}: policy class {module}.{name} is not SB3's "
                      f"{'.'.join(_POLICY_CLASSES[algo])}")
    objects["policy_kwargs"] = _policy_kwargs(data.get("policy_kwargs"), where,
                                              recurrent=algo == "RecurrentPPO")
    for key, default in _SCHEDULE_DEFAULTS.items():
        if _is_pickled(data.get(key)):
            objects[key] = _schedule(data[key], None)
            if objects[key] is None and key == "learning_rate":
                objects[key] = _schedule(data.get("lr_schedule"), None)
            if objects[key] is None:
                objects[key] = default
    for key in ("rollout_buffer_class", "replay_buffer_class"):
        entry = data.get(key)
        if _is_pickled(entry):
            expected: tuple[str, str] = (
                "stable_baselines3.common.buffers",
                "RolloutBuffer" if key.startswith("rollout") else "ReplayBuffer")
            recurrent = ("sb3_contrib.common.recurrent.buffers", "RecurrentRolloutBuffer")
            if algo == "RecurrentPPO" and _class_name(entry) == recurrent:
                expected = recurrent
            if _class_name(entry) != expected:
                raise _Unsafe(f"{where}: {key} is not SB3's {'.'.join(expected)}")
            objects[key] = None  # SB3 then builds its default buffer, that class
    if _is_pickled(data.get("train_freq")):
        objects["train_freq"] = (4, "step")  # DQN's default; only training reads it
    for key in _STATE_KEYS:
        if key in data:
            objects[key] = None
    unsafe = sorted(k for k, v in data.items() if _is_pickled(v) and k not in objects)
    if unsafe:
        raise _Unsafe(f"{where}: entries {', '.join(unsafe)} are stored only as pickles")
    return objects


#: The schedules SB3 rebuilds on loading, when stored as plain JSON: what each may be.
_SCHEDULE_RULES = {"learning_rate": ("a finite number >= 0", 0.0, True),
                   "clip_range": ("a finite number > 0", 0.0, False),
                   "clip_range_vf": ("null or a finite number > 0", 0.0, False)}


def _check_schedules(data: dict, where: str) -> None:
    """The training schedules stored as plain JSON are numbers SB3 and torch accept.

    They are training settings: predicting never reads them, and their values cannot be
    checked against the weights (the optimizer state's learning rate is overwritten by the
    schedule at SB3's next update). A pickled schedule is read from its readable fields
    (:func:`_schedule`; SB3's default where they hold no constant).

    Raises:
        ValueError: naming the field and what it accepts.
    """
    for key, (accepted, bound, closed) in _SCHEDULE_RULES.items():
        if key not in data or _is_pickled(data[key]):
            continue
        value = data[key]
        if value is None and key == "clip_range_vf":
            continue
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and (value >= bound if closed
                                                     else value > bound)):
            raise UsageError(f"{where}: the model's data field {key!r} is {short(value, 40)}; "
                             f"SB3 accepts {accepted} or a schedule it pickled")


def _net_arch(value: object, algo: str, where: str) -> tuple[list[int], list[int] | None]:
    """The hidden-layer widths ``(actor or Q-network, critic)`` a ``net_arch`` declares.

    SB3's defaults where it is absent: ``[64, 64]`` for both (the critic is ``None`` for DQN,
    which has none).

    Raises:
        ValueError: ``value`` is not a ``net_arch`` SB3 builds an MLP from.
    """
    def widths(v: object) -> TypeGuard[list[int]]:
        return isinstance(v, list) and all(
            isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)

    critic = algo != "DQN"
    if value is None:
        return [64, 64], ([64, 64] if critic else None)
    if critic and isinstance(value, list) and value and isinstance(value[0], dict):
        value = value[0]   # SB3 1.x's [dict(pi=.., vf=..)], which SB3 2.x reads so
    if widths(value):
        return list(value), (list(value) if critic else None)
    if (critic and isinstance(value, dict) and set(value) <= {"pi", "vf"}
            and all(widths(v) for v in value.values())):
        return list(value.get("pi", [])), list(value.get("vf", []))
    accepted = ("a list of layer widths" + (' or {"pi": [...], "vf": [...]}' if critic else ""))
    raise UsageError(f"{where}: policy_kwargs net_arch is {short(value, 60)}; SB3 builds an MLP "
                     f"from {accepted} (positive integers)")


def _read_weights(raw: bytes, where: str) -> dict[str, Any]:
    """The ``policy.pth`` state dict, read with ``torch.load(weights_only=True)``.

    Raises:
        ValueError: the zip has no ``policy.pth`` or it is not a dict of named tensors.
        _Unsafe: it holds objects other than tensors.
    """
    import torch

    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            if "policy.pth" not in archive.namelist():
                raise UsageError(f"{where}: not an SB3 model (the zip has no policy.pth, the "
                                 "policy's weights)")
            blob = archive.read("policy.pth")
    except _ZIP_ERRORS as exc:
        raise UsageError(f"{where}: not a readable zip archive ({exc})") from None
    try:
        state = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = " ".join(str(exc).split())[:160]
        raise _Unsafe(f"{where}: the weights hold objects other than tensors ({first})") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds on a damaged file
        message = " ".join(str(exc).split())[:160]
        raise UsageError(f"{where}: policy.pth is not a readable torch file "
                         f"({type(exc).__name__}: {message})") from None
    if not (isinstance(state, dict) and all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                            for k, v in state.items())):
        raise UsageError(f"{where}: policy.pth is not a state dict of named tensors (what SB3 "
                         "saves)")
    return state


def _check_weights(state: dict[str, Any], algo: str, kwargs: dict[str, Any], where: str,
                   continuous: bool, dim: int = OBS_DIM) -> None:
    """The weights are those of the policy class, spaces and ``net_arch`` the data declares.

    SB3's ``load_state_dict`` would refuse a mismatch too, but with torch's message about a
    key; this names what the file claims and what its weights are. The data's spaces were
    checked already (:func:`_check_spaces`): observations ``(OBS_DIM,)``, actions
    ``Discrete(2)`` or a ``Box`` of shape ``(1,)``.

    Raises:
        ValueError: naming the mismatch.
    """
    declared = _POLICY_CLASSES[algo][1]
    if any(k.startswith("q_net.") for k in state):
        held = "DQNPolicy"
    elif "lstm_actor.weight_ih_l0" in state and "action_net.weight" in state:
        held = "RecurrentActorCriticPolicy"
    elif "action_net.weight" in state:
        held = "ActorCriticPolicy"
    else:
        raise UsageError(f"{where}: policy.pth holds no SB3 MLP policy's weights (neither "
                         "action_net.* nor q_net.*)")
    if held != declared:
        raise UsageError(f"{where}: the model's data declares {algo} with the policy class "
                         f"{declared}, but policy.pth holds the weights of an SB3 {held}")

    def linear(prefix: str) -> list[tuple[str, Any]]:
        """The ``Linear`` weights of an ``nn.Sequential`` stored under ``prefix``, in order."""
        found = {}
        for key, value in state.items():
            match = re.fullmatch(re.escape(prefix) + r"(\d+)\.weight", key)
            if match:
                found[int(match.group(1))] = (key, value)
        return [found[i] for i in sorted(found)]

    if held == "DQNPolicy":
        layers = linear("q_net.q_net.")
        if not layers:
            raise UsageError(f"{where}: policy.pth holds no q_net.q_net.* layers")
        actor, head, critic = layers[:-1], layers[-1], None
    else:
        actor, critic = linear("mlp_extractor.policy_net."), linear("mlp_extractor.value_net.")
        head = ("action_net.weight", state["action_net.weight"])
    bad = next((k for k, w in [*actor, head, *(critic or [])] if w.ndim != 2), None)
    if bad is not None:
        raise UsageError(f"{where}: policy.pth's {bad} is not a linear layer's weight matrix")
    first_key, first = (actor or [head])[0]
    if held == "RecurrentActorCriticPolicy":   # the observation enters the actor's LSTM
        first_key, first = "lstm_actor.weight_ih_l0", state["lstm_actor.weight_ih_l0"]
    if first.ndim != 2 or first.shape[1] != dim:
        raise UsageError(f"{where}: the model declares an observation space of shape "
                         f"({dim},) but policy.pth's first layer ({first_key}) takes "
                         f"{first.shape[1] if first.ndim == 2 else '?'} inputs")
    space = "a Box of shape (1,)" if continuous else "Discrete(2)"
    outputs = 1 if continuous else 2
    if head[1].shape[0] != outputs:
        raise UsageError(f"{where}: the model declares the action space {space} but "
                         f"policy.pth's action head ({head[0]}) has {head[1].shape[0]} outputs "
                         f"(expected {outputs})")
    if held != "DQNPolicy" and ("log_std" in state) != continuous:
        raise UsageError(f"{where}: the model declares the action space {space} but policy.pth "
                         f"{'lacks' if continuous else 'holds'} a Gaussian's log_std (the "
                         "weights of a Box action)")
    arch, critic_arch = _net_arch(kwargs.get("net_arch"), algo, where)
    for what, want, got in (("actor" if critic is not None else "Q-network", arch, actor),
                            ("critic", critic_arch, critic)):
        widths = [w.shape[0] for _, w in got or []]
        if want is not None and widths != want:
            raise UsageError(f"{where}: policy_kwargs net_arch declares the {what}'s hidden "
                             f"layers {want}, but policy.pth's are {widths}")


def _algorithm(data: dict, where: str) -> str:
    """The algorithm whose ``data`` keys cover the file's (the smallest set first)."""
    keys = set(data)
    unknown = sorted(keys - set().union(*_DATA_KEYS.values()))
    if unknown:
        raise _Unsafe(f"{where}: the model's data has entries SB3's PPO, A2C and DQN do not "
                      f"write ({', '.join(unknown)})")
    for algo in ("A2C", "PPO", "DQN"):
        if keys <= _DATA_KEYS[algo]:
            missing = {"policy_class", "observation_space", "action_space"} - keys
            if missing:
                raise UsageError(f"{where}: not an SB3 model (no {', '.join(sorted(missing))})")
            entry = data.get("policy_class")
            named = _class_name(entry) if _is_pickled(entry) else (None, entry)
            if algo == "PPO" and (named == _POLICY_CLASSES["RecurrentPPO"]
                                  or entry == "MlpLstmPolicy"):
                return "RecurrentPPO"   # sb3-contrib's, on PPO's data keys
            return algo
    raise _Unsafe(f"{where}: the model's data mixes entries of different SB3 algorithms")


def _load_safely(path: Path, raw: bytes, names: list[str], data: dict[str, Any],
                 continuous: bool, said: str = "",
                 dim: int = OBS_DIM) -> BaseAlgorithm:
    """Load without unpickling (see the module docstring).

    ``names`` and ``data`` are the zip's members and its parsed ``data`` entry; ``said`` ends
    an action-space message (where the expected action kind came from).
    """
    where = str(path)
    extra = sorted(set(names) - _ZIP_MEMBERS)
    if extra:
        raise _Unsafe(f"{where}: the zip holds files SB3 does not write ({', '.join(extra)})")
    algo = _algorithm(data, where)
    _check_spaces(data, where, continuous, said, dim)
    objects = _custom_objects(algo, data, where, continuous, dim)
    _check_schedules(data, where)
    _check_weights(_read_weights(raw, where), algo, objects["policy_kwargs"], where, continuous,
                   dim)
    # every pickled entry has a stand-in, so SB3's json_to_data unpickles nothing (checked
    # again here); the .pth entries are read with torch.load(weights_only=True)
    if any(_is_pickled(value) and key not in objects for key, value in data.items()):
        raise _Unsafe(f"{where}: an entry is stored only as a pickle")
    try:
        return _algorithm_class(algo).load(io.BytesIO(raw), device="cpu",
                                           custom_objects=objects)
    except pickle.UnpicklingError as exc:
        first = " ".join(str(exc).split())[:160]
        raise _Unsafe(f"{where}: the weights hold objects other than tensors ({first})") from None
    except Exception as exc:  # noqa: BLE001 - SB3 and torch raise many kinds on a bad file
        message = " ".join(str(exc).split())[:200]
        raise UsageError(f"{where}: not a loadable SB3 {algo} model "
                         f"({type(exc).__name__}: {message})") from None


def _algorithm_class(algo: str) -> Any:
    """SB3's class of ``algo`` (sb3-contrib's for ``RecurrentPPO``)."""
    if algo == "RecurrentPPO":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError:
            raise UsageError("a RecurrentPPO policy needs sb3-contrib (pip install "
                             "'etc-envs[train]')") from None
        return RecurrentPPO
    import stable_baselines3 as sb3

    return getattr(sb3, algo)


def _load_trusted(path: Path, raw: bytes) -> BaseAlgorithm:
    """SB3's own loader (unpickles the file), trying PPO, A2C, DQN and RecurrentPPO in turn."""
    errors = []
    for name in _ALGORITHMS:
        try:
            return _algorithm_class(name).load(io.BytesIO(raw), device="cpu")
        except Exception as exc:  # noqa: BLE001 - SB3 raises many kinds on a class mismatch
            errors.append(f"{name}: {type(exc).__name__}")
    raise UsageError(f"{path} is not a loadable SB3 model ({'; '.join(errors)})")


def load_model(path: str | Path, *, trust: bool = False) -> BaseAlgorithm:
    """Load an SB3 PPO, A2C or DQN model zip trained on the agents' local observations.

    Without ``trust`` nothing in the file is unpickled (see the module docstring): the model
    is rebuilt for prediction from the readable settings, SB3's policy class and this
    package's spaces; training-only settings stored only as pickles (schedules other than
    constants, DQN's ``train_freq``) get SB3's defaults. Before SB3 sees the file its weights
    are checked against what its data declares: the policy class (an ``ActorCriticPolicy``'s
    keys for PPO and A2C, a ``DQNPolicy``'s for DQN), the observation space (the first
    layer's inputs), the action space (the action head's outputs, a Gaussian's ``log_std``
    for a ``Box``) and ``policy_kwargs`` ``net_arch`` (the hidden layers' widths); schedules
    stored as plain JSON must be numbers SB3 accepts. ``trust=True`` uses SB3's own loader,
    which runs any code stored in the file.

    The action space expected is a ``Box`` of shape ``(1,)`` (a threshold action) where the
    zip's :data:`POLICY_META` says ``"action": "threshold"``, else ``Discrete(2)``. A plain
    ``model.save()`` of a ``TriggerVecEnv(action="threshold")`` model has no
    :data:`POLICY_META`, so it is refused here (the message says so); :class:`LearnedTrigger`
    (``--policy``) loads it as a threshold policy, which runs given a base rule.

    Args:
        path: the model zip.
        trust: load with SB3's pickle loader (only for files from someone you trust).

    Returns:
        The SB3 model, on the CPU.

    Raises:
        ValueError: the file is missing, not a regular file, too large or a zip bomb
            (:func:`read_policy_zip`), not a loadable SB3 model or its weights are not all
            finite, its observation space is not a Box of shape ``(OBS_DIM,)`` or its
            action space not the one expected (above), its weights are not those its data
            declares, its :data:`POLICY_META` is malformed (:func:`read_policy_meta`), or
            (without ``trust``) it cannot be loaded without unpickling; that message names
            the opt-in.
    """
    return _load_with_meta(path, trust)[0]


def _load_with_meta(path: str | Path, trust: bool, infer: bool = False
                    ) -> tuple[BaseAlgorithm, dict[str, Any], bool]:
    """:func:`load_model` and :func:`read_policy_meta` of one read of the file.

    ``infer``: where the :data:`POLICY_META` names no action kind, take the one the model's
    action space declares (:func:`_declared_action`) rather than ``"binary"``.

    Returns:
        ``(model, meta, continuous)``: whether the policy's action is a threshold multiplier.
    """
    path = Path(path)
    raw = read_policy_zip(path)
    meta = _meta(raw, path)
    names, data = _read_data(raw, str(path))
    # the action kind: the metadata's, else (infer) the one the model's action space declares
    # (a plain model.save() of a TriggerVecEnv(action="threshold") model is a threshold policy)
    continuous = meta.get("action", _declared_action(data) if infer else "binary") == "threshold"
    if "action" in meta:
        said = f" (its {POLICY_META} says action {meta['action']!r})"
    elif _declared_action(data) == "threshold":   # (not infer)
        said = (f"; a threshold policy's zip says so in an {POLICY_META} member (\"action\": "
                "\"threshold\"; train.py writes it); without one, LearnedTrigger(path, "
                "base=SPEC) or --policy with --base SPEC loads it as one")
    else:
        said = ""
    dim = obs_dim(meta.get("observation", "default"))
    if not trust:
        try:
            model = _load_safely(path, raw, names, data, continuous, said, dim)
        except _Unsafe as exc:
            raise UsageError(f"{exc}; {TRUST_HINT}") from None
    else:
        model = _load_trusted(path, raw)
    import gymnasium as gym
    import torch

    if not all(bool(torch.isfinite(p).all()) for p in model.policy.parameters()):
        raise UsageError(f"{path}: the policy's weights hold NaN or infinite values (a "
                         "diverged or damaged model)")

    shape = getattr(model.observation_space, "shape", None)
    if not isinstance(model.observation_space, gym.spaces.Box) or shape != (dim,):
        raise UsageError(f"{path}: model observation space is {model.observation_space}, "
                         f"expected a Box of shape ({dim},)")
    action = model.action_space
    if continuous:
        if not (isinstance(action, gym.spaces.Box) and action.shape == (1,)):
            raise UsageError(f"{path}: model action space is {action}, expected a Box of "
                             f"shape (1,) (a threshold action){said}")
    elif not (isinstance(action, gym.spaces.Discrete) and int(action.n) == 2
              and int(action.start) == 0):
        raise UsageError(f"{path}: model action space is {action}, expected Discrete(2) "
                         f"(hold / broadcast){said}")
    return model, meta, continuous


def read_policy_meta(path: str | Path) -> dict[str, Any]:
    """What a policy zip says besides its weights (``{}`` for a plain SB3 zip).

    Keys written by ``train.py``, each optional and checked here: ``action``
    (``"binary"`` / ``"threshold"``), ``action_range`` (``R`` of the multiplier ``R^a``, a
    number in ``[MIN_ACTION_RANGE, MAX_ACTION_RANGE]``), ``hold`` (``"zero"`` /
    ``"first_order"``), ``price`` (λ, a number >= 0, or null), ``base_family``
    (``"predictive"`` / ``"mixed"``, or null), ``bases`` (``{scenario: SPEC}``: the base rule
    it was trained on per scenario, each a ``predictive`` or ``mixed`` SPEC) and ``features``
    (the observation table it saw, a list of feature names). Other keys (``trained_on``,
    ``selected``, notes) are records, not read.

    Raises:
        ValueError: the file is not a policy zip (:func:`read_policy_zip`), or its
            :data:`POLICY_META` is not a JSON object of this version; the message names the
            field and what it accepts.
    """
    return _meta(read_policy_zip(path), Path(path))


def _meta(raw: bytes, path: Path) -> dict[str, Any]:
    """:func:`read_policy_meta` of a zip already read (and checked) into memory."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            if POLICY_META not in archive.namelist():
                return {}
            text = archive.read(POLICY_META)
    except _ZIP_ERRORS as exc:
        raise UsageError(f"{path}: not a readable zip archive ({exc})") from None
    meta = _json_object(text, f"{path}: {POLICY_META}")
    where = f"{path}: {POLICY_META}"

    def refuse(key: str, accepted: str) -> UsageError:
        return UsageError(f"{where} field {key!r} must be {accepted}, got "
                          f"{short(meta[key], 60)}")

    if "action" in meta:
        meta["action"] = ActionKind.parse(meta["action"], f"{where} field 'action'").value
    if meta.get("hold") is not None:
        meta["hold"] = Hold.parse(meta["hold"], f"{where} field 'hold' (or null)").value
    features = meta.get("features")
    if features is not None:
        if not (isinstance(features, list) and all(isinstance(f, str) for f in features)):
            raise refuse("features", "a list of the observation's feature names")
        if features == list(observation_features("feedback")):
            meta["observation"] = "feedback"   # the table with channel feedback appended
        elif features != list(OBSERVATION_FEATURES):
            raise UsageError(f"{path}: trained on another observation table ({len(features)} "
                             f"features; this version has {OBS_DIM}, or {obs_dim('feedback')} "
                             "with channel feedback)")
    if "action_range" in meta:
        value = meta["action_range"]
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                and MIN_ACTION_RANGE <= value <= MAX_ACTION_RANGE):   # (False for NaN)
            raise refuse("action_range", f"a number in [{MIN_ACTION_RANGE:g}, "
                                         f"{MAX_ACTION_RANGE:g}] (R: the multiplier R^a "
                                         "spans [1/R, R])")
    price = meta.get("price")
    if price is not None and not (isinstance(price, (int, float)) and not isinstance(
            price, bool) and math.isfinite(price) and price >= 0):
        raise refuse("price", "a finite number >= 0 (λ) or null")
    if meta.get("base_family") not in (None, *_BASE_FAMILIES):
        raise refuse("base_family", "'predictive', 'mixed' or null")
    if "bases" in meta:
        _bases(meta["bases"], where)
    return meta


#: The policy families that are a threshold action's base rule (those with a ``rule()``).
_BASE_FAMILIES = families.names(base=True)


def _bases(value: object, where: str) -> dict[str, ThresholdRule]:
    """The base rules of a :data:`POLICY_META` ``bases`` field ``{scenario: SPEC}``.

    Only ``predictive`` and ``mixed`` SPECs are parsed (a rule with a threshold); any other
    family is refused before parsing, so a SPEC here never names a file to load.

    Raises:
        ValueError: naming the field, the scenario and what it accepts.
    """
    from etc_envs.baselines.spec import parse_policy

    accepted = ("an object {scenario: SPEC} of predictive:DELTA[,leader=C] or "
                "mixed:SIGMA,C0[,leader=C] rules")
    if not isinstance(value, dict):
        raise UsageError(f"{where} field 'bases' must be {accepted}, got {short(value, 60)}")
    rules = {}
    for name, spec in value.items():
        family = spec.partition(":")[0].strip() if isinstance(spec, str) else None
        if family not in _BASE_FAMILIES:
            raise UsageError(f"{where} field 'bases': scenario {short(name, 40)} has "
                             f"{short(spec, 60)}, not a base rule; the field must be "
                             f"{accepted} (etc, periodic, lookahead and the rest hold no "
                             "threshold)")
        try:
            # a base family's class has rule() (families: base=True), checked just above
            rules[name] = cast(Any, parse_policy(spec)).rule()
        except ValueError as exc:
            raise UsageError(f"{where} field 'bases': scenario {short(name, 40)}: "
                             f"{exc}") from None
    return rules


class LearnedTrigger(TriggerPolicy):
    """Each agent feeds its own local observation to the shared policy and acts on it.

    A binary policy's action is the broadcast decision. A threshold policy's action scales
    its base rule's threshold (:mod:`etc_envs.actions`); the base rule comes from the zip
    (the rule it was trained on, per scenario), from ``base=``, or, in the benchmark, from
    the benchmark's own tuning of the zip's ``base_family`` at its λ (on tuning seeds). The
    zip also carries the hold the policy was trained on (:attr:`hold`), which
    :func:`etc_envs.experiments.metrics.evaluate` applies.

    A threshold model saved by a plain ``model.save()`` (no :data:`POLICY_META`) is one too
    (its action space is a ``Box`` of shape ``(1,)``): it holds no base rule, so it runs
    only with ``base=`` (``--base``), on that rule's hold and the action range ``4``
    (``TriggerVecEnv``'s default).

    Its network runs on one torch thread (:meth:`act`).

    Args:
        path: a model zip trained on :class:`etc_envs.envs.sb3_vec_env.TriggerVecEnv`
            (observation ``(OBS_DIM,)``, action ``Discrete(2)`` or ``Box(−1, 1, (1,))``).
        deterministic: take the policy's most likely action.
        trust: load the zip with SB3's pickle loader (see :func:`load_model`).
        base: the base rule of a threshold policy for every scenario (a
            :class:`~etc_envs.actions.ThresholdRule`, or a trigger with a ``rule()`` method),
            instead of the zip's.

    Raises:
        ValueError: see :func:`load_model`.
    """

    #: Learned policies of one hold run as one batch (:meth:`_stack`): the simulator steps
    #: once for all of them, each network sees its own rows.
    stackable = True

    def __init__(self, path: str | Path, deterministic: bool = True, *,
                 trust: bool = False, base: Any = None) -> None:
        self.model, self.meta, self._continuous = _load_with_meta(path, trust, infer=True)
        self.deterministic = deterministic
        self.spec = str(path)
        self.hold = self.meta.get("hold")
        self.price = self.meta.get("price")
        self.base_family = self.meta.get("base_family")
        self.bases: dict[str, ThresholdRule] = {}
        if self._continuous and "bases" in self.meta:
            self.bases = _bases(self.meta["bases"], f"{path}: {POLICY_META}")
        self.base = _as_rule(base)
        self._range = float(self.meta.get("action_range", 4.0))
        #: the observation table it was trained on (``"feedback"``: channel feedback appended)
        self.observation = self.meta.get("observation", "default")
        self._dim = obs_dim(self.observation)
        #: a recurrent policy (sb3-contrib's RecurrentPPO): :meth:`act` carries its LSTM
        #: state from call to call and resets it where an episode starts
        self.recurrent = hasattr(self.model.policy, "lstm_actor")
        self._state: Any = None
        self._direct: bool | None = None   # act() runs the layers itself (set on first use)
        self._layers: list[tuple[Any, Any, Any]] | None = None   # (see _plain_layers)

    @property
    def continuous(self) -> bool:
        """Whether the policy's action is a threshold multiplier (see :func:`load_model`)."""
        return self._continuous

    def stack_key(self) -> tuple[Any, ...]:
        """What learned policies share to run as one batch: the link hold."""
        return (LearnedTrigger, self.hold)

    @classmethod
    def _stack(cls, policies: Any, repeats: int  # type: ignore[override]
               ) -> StackedLearned:   # a callable over the members' models, no TriggerPolicy
        """One policy applying ``policies[k]`` (bound to the scenario) to rows ``k·repeats …``."""
        return StackedLearned(policies, repeats)

    def for_scenario(self, scenario: Any, fallback: Any = None, *,
                     base: Any = None) -> LearnedTrigger:
        """This policy with its base rule for ``scenario`` bound (a binary one: itself).

        The base is ``base`` if given, else the constructor's ``base=``, else the zip's rule
        for the scenario's name, else ``fallback``; the bound policy runs on that rule's hold
        (the zip's where the rule names none).

        Raises:
            ValueError: a threshold policy with no base rule for the scenario.
        """
        if not self.continuous:
            return self
        name = getattr(scenario, "name", str(scenario))
        rule = (_as_rule(base) or self.base or self.bases.get(name) or _as_rule(fallback))
        if rule is None and not self.meta:
            raise UsageError(
                f"{self.spec} is a threshold policy (action space Box of shape (1,)) saved "
                f"without an {POLICY_META} member (train.py writes it: action, bases "
                "{scenario: SPEC}, action_range, hold), so it holds none for scenario "
                f"{name!r}; give it a base rule: --base SPEC (e.g. --base predictive:0.002), "
                "base=SPEC in Python")
        if rule is None:
            known = ", ".join(sorted(self.bases)) or "none"
            raise UsageError(
                f"{self.spec} scales a base rule's threshold and holds none for scenario "
                f"{name!r} (it holds rules for: {known}); give it a "
                f"{self.base_family or 'predictive'} rule tuned for that scenario: --base SPEC "
                "on the command line (e.g. --base predictive:0.002), base=SPEC in Python")
        bound = copy.copy(self)
        bound.base = rule
        bound.hold = rule.hold or self.meta.get("hold")   # the protocol the rule was tuned on
        return bound

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        if self.continuous and self.base is None:
            raise UsageError(f"{self.spec} needs a base rule: call for_scenario(scenario) first")
        obs = observe(sim, self.base, self.observation).reshape(-1, self._dim)
        action = self.act(obs, episode_starts(sim)).reshape(sim.num_envs, sim.n + 1)
        if not self.continuous:
            return action.astype(bool)
        return Action("threshold", self.base, self._range).send_mask(sim, action)

    def act(self, obs: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
        """The policy's actions for a batch of observations ``(N, OBS_DIM)``.

        A recurrent policy keeps one LSTM state per row from call to call; ``starts``
        ``(N,)`` bool marks the rows whose episode starts now (their state is reset first;
        :func:`episode_starts` of a simulator). It is reset whole when the number of rows
        changes, and with ``starts=None`` every row starts afresh.

        Exactly ``model.predict(obs, deterministic=self.deterministic)[0]``. For the
        deterministic action of an actor-critic MLP (PPO's and A2C's ``MlpPolicy``, what
        ``train.py`` saves) the same layers run directly: SB3's ``predict`` costs ~0.5 ms of
        bookkeeping per call (switching the modules' training mode, building a distribution
        object), more than a small team's simulator step, and a policy is asked once per step.

        Either way the network runs on one torch thread: each call sets
        ``torch.set_num_threads(1)`` and restores the caller's count when it returns (a
        64-unit MLP on a few hundred rows is slower on several threads).
        """
        import torch

        policy = self.model.policy
        if self._direct is None:
            from stable_baselines3.common.policies import ActorCriticPolicy

            self._direct = (self.deterministic and type(policy) is ActorCriticPolicy
                            and not policy.squash_output and not policy.use_sde)
            policy.set_training_mode(False)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            if self.recurrent:
                return self._act_recurrent(obs, starts)
            if not self._direct:
                return np.asarray(self.model.predict(obs, deterministic=self.deterministic)[0])
            return self._forward(policy, obs)
        finally:
            torch.set_num_threads(threads)

    def _act_recurrent(self, obs: np.ndarray, starts: np.ndarray | None) -> np.ndarray:
        """:meth:`act` of a recurrent policy: its LSTM state carried, reset at starts."""
        rows = len(obs)
        if starts is None or self._state is None or self._state[0].shape[1] != rows:
            starts = np.ones(rows, dtype=bool)
            self._state = None
        action, self._state = self.model.predict(obs, state=self._state,
                                                 episode_start=np.asarray(starts, dtype=bool),
                                                 deterministic=self.deterministic)
        return np.asarray(action)

    def reset(self, sim: Any = None, indices: np.ndarray | None = None) -> None:
        """Forget a recurrent policy's LSTM state (the next call starts every row afresh).

        ``indices`` (the batch rows a partial reset restarts) is accepted for the policy
        interface; the whole state is forgotten either way (rows whose episode goes on then
        start their memory afresh too; each row's own episode start, ``sim.steps == 0``,
        resets it in :meth:`act` as well).
        """
        self._state = None

    def _forward(self, policy: Any, obs: np.ndarray) -> np.ndarray:
        """The actor's deterministic action, layer by layer (see :meth:`act`)."""
        import torch

        if self._layers is None:
            self._layers = _plain_layers(policy)
        with torch.no_grad():
            if self._layers:   # the modules' own kernels, without nn.Module's call wrappers
                x = torch.as_tensor(obs).float().flatten(1)
                for weight, bias, activation in self._layers:
                    x = torch.nn.functional.linear(x, weight, bias)
                    if activation is not None:
                        x = activation(x)
                out = x
            else:
                features = policy.extract_features(torch.as_tensor(obs),
                                                   policy.pi_features_extractor)
                out = policy.action_net(policy.mlp_extractor.forward_actor(features))
            if self.continuous:   # the Gaussian's mode is its mean, clipped to the space
                space = policy.action_space
                return np.clip(out.numpy(), space.low, space.high)
            # the categorical's mode: argmax of its probabilities, as SB3 takes it
            return torch.distributions.Categorical(logits=out, validate_args=False).probs \
                .argmax(dim=1).numpy()


def _plain_layers(policy: Any) -> list[tuple[Any, Any, Any]]:
    """The actor as ``(weight, bias, activation)`` per linear layer, or ``[]`` if it is not plain.

    Plain: a flattening feature extractor on a non-image box, a policy net of ``Linear``
    layers each followed by at most one ``Tanh`` or ``ReLU``, a ``Linear`` action head (SB3's
    ``MlpPolicy``). Running ``F.linear`` and the activation on the same tensors is what the
    modules' ``forward`` does, so the actions are bit for bit those of the modules.
    """
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.preprocessing import is_image_space
    from stable_baselines3.common.torch_layers import FlattenExtractor

    nn = torch.nn
    space = policy.observation_space
    if (not isinstance(policy.pi_features_extractor, FlattenExtractor)
            or not isinstance(space, spaces.Box) or is_image_space(space)
            or not isinstance(policy.action_net, nn.Linear)):
        return []
    activations = {nn.Tanh: torch.tanh, nn.ReLU: torch.relu}
    layers: list[tuple[Any, Any, Any]] = []
    for module in policy.mlp_extractor.policy_net:
        if isinstance(module, nn.Linear):
            layers.append((module.weight, module.bias, None))
        elif type(module) in activations and layers and layers[-1][2] is None:
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, activations[type(module)])
        else:
            return []
    return [*layers, (policy.action_net.weight, policy.action_net.bias, None)]


def episode_starts(sim: Simulator) -> np.ndarray:
    """``(B·(n+1),)`` bool, row ``b·(n+1) + i``: the rows whose episode starts now.

    A team at step 0 (just reset) starts; a recurrent policy resets its LSTM state there.
    """
    return np.repeat(sim.steps == 0, sim.n + 1)


class StackedLearned:
    """Learned policies of one hold on one batch (``evaluate_many`` builds it).

    Block ``k`` of ``repeats`` episodes follows ``policies[k]``. Each network sees exactly
    the rows of its own block, as many as it would alone, so its actions are what it gives
    alone on the same episodes; the observations' shared features are computed once and
    feature 12 once per base rule (:func:`~etc_envs.observation.observe_bases`), and the
    simulator steps once for all.

    Raises:
        ValueError: the policies differ in their hold, or a threshold policy has no base
            rule (bind it first, ``for_scenario``).
    """

    stackable = False

    def __init__(self, policies: Any, repeats: int) -> None:
        self.members = list(policies)
        self.repeats = int(repeats)
        if len({p.hold for p in self.members}) != 1:
            raise UsageError("stacked learned policies need one hold")
        if any(p.continuous and p.base is None for p in self.members):
            raise UsageError("a threshold policy needs its base rule bound before stacking")
        self.hold = self.members[0].hold
        self.spec = "stack[" + "; ".join(p.spec for p in self.members) + "]"
        # blocks that share what their observations and send masks depend on
        self._groups: dict[tuple[Any, ...], list[int]] = {}
        for k, p in enumerate(self.members):
            key = (p.base, p.continuous, p._range if p.continuous else None,   # by value
                   p.observation)
            self._groups.setdefault(key, []).append(k)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        b, n1 = sim.num_envs, sim.n + 1
        if b != self.repeats * len(self.members):
            raise UsageError(f"a stack of {len(self.members)} policies x {self.repeats} "
                             f"episodes needs {self.repeats * len(self.members)} "
                             f"environments, got {b}")
        out = np.zeros((b, n1), dtype=bool)
        groups = list(self._groups.values())
        observations: list[np.ndarray] = [np.empty(0)] * len(groups)
        for table in dict.fromkeys(self.members[ks[0]].observation for ks in groups):
            mine = [g for g, ks in enumerate(groups) if self.members[ks[0]].observation == table]
            for g, obs in zip(mine, observe_bases(sim, [self.members[groups[g][0]].base
                                                        for g in mine], table), strict=True):
                observations[g] = obs
        starts = episode_starts(sim).reshape(b, n1)
        for ks, obs in zip(groups, observations, strict=True):
            first = self.members[ks[0]]
            actions = np.zeros((b, n1))
            for k in ks:
                rows = slice(k * self.repeats, (k + 1) * self.repeats)
                act = self.members[k].act(obs[rows].reshape(-1, self.members[k]._dim),
                                          starts[rows].ravel())
                actions[rows] = np.asarray(act).reshape(self.repeats, n1)
            mask = (Action("threshold", first.base, first._range).send_mask(sim, actions)
                    if first.continuous else actions.astype(bool))
            for k in ks:
                rows = slice(k * self.repeats, (k + 1) * self.repeats)
                out[rows] = mask[rows]
        return out


def _as_rule(base: Any) -> ThresholdRule | None:
    """A :class:`ThresholdRule` from a rule, a trigger with ``rule()`` or a SPEC (or None)."""
    if base is None or isinstance(base, ThresholdRule):
        return base
    if isinstance(base, str):
        from etc_envs.baselines.spec import parse_policy

        base = parse_policy(base)
    if not callable(getattr(base, "rule", None)):
        raise UsageError(f"a base rule must be predictive or mixed (a rule with a threshold), "
                         f"got {getattr(base, 'spec', base)!r}")
    return base.rule()


#: The policy shipped with the package (see ``baselines/pretrained/README.md``).
PRETRAINED = Path(__file__).resolve().parent / "pretrained" / "ppo_trigger.zip"
_SHIPPED_HINT = ("the shipped policies load by name from any directory: --policy pretrained, "
                 "or pretrained:NAME for the others (python -c 'from etc_envs.baselines."
                 "learned import pretrained_policies; print(list(pretrained_policies()))' "
                 f"lists them; they are in {PRETRAINED.parent})")


def pretrained_policies() -> dict[str, Path]:
    """The policies shipped with the package, by name (``--policy pretrained:NAME``).

    ``ppo_trigger`` is the default (``--policy pretrained``); the front's per-λ policies are
    named by their zip without the ``ppo_trigger_`` prefix (``lambda0.001_seed1``), the
    generalisation run's as ``generalization_<zip name>``.
    """
    folder = PRETRAINED.parent
    names = {"ppo_trigger": PRETRAINED} if PRETRAINED.is_file() else {}
    for path in sorted((folder / "front").glob("*.zip")):
        names[path.stem.removeprefix("ppo_trigger_")] = path
    for path in sorted((folder / "front" / "generalization").glob("*.zip")):
        names[f"generalization_{path.stem}"] = path
    return names


def pretrained_path(name: str = "ppo_trigger") -> Path:
    """The zip of the shipped policy ``name`` (see :func:`pretrained_policies`).

    Raises:
        ValueError: no shipped policy has that name (the message lists the names).
    """
    shipped = pretrained_policies()
    if name not in shipped:
        raise UsageError(f"no shipped policy named {name[:60]!r}; the names are: "
                         f"{', '.join(shipped) or 'none (the package ships no models)'}")
    shape = read_model_data(shipped[name]).get("observation_space", {}).get("_shape")
    if isinstance(shape, list) and shape != [OBS_DIM]:
        raise UsageError(f"shipped policy {name!r} was trained by an earlier release on "
                         f"{shape[0]} observation features (this version has {OBS_DIM}); it "
                         "is kept as the record of its report (pretrained/front/README.md) "
                         "and cannot run here; --policy pretrained runs on this version")
    return shipped[name]


def pretrained_config() -> dict:
    """The training config saved beside the pretrained policy (``{}`` when absent)."""
    path = PRETRAINED.with_name("config.json")
    return json.loads(path.read_text()) if path.is_file() else {}
