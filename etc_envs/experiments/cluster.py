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
import ssl
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from etc_envs.checks import UsageError

__all__ = ["parse_address", "check_reachable", "start_ray", "RAY_HINT", "CONNECT_TIMEOUT_S"]

#: Seconds the whole check of ``--address`` may take (name lookup, TCP connection, TLS when
#: ``RAY_USE_TLS`` is on, the HTTP/2 greeting) before it is refused.
CONNECT_TIMEOUT_S = 5.0
#: What to install when Ray is missing.
RAY_HINT = 'needs Ray: pip install "etc-envs[ray]" (in a checkout: pip install ".[ray]")'
#: One label of a host name (RFC 1123): letters, digits and inner hyphens, 1-63 characters.
_HOST_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
#: The folder that holds ``etc_envs`` (a checkout, or site-packages).
_ROOT = Path(__file__).resolve().parents[2]
#: Checkout paths never shipped to cluster workers.
_EXCLUDES = [".venv/", ".git/", "/baselines", "runs/", "sweeps/", "**/__pycache__/", "*.egg-info/",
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
        raise UsageError(host)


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
            raise UsageError(rest)
        _check_host(host)
    except ValueError:
        raise UsageError(f"{forms}, got {address!r}") from None
    return kind, host.strip("[]"), int(port)


def check_reachable(address: str | None) -> None:
    """Refuse an ``--address`` where nothing speaks Ray's protocol, within a bound.

    A Ray head's GCS (``HOST:PORT``) and a Ray Client server (``ray://HOST:PORT``) both
    speak gRPC, that is HTTP/2: the check opens a connection, sends HTTP/2's client greeting
    and requires the server's SETTINGS frame back, all within :data:`CONNECT_TIMEOUT_S`
    seconds (:func:`_grpc_refusal`). Ray's own join retries for minutes where a port
    accepts the connection and then stays silent, answers something else or closes it.

    ``auto`` is resolved the way Ray resolves it (``RAY_ADDRESS``, then the cluster last
    started on this machine); a private local instance needs no check.

    Raises:
        ValueError: a bad form (:func:`parse_address`), no cluster found, or nothing at the
            address answered gRPC's HTTP/2 within :data:`CONNECT_TIMEOUT_S` seconds (one line
            naming the address and why).
    """
    kind, host, port = parse_address(address)
    if kind == "auto":
        try:
            from ray._private.services import get_ray_address_from_environment

            found = get_ray_address_from_environment("auto", None)
        except ConnectionError as exc:
            raise UsageError(f"--address auto: {exc}") from None
        except Exception:  # noqa: BLE001 - Ray's internals moved: ray.init reports instead
            return
        try:
            kind, host, port = parse_address(found)
        except ValueError:
            return
    if host is None or port is None:
        return
    timeout = CONNECT_TIMEOUT_S
    reason = _grpc_refusal(host, port, timeout)
    if reason is not None:
        what = "Ray Client server" if kind == "client" else "Ray cluster"
        raise UsageError(f"--address {address}: no {what} answers at {host}:{port} "
                         f"within {timeout:g} s ({reason})")


#: HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113, section 3.4).
_H2_GREETING = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _resolve(host: str, port: int, deadline: float) -> list[tuple[Any, ...]]:
    """``getaddrinfo`` for TCP, given up at ``deadline`` (it has no timeout of its own).

    Raises:
        OSError: the name is unknown, or its lookup did not end in time.
    """
    found: list[Any] = []

    def look_up() -> None:
        try:
            found.append(socket.getaddrinfo(host, port, type=socket.SOCK_STREAM))
        except OSError as exc:
            found.append(exc)

    worker = threading.Thread(target=look_up, daemon=True)
    worker.start()
    worker.join(max(deadline - time.monotonic(), 0.0))
    if not found:
        raise OSError(f"the lookup of {host} did not end")
    if isinstance(found[0], OSError):
        raise found[0]
    return found[0]


def _connect(host: str, port: int, deadline: float) -> socket.socket:
    """A TCP connection to ``host:port`` (each address of the name in turn) by ``deadline``.

    Raises:
        OSError: the lookup failed, or no address accepted a connection in time.
    """
    error: OSError = OSError("no address")
    for family, kind, proto, _, where in _resolve(host, port, deadline):
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("timed out")
        sock = socket.socket(family, kind, proto)
        try:
            sock.settimeout(left)
            sock.connect(where)
            return sock
        except OSError as exc:
            sock.close()
            error = exc
    raise error


def _tls_context() -> ssl.SSLContext | None:
    """The TLS a Ray client uses when ``RAY_USE_TLS`` is on (else ``None``).

    Its certificate and key (``RAY_TLS_SERVER_CERT``, ``RAY_TLS_SERVER_KEY``) are offered,
    since a Ray server asks for the client's; the server's is not verified (the check asks
    only whether the server speaks gRPC; Ray's own connection verifies it).
    """
    if os.environ.get("RAY_USE_TLS", "0").lower() not in ("1", "true"):
        return None
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    context.set_alpn_protocols(["h2"])
    cert, key = os.environ.get("RAY_TLS_SERVER_CERT"), os.environ.get("RAY_TLS_SERVER_KEY")
    if cert and key:
        context.load_cert_chain(cert, key)
    return context


def _grpc_refusal(host: str, port: int, timeout: float) -> str | None:
    """Why ``host:port`` does not speak gRPC's HTTP/2 within ``timeout`` seconds, or ``None``.

    The check: a TCP connection (TLS on top when ``RAY_USE_TLS`` is on), HTTP/2's client
    greeting sent, and the server's first frame read back: a SETTINGS frame (type 0x4, no
    ACK flag, stream 0, a length a multiple of 6), as RFC 9113 (section 3.4) requires of a
    server and every gRPC server sends. The whole check ends by ``timeout``.

    Args:
        host: a host name or IP address (IPv6 without brackets).
        port: the TCP port.
        timeout: seconds for the whole check.

    Returns:
        ``None`` when the server answered with HTTP/2, else a few words saying what it did.
    """
    deadline = time.monotonic() + timeout
    try:
        context = _tls_context()
    except OSError as exc:   # ssl.SSLError is one
        return f"RAY_USE_TLS is on, but its certificate did not load: {exc}"
    try:
        sock = _connect(host, port, deadline)
    except OSError as exc:
        return exc.strerror or str(exc) or type(exc).__name__
    head = b""
    try:
        if context is not None:
            sock.settimeout(max(deadline - time.monotonic(), 0.001))
            sock = context.wrap_socket(sock, server_hostname=host)
        sock.settimeout(max(deadline - time.monotonic(), 0.001))
        sock.sendall(_H2_GREETING)
        while len(head) < 9:   # a frame header: length (3), type, flags, stream (4)
            sock.settimeout(max(deadline - time.monotonic(), 0.001))
            chunk = sock.recv(9 - len(head))
            if not chunk:
                raise ConnectionResetError
            head += chunk
    except (ConnectionResetError, BrokenPipeError):
        return ("it closed the connection without an answer" if not head else
                f"it closed the connection after {head!r}")
    except TimeoutError:
        return ("it accepted the connection but sent nothing back" if not head else
                f"it sent {head!r} and then nothing")
    except ssl.SSLError as exc:
        return f"TLS failed: {exc.reason or exc}"
    except OSError as exc:
        return f"the connection broke: {exc.strerror or exc}"
    finally:
        sock.close()
    length, kind, flags = int.from_bytes(head[:3], "big"), head[3], head[4]
    stream = int.from_bytes(head[5:9], "big") & 0x7FFFFFFF
    if kind != 0x4 or flags & 0x1 or stream or length % 6:
        return f"it answered, but not in gRPC's HTTP/2: {head!r}"
    return None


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
    elif (_ROOT / "pyproject.toml").is_file():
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
        raise UsageError(f"{where}: Ray did not start ({type(exc).__name__}: {message})"
                         ) from None
