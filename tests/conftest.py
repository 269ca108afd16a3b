"""Shared pytest setup: make the in-tree packages importable without an install."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    # `pytest` from a checkout (no `pip install -e .`) still finds etc_envs and baselines
    sys.path.insert(0, str(ROOT))
