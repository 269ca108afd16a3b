"""Run folders and the files a training run writes: atomic writes, checkpoints, resume points.

Everything here is file plumbing shared by ``train.py``, ``sweep.py`` and
:mod:`etc_envs.training`: a folder per run that never escapes ``--out``, JSON and model zips
written atomically (a temporary name, then a rename), and resume points read from saved zips
without unpickling anything.
"""

from __future__ import annotations

import _thread
import io
import os
import re
import signal
import sys
import threading
import zipfile
from pathlib import Path
from typing import IO, Any, NamedTuple

from etc_envs import checks
from etc_envs.baselines.learned import POLICY_META, read_model_data
from etc_envs.checks import UsageError, json_text, write_atomic

__all__ = ["interruptible", "Terminated", "EXIT_TERMINATED", "check_output_dir", "write_atomic",
           "write_json", "save_model_atomic", "unique_run_dir", "lock_run_dir",
           "make_staging_dir", "remove_stale_staging", "ResumePoint", "read_checkpoint",
           "find_resume_point", "AtomicCheckpoint", "rollout_progress_bar"]

#: The lock file a running ``train.py`` holds in its run folder (:func:`lock_run_dir`).
LOCK_NAME = ".lock"


#: Exit status after SIGTERM (128 + 15, what a shell reports for a process SIGTERM ended).
EXIT_TERMINATED = 128 + int(signal.SIGTERM)


class Terminated(SystemExit):
    """SIGTERM, raised in the main thread by the handler :func:`interruptible` installs.

    A :class:`SystemExit` (exit status :data:`EXIT_TERMINATED`), so it is no ``Exception``:
    no ``except Exception`` takes it for an error, while every ``finally`` and context
    manager on the way out runs, as for Ctrl-C (a staging folder is removed, a lock
    released, Ray stopped).
    """

    def __init__(self) -> None:
        super().__init__(EXIT_TERMINATED)


def _on_sigterm(signum: int, frame: object) -> None:
    """Raise :class:`Terminated`; a second SIGTERM (during the clean-up) ends the process."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    raise Terminated


def _keep_interrupts(unraisable: Any) -> None:
    """``sys.unraisablehook``: a Ctrl-C that landed where Python ignores exceptions, again.

    A SIGINT whose ``KeyboardInterrupt`` is raised inside a weakref callback or a ``__del__``
    (importlib's module-lock callback, while a module imports lazily) is printed as
    "Exception ignored" and lost: the run went on to the end. It is raised again in the main
    thread (:func:`_thread.interrupt_main`), where it unwinds; anything else goes to the
    previous hook. It is raised from another thread, a moment later: raised here, inside the
    hook, it would be ignored again.
    """
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        threading.Timer(0.01, _thread.interrupt_main).start()
        return
    _PREVIOUS_UNRAISABLE(unraisable)


_PREVIOUS_UNRAISABLE = sys.unraisablehook


def interruptible() -> None:
    """Make SIGINT and SIGTERM unwind this process cleanly, even if SIGINT started ignored.

    A shell without job control starts a background command (``train.py &`` in a script)
    with SIGINT ignored, and Python then never raises ``KeyboardInterrupt``: a run told to
    stop went on to the end. The commands call this first, so SIGINT is always one line
    ``PROG: interrupted`` and exit 130. SIGTERM (``kill PID``, a job scheduler, a container
    stopping) would end the process at once, leaving the hidden staging folder of
    ``benchmark`` or ``plot paper`` beside ``--out``; it now raises :class:`Terminated`,
    which unwinds like Ctrl-C and exits with status :data:`EXIT_TERMINATED` (143). A SIGTERM
    handler someone else installed (Ray's, a test runner's) and an ignored SIGTERM are left
    as they are. SIGKILL cannot be caught: what it leaves is removed by the next run
    (:func:`remove_stale_staging`; a run folder's ``.lock`` never blocks,
    :func:`lock_run_dir`). A Ctrl-C raised where Python ignores exceptions (a weakref
    callback during an import) is raised again where it unwinds (:func:`_keep_interrupts`).
    Only the main thread may set handlers; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    sys.unraisablehook = _keep_interrupts   # a Ctrl-C Python would ignore is not lost
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_sigterm)


def check_output_dir(path: object, flag: str, *, must_exist: bool = False) -> Path:
    """A folder that exists or can be created, and that this process may write in.

    Nothing is created; the nearest existing ancestor of a missing folder must be a writable
    directory.

    Raises:
        ValueError: the path is empty, is (or lies below) a file, is missing while
            ``must_exist``, or is not writable.
    """
    if not isinstance(path, str) or not path.strip():
        raise UsageError(f"{flag} must be a folder path, got {path!r}")
    target = Path(path).absolute()
    limit = _name_max(target)
    long = next((part for part in target.parts if len(os.fsencode(part)) > limit), None)
    if long is not None:
        raise UsageError(f"{flag}: the folder name {long[:40]!r}… has {len(long)} characters; "
                         f"this file system takes at most {limit}")
    if target.exists():
        if not target.is_dir():
            raise UsageError(f"{flag} {path} is not a directory")
    elif must_exist:
        raise UsageError(f"{flag} {path}: no such directory")
    else:
        target = next(p for p in target.parents if p.exists())
        if not target.is_dir():
            raise UsageError(f"{flag} {path} cannot be created: {target} is not a directory")
    if not os.access(target, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: {target} is not writable")
    return Path(path)


def _name_max(path: Path) -> int:
    """The longest file name (bytes) the file system of ``path``'s nearest ancestor takes."""
    here = next((p for p in path.parents if _exists(p)), Path("/"))
    try:
        return int(os.pathconf(here, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):
        return 255


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:   # a name too long for the file system, say
        return False


def write_json(path: Path, obj: Any, *, sanitise: bool = False, indent: int = 2) -> None:
    """Write strict JSON atomically (:func:`etc_envs.checks.write_json`).

    NumPy values become numbers and paths text; ``sanitise``: a non-finite float is written
    as null and any other object as its text, else both are refused.

    Raises:
        ValueError: ``obj`` holds a non-finite number and ``sanitise`` is off.
        TypeError: ``obj`` holds an object JSON has no form for and ``sanitise`` is off.
    """
    checks.write_json(path, obj, indent=indent, nonfinite="null" if sanitise else "error",
                      default=str if sanitise else None)


def save_model_atomic(model: Any, path: Path, meta: dict[str, Any] | None = None) -> None:
    """``model.save`` to a temporary file in ``path``'s folder, then rename onto ``path``.

    Args:
        model: the SB3 model.
        path: the zip to write.
        meta: written into the zip as the JSON member :data:`POLICY_META` (what
            :class:`etc_envs.baselines.LearnedTrigger` reads: action kind, hold, base rules).
    """
    buffer = io.BytesIO()
    model.save(buffer)
    if meta is not None:
        with zipfile.ZipFile(buffer, "a", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(POLICY_META, json_text(meta, indent=1, sort_keys=True,
                                                    nonfinite="error"))
    write_atomic(path, buffer.getvalue())


def unique_run_dir(out: Path, name: str) -> Path:
    """Create and return ``out/name``, or ``out/name-2``, ``-3``, ... if that exists.

    ``mkdir`` without ``exist_ok`` is atomic, so two runs started in the same second (the
    run name holds the time in seconds) never share a folder.

    Raises:
        ValueError: ``name`` is not a plain folder name (it would leave ``out``).
        OSError: the folder cannot be created.
    """
    if not (re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", name) and len(name) <= 240):
        raise UsageError(f"run name {name!r} is not a plain folder name")
    out.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        path = out / (name if k == 1 else f"{name}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RuntimeError(f"could not create a run folder for {name} in {out}")


def lock_run_dir(run_dir: Path) -> IO[bytes] | None:
    """Hold an exclusive lock on ``run_dir`` for as long as the returned file stays open.

    The lock is ``fcntl.flock`` on ``run_dir/.lock`` (created if missing, never removed:
    removing it would let a third process lock a new file while a second still holds the
    old one), taken without waiting; it ends when the file is closed or the process exits,
    however it exits. A killed ``train.py`` (``kill -9``, the OOM killer, a lost machine's
    process gone) leaves the ``.lock`` file but not the lock: the kernel drops the lock
    with the process, so ``--resume`` of its folder works at once (only a live process
    holding it blocks). Where ``fcntl`` does not exist (Windows) nothing is locked.

    Returns:
        The open lock file (keep a reference to it), or ``None`` without ``fcntl``.

    Raises:
        ValueError: another process holds the lock (one line naming the folder).
        OSError: the lock file cannot be created.
    """
    try:
        import fcntl
    except ImportError:   # pragma: no cover - Windows
        return None
    handle = open(run_dir / LOCK_NAME, "ab")  # noqa: SIM115 - held open by the caller
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise UsageError(f"{run_dir} is in use by another train.py (a live process holds "
                         f"the lock on {run_dir / LOCK_NAME}; a .lock left by a killed run "
                         "does not block); wait for that run to end") from None
    return handle


#: A staging folder's name: ``.<out-name>.<host>.<pid>.<random>.tmp`` (:func:`make_staging_dir`).
_STAGING = re.compile(r"\.(?P<host>[A-Za-z0-9-]{1,63})\.(?P<pid>[0-9]{1,10})\.[a-z0-9_]{8}\.tmp")


def _host() -> str:
    """This machine's name as it goes into a staging folder's name (letters, digits, ``-``)."""
    import socket

    name = re.sub(r"[^A-Za-z0-9-]+", "-", socket.gethostname().split(".")[0])
    return name.strip("-")[:63] or "host"


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this machine (another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    return True


def remove_stale_staging(parent: Path, name: str) -> list[Path]:
    """Remove the staging folders of ``name`` in ``parent`` whose process is gone.

    A command killed with SIGKILL (or by the OOM killer) cannot clean up, and leaves its
    staging folder (:func:`make_staging_dir`) beside ``--out``; the next one with that
    ``--out`` calls this. A folder is removed only when its name says it was made on this
    machine (the host in it) by a process that no longer exists: a live process's folder,
    and another machine's on a shared file system, are never touched. (A reused process id
    keeps a stale folder, never the other way round.)

    Returns:
        The folders removed.
    """
    import shutil

    removed = []
    head, host = f".{name}", _host()
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    for entry in entries:
        match = _STAGING.fullmatch(entry.name[len(head):]) if entry.name.startswith(head) \
            else None
        if (match is None or match["host"] != host or int(match["pid"]) == os.getpid()
                or _alive(int(match["pid"])) or not entry.is_dir(follow_symlinks=False)):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed.append(Path(entry.path))
    return removed


def make_staging_dir(parent: Path, name: str) -> Path:
    """Create the hidden staging folder of an output folder ``name`` in ``parent``.

    Its name, ``.<name>.<host>.<pid>.<random>.tmp``, says which process owns it, so stale
    folders of killed processes are removed first (:func:`remove_stale_staging`). SIGTERM
    and Ctrl-C unwind the caller's clean-up (:func:`interruptible`); only SIGKILL leaves one,
    until the next run with that output folder.

    Raises:
        OSError: ``parent`` is not writable.
    """
    import tempfile

    remove_stale_staging(parent, name)
    return Path(tempfile.mkdtemp(prefix=f".{name}.{_host()}.{os.getpid()}.", suffix=".tmp",
                                 dir=parent))


class ResumePoint(NamedTuple):
    """A saved model a run continues from (read without unpickling anything)."""

    path: Path
    num_timesteps: int
    n_updates: int
    params: dict


def read_checkpoint(path: Path) -> ResumePoint:
    """Read a model zip of this run without unpickling: its JSON ``data`` and its weights.

    The step counters come from the zip's plain JSON ``data``; the policy and optimizer
    state from its ``.pth`` entries, read with ``torch.load(weights_only=True)``.

    Raises:
        ValueError: the file is damaged (cut short, not a zip, bad JSON, missing entries,
            weights that are not plain tensors, or a tensor with NaN or infinite values).
    """
    import torch

    data = read_model_data(path)
    steps = data.get("num_timesteps")
    updates = data.get("_n_updates", 0)
    for name, value in (("num_timesteps", steps), ("_n_updates", updates)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise UsageError(f"{path}: {name} is {value!r}, not a count")
    params = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for name in ("policy", "policy.optimizer"):
                with archive.open(f"{name}.pth") as fh:
                    params[name] = torch.load(io.BytesIO(fh.read()), map_location="cpu",
                                              weights_only=True)
    except KeyError as exc:
        raise UsageError(f"{path}: incomplete model zip ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - zipfile, zlib and torch raise many kinds
        message = " ".join(str(exc).split())[:160]
        raise UsageError(f"{path}: unreadable weights ({type(exc).__name__}: {message})") \
            from None
    bad = _non_finite(params)
    if bad:
        raise UsageError(f"{path}: {bad} holds NaN or infinite values (a diverged or damaged "
                         "model)")
    return ResumePoint(path, steps, updates, params)


def _non_finite(obj: Any, where: str = "") -> str | None:
    """The name of the first floating-point tensor in ``obj`` with a NaN or infinity."""
    import torch

    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point() or obj.is_complex():
            return None if bool(torch.isfinite(obj).all()) else where or "a tensor"
        return None
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    else:
        return None
    for key, value in items:
        bad = _non_finite(value, f"{where}.{key}" if where else str(key))
        if bad:
            return bad
    return None


def find_resume_point(run_dir: Path, tag: str, *,
                      skipped: list[str] | None = None) -> ResumePoint | None:
    """The most-trained zip of ``tag`` in ``run_dir`` that loads: model, checkpoint or snapshot.

    Damaged files (a save cut short by Ctrl-C or a full disk) are skipped with a warning on
    stderr naming each (or, given ``skipped``, a line appended there for the caller to print
    once its other checks pass); the message of the run says which file it continues from.

    Returns:
        ``None`` when the run has no model or checkpoint for ``tag`` yet.

    Raises:
        ValueError: there are saved zips for ``tag`` but none of them loads.
    """
    candidates = [run_dir / f"model_{tag}.zip"]
    candidates += sorted((run_dir / "checkpoints" / tag).glob("*.zip"))
    # the snapshots --select tuning chose among (the kept model may be an early one)
    candidates += sorted((run_dir / "candidates" / tag).glob("*.zip"))
    candidates = [c for c in candidates if c.is_file()]
    good, bad = [], []
    for path in candidates:
        try:
            good.append(read_checkpoint(path))
        except ValueError as exc:
            bad.append((path, exc))
    if not good:
        if bad:
            raise UsageError(f"--resume: none of the {len(bad)} saved models of {tag} in "
                             f"{run_dir} loads; the first: {bad[0][1]}")
        return None
    for path, exc in bad:   # a usable one remains: the run goes on, the others are named
        line = f"train.py: warning: skipping {path}: {exc}"
        if skipped is None:
            print(line, file=sys.stderr)
        else:
            skipped.append(line)
    # most agent-steps first; among equals the final model, then the newest file
    return max(good, key=lambda r: (r.num_timesteps, r.path.parent == run_dir,
                                    r.path.stat().st_mtime))


def rollout_progress_bar():  # noqa: ANN201 - an SB3 BaseCallback
    """SB3's progress bar, its total the agent-steps ``learn`` really runs.

    ``learn(N)`` of an on-policy algorithm collects whole rollouts of ``n_steps × n_envs``,
    so it runs ``N`` rounded up to that; SB3's own bar keeps ``N`` as its total and ends past
    it (``1,503,744/1,500,000``). This one counts to the rounded number.
    """
    import warnings

    from stable_baselines3.common.callbacks import ProgressBarCallback
    from tqdm import TqdmExperimentalWarning
    from tqdm.rich import tqdm

    class _Bar(ProgressBarCallback):
        def _on_training_start(self) -> None:
            remaining = self.locals["total_timesteps"] - self.model.num_timesteps
            rollout = getattr(self.model, "n_steps", 1) * self.training_env.num_envs
            with warnings.catch_warnings():   # "rich is experimental" (SB3 hides it too)
                warnings.simplefilter("ignore", TqdmExperimentalWarning)
                self.pbar = tqdm(total=-(-remaining // rollout) * rollout)

    return _Bar()


class AtomicCheckpoint:
    """SB3 callback factory: a checkpoint every ``every`` calls, written atomically."""

    @staticmethod
    def make(every: int, directory: Path, prefix: str,  # noqa: ANN205 - an SB3 BaseCallback
             meta: dict[str, Any] | None = None):
        """A callback saving ``directory/{prefix}_{steps}_steps.zip`` every ``every`` calls.

        ``meta`` goes into each zip (:func:`save_model_atomic`).
        """
        from stable_baselines3.common.callbacks import BaseCallback

        class _Callback(BaseCallback):
            def _on_step(self) -> bool:
                if self.n_calls % every == 0:
                    directory.mkdir(parents=True, exist_ok=True)
                    save_model_atomic(self.model,
                                      directory / f"{prefix}_{self.num_timesteps}_steps.zip",
                                      meta=meta)
                return True

        return _Callback()
