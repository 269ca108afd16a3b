"""``python -m etc_envs``: see :mod:`etc_envs.cli`.

Ctrl-C while the command line interface is still being imported is one line
``etc-envs: interrupted`` and exit status 130, as it is later on (:func:`etc_envs.cli.main`),
not a ``KeyboardInterrupt`` traceback; SIGINT works even when the process started with it
ignored (:func:`etc_envs.runs.interruptible`). SIGTERM is one line ``etc-envs: terminated``
and exit status 143 once the command runs. (Python imports the package, ``etc_envs/__init__``,
before this file: Ctrl-C during that first half second is outside its reach.)
"""

import os
import signal
import sys

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:   # a background job of a script
    signal.signal(signal.SIGINT, signal.default_int_handler)
try:
    from etc_envs.cli import main

    code = main()
except KeyboardInterrupt:   # in the imports (main() reports its own)
    print("etc-envs: interrupted", file=sys.stderr, flush=True)
    # out at once: a Ctrl-C inside a half-done import (torch's) can leave the interpreter's
    # shutdown to re-raise SIGINT (exit -2 under load); nothing is written yet to clean up
    os._exit(130)
except SystemExit as exc:
    from etc_envs.runs import Terminated

    if isinstance(exc, Terminated):
        print("etc-envs: terminated", file=sys.stderr)
    raise
raise SystemExit(code)
