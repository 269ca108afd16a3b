"""Where the tests find the repository: one constant for every test folder.

The test files live one folder below ``tests/`` (``tests/sim/``, ``tests/contracts/``, ...);
``Path(__file__).parents[...]`` in each of them would break on the next move, so they take
``ROOT`` (the repository root) and ``DATA`` (``tests/data/``) from here:
``from paths import ROOT``.
"""

from __future__ import annotations

from pathlib import Path

#: ``tests/``: the shared helpers (this file, ``oracles.py``, ``processes.py``, ``zips.py``)
TESTS = Path(__file__).resolve().parent
#: the repository root (the checkout, or an unpacked sdist)
ROOT = TESTS.parent
#: the pinned data the tests read (``tests/data/``)
DATA = TESTS / "data"
