"""``benchmark --ray --address``: a port that does not speak Ray's protocol is refused in time.

Issue 29: a TCP server that accepts and stays silent, answers something else, or closes the
connection held ``ray.init`` for minutes (``HOST:PORT``) or about a minute (``ray://``). The
check of :func:`etc_envs.experiments.cluster.check_reachable` (the one the CLI runs first)
refuses each within its bound, in one line. Every server here is a local socket thread; no
Ray cluster is started. A hang fails the test through :func:`_within`, not by wall time.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from etc_envs.experiments import cluster
from etc_envs.experiments.cluster import check_reachable, start_ray

#: Seconds after which a call counts as hung (far above any bound it promises).
HANG_S = 60.0
#: What each hostile server does with a connection, and the words of its refusal.
MODES = {"silent": "accepted the connection but sent nothing back",
         "garbage": "answered, but not in gRPC's HTTP/2",
         "close": "closed the connection without an answer"}
FORMS = {"gcs": ("{}", "no Ray cluster answers"),
         "client": ("ray://{}", "no Ray Client server answers")}


@contextlib.contextmanager
def _serve(mode: str) -> Iterator[int]:
    """A local TCP server doing ``mode`` with every connection; yields its port."""
    listener = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []

    def loop() -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:   # the listener closed: the test is over
                return
            if mode == "garbage":
                with contextlib.suppress(OSError):
                    conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n\x00\xff garbage")
            if mode == "close":
                conn.close()
            else:
                held.append(conn)   # silent (or done talking): held open

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield listener.getsockname()[1]
    finally:
        with contextlib.suppress(OSError):   # wakes the accept() of the thread
            listener.shutdown(socket.SHUT_RDWR)
        listener.close()
        for conn in held:
            conn.close()
        thread.join(5)


@pytest.fixture(params=sorted(MODES))
def hostile(request: pytest.FixtureRequest) -> Iterator[tuple[str, int]]:
    """``(mode, port)`` of a server that accepts connections but is no Ray."""
    with _serve(request.param) as port:
        yield request.param, port


def _within(call: Callable[[], Any], seconds: float = HANG_S) -> BaseException | None:
    """What ``call()`` raised (``None`` if it returned), failing the test if it hangs."""
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            call()
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert outcome, f"still waiting after {seconds:g} s"
    return outcome[0]


@pytest.fixture
def short_bound(monkeypatch: pytest.MonkeyPatch) -> float:
    """The check's bound cut to 1 s, so that a silent server costs 1 s per test."""
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    monkeypatch.delenv("RAY_USE_TLS", raising=False)
    return 1.0


@pytest.mark.parametrize("form", sorted(FORMS))
def test_a_port_that_is_not_ray_is_refused_in_one_line(hostile: tuple[str, int], form: str,
                                                       short_bound: float) -> None:
    mode, port = hostile
    pattern, words = FORMS[form]
    address = pattern.format(f"127.0.0.1:{port}")
    exc = _within(lambda: check_reachable(address))
    assert isinstance(exc, ValueError), exc
    line = str(exc)
    assert "\n" not in line
    assert line.startswith(f"--address {address}: {words} at 127.0.0.1:{port} within 1 s (")
    assert MODES[mode] in line


def test_start_ray_refuses_before_joining(hostile: tuple[str, int], short_bound: float) -> None:
    pytest.importorskip("ray")
    exc = _within(lambda: start_ray(f"127.0.0.1:{hostile[1]}"))
    assert isinstance(exc, ValueError) and MODES[hostile[0]] in str(exc), exc
    import ray

    assert not ray.is_initialized()


def test_a_grpc_server_passes(short_bound: float) -> None:
    """Any gRPC server answers the greeting, as a Ray GCS and a Ray Client server do."""
    grpc = pytest.importorskip("grpc")
    from concurrent.futures import ThreadPoolExecutor

    server = grpc.server(ThreadPoolExecutor(max_workers=1))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}", f"localhost:{port}"):
            assert _within(lambda a=address: check_reachable(a)) is None, address
    finally:
        server.stop(None)


def test_with_tls_the_greeting_goes_over_tls(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            short_bound: float) -> None:
    """``RAY_USE_TLS``: a TLS gRPC server asking for the client's certificate passes."""
    grpc = pytest.importorskip("grpc")
    from concurrent.futures import ThreadPoolExecutor

    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command for a self-signed certificate")
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-subj", "/CN=localhost", "-keyout", str(tmp_path / "k.pem"),
                    "-out", str(tmp_path / "c.pem")], check=True, capture_output=True)
    cert, key = ((tmp_path / name).read_text() for name in ("c.pem", "k.pem"))
    credentials = grpc.ssl_server_credentials([(key.encode(), cert.encode())],
                                              root_certificates=cert.encode(),
                                              require_client_auth=True)
    server = grpc.server(ThreadPoolExecutor(max_workers=1))
    port = server.add_secure_port("127.0.0.1:0", credentials)
    plain = grpc.server(ThreadPoolExecutor(max_workers=1))
    plain_port = plain.add_insecure_port("127.0.0.1:0")
    server.start()
    plain.start()
    monkeypatch.setenv("RAY_USE_TLS", "1")
    monkeypatch.setenv("RAY_TLS_SERVER_CERT", str(tmp_path / "c.pem"))
    monkeypatch.setenv("RAY_TLS_SERVER_KEY", str(tmp_path / "k.pem"))
    try:
        assert _within(lambda: check_reachable(f"127.0.0.1:{port}")) is None
        exc = _within(lambda: check_reachable(f"127.0.0.1:{plain_port}"))
        assert isinstance(exc, ValueError) and "no Ray cluster answers" in str(exc), exc
    finally:
        server.stop(None)
        plain.stop(None)


def test_refused_port_names_the_reason(short_bound: float) -> None:
    with socket.create_server(("127.0.0.1", 0)) as free:
        port = free.getsockname()[1]
    exc = _within(lambda: check_reachable(f"ray://127.0.0.1:{port}"))
    assert isinstance(exc, ValueError) and "(Connection refused)" in str(exc), exc


def test_cli_exits_2_with_one_line_for_a_silent_port(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "b"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    with _serve("silent") as port:
        address = f"127.0.0.1:{port}"
        done = subprocess.run(
            [sys.executable, "-m", "etc_envs", "benchmark", "--out", str(out), "--ray",
             "--address", address, "--scenario", "paper-sim-all", "--quick"],
            capture_output=True, text=True, timeout=HANG_S * 2, env=env, check=False)
    assert done.returncode == 2, done
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0] == (f"etc-envs: error: --address {address}: no Ray cluster answers at "
                        f"{address} within {cluster.CONNECT_TIMEOUT_S:g} s "
                        "(it accepted the connection but sent nothing back)")
    assert not out.exists()
