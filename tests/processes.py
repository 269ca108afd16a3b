"""A test helper: start a command, signal it at a chosen moment, collect how it ended."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def signalled(argv: Sequence[str], sig: int, wait: Callable[[subprocess.Popen], None], *,
              cwd: Path, timeout: float = 60, **popen: Any) -> tuple[int, str]:
    """Start ``argv``, call ``wait(proc)``, send ``sig``: ``(returncode, stderr)``.

    ``popen`` goes to :class:`subprocess.Popen` (``env``, ``preexec_fn``). The child never
    outlives the call (killed if it has not ended ``timeout`` seconds after the signal, or if
    ``wait`` fails).
    """
    proc = subprocess.Popen(list(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=cwd, **popen)
    try:
        wait(proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err
