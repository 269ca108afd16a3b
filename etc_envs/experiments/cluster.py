"""Reaching Ray for ``benchmark --ray``: the ``--address`` forms, a reachability check, the start.

The one home of these rules: ``sweep.py`` imports them from here, so that the
benchmark needs only the ``ray`` extra (``sweep.py`` also needs ``tyro``, of the ``train``
extra) and the experiments layer imports nothing above it. Ray is imported inside the
functions that use it.

* no ``--address`` (or ``local``): a private local instance with this machine's CPUs (or
  ``num_cpus``); its workers import ``etc_envs`` from where this process did;
* ``auto``: the cluster Ray finds on this machine (``RAY_ADDRESS``, or the one ``ray start``
  started last); ``HOST:PORT``: a cluster's GCS; ``ray://HOST:PORT``: Ray Client. A
  checkout is shipped to the workers as the job's ``working_dir`` (without ``.git``, runs
  and caches); an installed ``etc_envs`` must be installed on every worker too.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import re
import socket
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["parse_address", "check_reachable", "start_ray", "RAY_HINT", "CONNECT_TIMEOUT_S"]

#: Seconds to wait for a TCP connection to ``--address`` before refusing it.
CONNECT_TIMEOUT_S = 5.0
#: What to install when Ray is missing.
RAY_HINT = 'needs Ray: pip install "etc-envs[ray]" (in a checkout: pip install ".[ray]")'
#: One label of a host name (RFC 1123): letters, digits and inner hyphens, 1-63 characters.
_HOST_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
#: The folder that holds ``etc_envs`` (a checkout, or site-packages).
_ROOT = Path(__file__).resolve().parents[2]
#: Checkout paths never shipped to cluster workers.
_EXCLUDES = [".venv/", ".git/", "runs/", "sweeps/", "**/__pycache__/", "*.egg-info/",
             ".pytest_cache/", ".ruff_cache/", ".hypothesis/"]


def _check_host(host: str) -> None:
    """A host name or IP address (IPv6 in brackets); ValueError if it is neither."""
    if host.startswith("[") and host.endswith("]"):
        ipaddress.IPv6Address(host[1:-1])
        return
    if re.fullmatch(r"[0-9.]+", host):   # all digits and dots: it must be an IPv4 address
        ipaddress.IPv4Address(host)
        return
    labels = host.split(".")
    if not (len(host) <= 253 and all(_HOST_LABEL.fullmatch(label) for label in labels)
            and not labels[-1].isdigit()):
        raise ValueError(host)


def parse_address(address: str | None) -> tuple[str, str | None, int | None]:
    """The kind, host and port of ``--address``.

    Accepted: ``None`` or ``local`` (a private local instance), ``auto``, ``ray://HOST:PORT``
    (Ray Client) and ``HOST:PORT`` (a cluster's GCS), with HOST a host name, an IPv4 address
    or a bracketed IPv6 address and PORT in 1-65535.

    Returns:
        ``(kind, host, port)``: kind ``"local"``, ``"auto"``, ``"client"`` or ``"gcs"``;
        host and port ``None`` for the first two.

    Raises:
        ValueError: one line naming ``--address`` and the accepted forms.
    """
    if address is None or address == "local":
        return "local", None, None
    if address == "auto":
        return "auto", None, None
    forms = ("--address must be auto, local, ray://HOST:PORT or HOST:PORT with a valid host "
             "name or IP address and a port in 1-65535")
    kind, rest = ("client", address[len("ray://"):]) if address.startswith("ray://") \
        else ("gcs", address)
    host, sep, port = rest.rpartition(":")
    try:
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(rest)
        _check_host(host)
    except ValueError:
        raise ValueError(f"{forms}, got {address!r}") from None
    return kind, host.strip("[]"), int(port)


def check_reachable(address: str | None) -> None:
    """Refuse an ``--address`` whose cluster does not answer a TCP connection in time.

    ``auto`` is resolved the way Ray resolves it (``RAY_ADDRESS``, then the cluster last
    started on this machine); a private local instance needs no check.

    Raises:
        ValueError: a bad form (:func:`parse_address`), no cluster found, or its port refused
            or did not answer within :data:`CONNECT_TIMEOUT_S` seconds.
    """
    kind, host, port = parse_address(address)
    if kind == "auto":
        try:
            from ray._private.services import get_ray_address_from_environment

            found = get_ray_address_from_environment("auto", None)
        except ConnectionError as exc:
            raise ValueError(f"--address auto: {exc}") from None
        except Exception:  # noqa: BLE001 - Ray's internals moved: ray.init reports instead
            return
        try:
            kind, host, port = parse_address(found)
        except ValueError:
            return
    if host is None or port is None:
        return
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise ValueError(f"--address {address}: no Ray cluster answers at {host}:{port} "
                         f"within {CONNECT_TIMEOUT_S:g} s ({reason})") from None


@contextlib.contextmanager
def _held_stderr_fd() -> Iterator[None]:
    """File descriptor 2 held in a temporary file: written back if the block succeeds.

    Ray's C++ client logs every failed try to reach a cluster straight to descriptor 2 (not
    through ``sys.stderr``); a join that fails ends in one error line instead.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        ok = False
        try:
            yield
            ok = True
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)


def _runtime_env(joins: bool) -> dict[str, Any]:
    """Workers find ``etc_envs`` and use one BLAS thread each (the tasks are the parallelism).

    A local instance's workers get this process's ``PYTHONPATH``; a cluster's get the
    checkout as the job's ``working_dir`` (an installed package is not shipped: the workers
    must have it installed).
    """
    env: dict[str, Any] = {"env_vars": {"OMP_NUM_THREADS": "1"}}
    if not joins:
        path = os.pathsep.join(p for p in (str(_ROOT), os.environ.get("PYTHONPATH")) if p)
        env["env_vars"]["PYTHONPATH"] = path
    elif (_ROOT / "pyproject.toml").is_file() and (_ROOT / "baselines").is_dir():
        env.update(working_dir=str(_ROOT), excludes=_EXCLUDES)
    return env


def start_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """Start a private local Ray instance, or join the cluster at ``address``.

    Args:
        address: ``None``/``local`` (a local instance of ``num_cpus`` CPUs, default this
            machine's), ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``.
        num_cpus: CPUs of a local instance (``None``: this machine's).

    Raises:
        ImportError: Ray is not installed (:data:`RAY_HINT` says what to install).
        ValueError: a bad or unreachable ``address`` (checked first,
            :func:`check_reachable`), or Ray did not start or join (one line).
    """
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_HINT) from None
    for key, value in {"RAY_USAGE_STATS_ENABLED": "0", "RAY_DEDUP_LOGS": "1"}.items():
        os.environ.setdefault(key, value)
    check_reachable(address)
    joins = parse_address(address)[0] != "local"
    quiet = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
             "logging_level": logging.WARNING, "runtime_env": _runtime_env(joins)}
    try:
        with _held_stderr_fd() if joins else contextlib.nullcontext():
            if joins:
                ray.init(address=address, **quiet)
            else:
                ray.init(address="local", num_cpus=num_cpus,
                         object_store_memory=200 * 1024 ** 2, **quiet)
    except Exception as exc:  # noqa: BLE001 - Ray raises many kinds on a bad cluster
        ray.shutdown()
        where = f"--address {address}" if joins else "the local Ray instance"
        message = " ".join(str(exc).split())[:300]
        raise ValueError(f"{where}: Ray did not start ({type(exc).__name__}: {message})"
                         ) from None
