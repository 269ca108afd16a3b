"""Argument checks shared by every layer: real numbers, integers, probabilities, optionals.

Each check returns the value converted (``float`` / ``int``) or raises: ``TypeError`` when
the value is not of the kind asked for (``bool`` is never a number here, and a float is
never an integer), ``ValueError`` when it is out of range. Messages name the argument and
show the value (shortened).

Also the package's one JSON writer (:func:`jsonable`, :func:`json_text`, :func:`write_json`):
it sits here, in the lowest layer, so that every command and every layer may use it.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import numbers
import os
import stat
from collections.abc import Callable, Mapping
from enum import Enum
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

__all__ = ["UsageError", "real", "integer", "probability", "optional", "short", "is_real",
           "is_integer", "is_whole", "read_regular_file", "machine_memory", "check_memory",
           "nbytes", "known_fields", "Choice", "NONFINITE", "jsonable", "json_text", "write_atomic",
           "write_json"]

T = TypeVar("T")
C = TypeVar("C", bound=type)


class UsageError(ValueError):
    """A bad input, refused by this package's own checks (a ``ValueError``).

    Every validation in ``etc_envs`` and ``etc_envs.baselines`` raises it (or a subclass), so
    the command line tells a user's mistake (one line ``etc-envs: error: ...``, exit 2) from
    a bug by its type alone: any other exception, a ``ValueError`` of numpy or a builtin
    among them, is an internal error. Python callers catch it as the ``ValueError`` it is.
    """


class Choice(str, Enum):
    """A closed set of setting values as a ``str`` enum (the base of ``Hold``, ``DelayMode``...).

    A member compares equal to its string (``Hold.FIRST_ORDER == "first_order"``); settings
    store :attr:`value`, so fingerprints and JSON hold plain strings. Each subclass lists its
    members and a ``parse(value, what=...)`` that calls :meth:`lookup` with its own default
    ``what``; a subclass with more spellings than values overrides :meth:`spellings`.
    """

    @classmethod
    def values(cls) -> tuple[str, ...]:
        """The members' strings, in the order the command line lists them."""
        return tuple(m.value for m in cls)

    @classmethod
    def spellings(cls) -> Mapping[str, Choice]:
        """Every string :meth:`lookup` accepts, and the member it names (the values)."""
        return {m.value: m for m in cls}

    @classmethod
    def lookup(cls, value: Any, what: str) -> Any:  # noqa: ANN401 (the subclass's member)
        """The member ``value`` names: a member, or one of :meth:`spellings`.

        Raises:
            UsageError: any other value; the message names ``what`` and every spelling.
        """
        if isinstance(value, cls):
            return value
        spellings = cls.spellings()
        if isinstance(value, str) and value in spellings:
            return spellings[value]
        names = [repr(name) for name in spellings]
        accepted = " or ".join(names) if len(names) == 2 else "one of " + ", ".join(names)
        raise UsageError(f"{what} must be {accepted}, got {short(value)}")


def known_fields(cls: C) -> C:
    """Make a dataclass's constructor name its settings when given one it does not have.

    ``SimParams(bogus=1)`` would raise Python's ``__init__() got an unexpected keyword
    argument``; decorated (above ``@dataclass``), it raises a ``TypeError`` that names the
    class, the unknown keyword, the closest setting and every setting it takes. Everything
    else about ``__init__`` (its signature, its checks) is unchanged.
    """
    # cls is a class, not an instance: mypy's "unsound" note on __init__ does not apply
    init = cls.__init__  # type: ignore[misc]
    names = [f.name for f in dataclasses.fields(cls) if f.init]

    @functools.wraps(init)
    def checked(self: Any, *args: Any, **kwargs: Any) -> None:
        unknown = [key for key in kwargs if key not in names]
        if unknown:
            close = difflib.get_close_matches(unknown[0], names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise TypeError(f"{cls.__name__} has no setting {short(unknown[0], 40)}{hint}; "
                            f"it takes: {', '.join(names)}")
        init(self, *args, **kwargs)

    cls.__init__ = checked  # type: ignore[misc]  # (the same: cls is the class itself)
    return cls


def is_real(value: Any) -> bool:
    """True for real numbers (Python and NumPy), False for bools and everything else."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_integer(value: Any) -> bool:
    """True for integers (Python and NumPy), False for bools and everything else."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def is_whole(value: Any) -> bool:
    """True for an integer (Python or NumPy) or a float that is one (``2.0``); not a bool."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and float(value).is_integer())


def short(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (error messages echo user input)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _interval(minimum: float | None, maximum: float | None, open_min: bool,
              open_max: bool) -> str:
    lo = "(-inf" if minimum is None else f"{'(' if open_min else '['}{minimum:g}"
    hi = "inf)" if maximum is None else f"{maximum:g}{')' if open_max else ']'}"
    return f"{lo}, {hi}"


def real(value: Any, name: str, *, minimum: float | None = None,
         maximum: float | None = None, open_min: bool = False, open_max: bool = False,
         finite: bool = True) -> float:
    """``value`` as a float, checked against an interval.

    Args:
        value: an int, float or NumPy real (not a bool, not a string).
        name: the argument's name, for messages.
        minimum: lower end of the interval (``None``: unbounded).
        maximum: upper end (``None``: unbounded).
        open_min: exclude ``minimum`` itself.
        open_max: exclude ``maximum`` itself.
        finite: refuse NaN and ±inf.

    Raises:
        TypeError: not a real number.
        ValueError: not finite (when ``finite``) or outside the interval.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {short(value)}")
    try:
        x = float(value)
    except OverflowError:   # an int beyond the float range
        x = math.inf if value > 0 else -math.inf
    bounded = minimum is not None or maximum is not None
    where = f" in {_interval(minimum, maximum, open_min, open_max)}" if bounded else ""
    if finite and not math.isfinite(x):
        raise UsageError(f"{name} must be finite{where}, got {short(value)}")
    if math.isnan(x) or (minimum is not None and (x < minimum or (open_min and x == minimum))) \
            or (maximum is not None and (x > maximum or (open_max and x == maximum))):
        raise UsageError(f"{name} must be finite and{where}, got {short(value)}"
                         if finite else f"{name} must lie{where}, got {short(value)}")
    return x


def integer(value: Any, name: str, *, minimum: int | None = None,
            maximum: int | None = None) -> int:
    """``value`` as an int (an int or NumPy integer, not a bool or a float), in range.

    Raises:
        TypeError: not an integer.
        ValueError: outside ``[minimum, maximum]``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {short(value)}")
    k = int(value)
    if (minimum is not None and k < minimum) or (maximum is not None and k > maximum):
        lo = "" if minimum is None else f">= {minimum}"
        hi = "" if maximum is None else f"<= {maximum}"
        raise UsageError(f"{name} must be an integer {' and '.join(p for p in (lo, hi) if p)}, "
                         f"got {k}")
    return k


def probability(value: Any, name: str, *, open_max: bool = True) -> float:
    """A probability in ``[0, 1)`` (``open_max=False``: ``[0, 1]``)."""
    return real(value, name, minimum=0.0, maximum=1.0, open_max=open_max)


def optional(check: Callable[..., T], value: Any, name: str, **kwargs: Any) -> T | None:
    """``None`` stays ``None``; anything else goes through ``check(value, name, **kwargs)``."""
    return None if value is None else check(value, name, **kwargs)


def indices(value: Any, size: int, name: str = "env indices") -> np.ndarray:
    """``value`` (an int or an array of ints) as a 1-D int64 array of indices into ``size``."""
    idx = np.atleast_1d(np.asarray(value, dtype=np.int64))
    if idx.size and (idx.min() < 0 or idx.max() >= size):
        raise UsageError(f"{name} must lie in 0..{size - 1}, got {short(idx)}")
    return idx


def _kind_of_file(mode: int) -> str:
    """What a non-regular file is, in words (for the refusal)."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_regular_file(path: str | os.PathLike[str], what: str, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``, or a ``ValueError`` at once.

    The file is opened without blocking and checked before anything is read: a FIFO, a
    device, a socket or a directory is refused (reading a FIFO would wait forever for a
    writer, a device may never end), and so is a file larger than ``max_bytes``.

    Args:
        path: the file.
        what: what the file is, for messages (``"topology file"``, ``"policy file"``).
        max_bytes: the largest size accepted.

    Raises:
        ValueError: the file is missing, unreadable, not a regular file or too large; the
            message starts with ``what`` and the path.
    """
    text = os.fspath(path)
    shown = text if len(text) <= 120 else f"{text[:80]}...{text[-30:]}"
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise UsageError(f"{what} not found: {shown}") from None
    except OSError as exc:
        raise UsageError(f"cannot read {what} {shown}: {exc.strerror or exc}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise UsageError(f"{what} {shown} is {_kind_of_file(info.st_mode)}, not a regular file")
    with os.fdopen(fd, "rb") as fh:
        if info.st_size > max_bytes:
            raise UsageError(f"{what} {shown} is larger than {_size(max_bytes)}, the limit on "
                             f"{what}s")
        try:
            raw = fh.read(max_bytes + 1)
        except OSError as exc:
            raise UsageError(f"cannot read {what} {shown}: {exc.strerror or exc}") from None
    if len(raw) > max_bytes:   # grew while being read
        raise UsageError(f"{what} {shown} is larger than {_size(max_bytes)}, the limit on "
                         f"{what}s")
    return raw


def _size(n: int) -> str:
    """``n`` bytes in MiB or KiB (the limits are round numbers of either)."""
    return f"{n // 2**20} MiB" if n >= 2**20 else f"{n // 2**10} KiB" if n >= 2**10 else f"{n} B"


def machine_memory() -> int | None:
    """This machine's memory in bytes (or its cgroup's limit when lower); ``None`` if unknown.

    The ceiling no run can pass, whatever else the machine is doing: checks against it refuse
    work that can never fit, and never a run that would fit on a quieter machine.
    """
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            limit = fh.read().strip()
    except OSError:
        limit = "max"
    if limit.isdigit() and 0 < int(limit) < total:
        total = int(limit)
    return total if total > 0 else None


def check_memory(need: int, what: str) -> None:
    """Refuse work that needs more memory than the machine has, before any is allocated.

    Args:
        need: the estimated bytes.
        what: the work, for the message (``"evaluating 10^9 episodes of paper-sim-all"``).

    Raises:
        ValueError: ``need`` exceeds :func:`machine_memory`.
    """
    have = machine_memory()
    if have is not None and need > have:
        raise UsageError(f"{what} needs about {_gib(need)} of memory, more than this "
                         f"machine's {_gib(have)}; ask for less")


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB" if n < 2**30 * 1e6 else f"{n / 2**30:.2e} GiB"


def nbytes(obj: Any, depth: int = 4) -> int:
    """Bytes held by the NumPy arrays reachable from ``obj`` (attributes, lists, dicts).

    Each array is counted once; the walk stops ``depth`` levels down. Used to measure what
    one more environment of a batch costs (:meth:`etc_envs.scenarios.Scenario.batch_bytes`).
    """
    seen: set[int] = set()

    def walk(o: Any, level: int) -> int:
        if id(o) in seen or level > depth:
            return 0
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            return int(o.nbytes)
        if isinstance(o, (list, tuple)):
            items: Any = o
        elif isinstance(o, dict):
            items = o.values()
        elif hasattr(o, "__dict__") and not isinstance(o, type):
            items = vars(o).values()
        else:
            return 0
        return sum(walk(v, level + 1) for v in items)

    return walk(obj, 0)


# ------------------------------------------------------------------ JSON out
#: What :func:`jsonable` and :func:`json_text` do with a non-finite float: ``"null"`` writes
#: ``null`` (strict JSON), ``"error"`` refuses it (a ``ValueError`` of :mod:`json`, nothing is
#: written), ``"keep"`` writes ``NaN`` / ``Infinity`` (Python's JSON, not strict).
NONFINITE = ("null", "error", "keep")


def jsonable(value: Any, *, nonfinite: str = "null",
             default: Callable[[Any], Any] | None = None) -> Any:
    """``value`` as plain JSON data: dicts, lists, text, numbers, booleans and None.

    The one conversion every JSON file and ``--json`` output of the package goes through:
    mappings get ``str`` keys, lists and tuples become lists, NumPy arrays nested lists,
    NumPy scalars (and any 0-d object with ``item()``) Python numbers, paths text, and a
    non-finite float what ``nonfinite`` says (:data:`NONFINITE`).

    Args:
        value: the data.
        nonfinite: ``"null"`` (a non-finite float becomes None), ``"error"`` or ``"keep"``
            (left as it is, for :func:`json_text` to refuse or write).
        default: how to convert any other object (``str``, say); None: a ``TypeError``.

    Raises:
        TypeError: an object of another kind and no ``default``.
        UsageError: ``nonfinite`` is not one of :data:`NONFINITE`.
    """
    if nonfinite not in NONFINITE:
        raise UsageError(f"nonfinite must be one of {', '.join(NONFINITE)}, got {short(nonfinite)}")
    return _jsonable(value, nonfinite == "null", default)


def _jsonable(value: Any, null: bool, default: Callable[[Any], Any] | None) -> Any:
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Mapping):   # a dict, or a read-only mapping (an EvalResult)
        return {str(k): _jsonable(v, null, default) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, null, default) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):   # int, NumPy integers
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return None if null and not math.isfinite(value) else value
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), null, default)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if getattr(value, "ndim", None) == 0 and callable(getattr(value, "item", None)):
        return _jsonable(value.item(), null, default)
    if default is not None:
        return default(value)
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def json_text(obj: Any, *, indent: int | None = None, sort_keys: bool = False,
              nonfinite: str = "null", default: Callable[[Any], Any] | None = None) -> str:
    """``obj`` as JSON text, through :func:`jsonable` (the package's one JSON writer).

    Args:
        obj: the data.
        indent: ``json.dumps`` indentation; None for one line.
        sort_keys: sort every object's keys.
        nonfinite: see :data:`NONFINITE`; only ``"keep"`` writes text that is not strict JSON.
        default: see :func:`jsonable`.

    Raises:
        ValueError: a non-finite float with ``nonfinite="error"`` (:mod:`json`'s own error).
        TypeError: an object :func:`jsonable` cannot convert.
    """
    return json.dumps(jsonable(obj, nonfinite=nonfinite, default=default), indent=indent,
                      sort_keys=sort_keys, allow_nan=nonfinite == "keep")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file in its folder and a rename (never half-written).

    Raises:
        OSError: the folder is not writable (the temporary file is removed).
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2,
               sort_keys: bool = False, nonfinite: str = "null",
               default: Callable[[Any], Any] | None = None) -> None:
    """Write :func:`json_text` of ``obj`` to ``path`` atomically (:func:`write_atomic`).

    Raises:
        ValueError: a non-finite float with ``nonfinite="error"`` (nothing is written).
        TypeError: an object :func:`jsonable` cannot convert (nothing is written).
        OSError: the folder is not writable.
    """
    text = json_text(obj, indent=indent, sort_keys=sort_keys, nonfinite=nonfinite,
                     default=default)
    write_atomic(Path(path), text.encode())
