"""The package's one JSON writer (etc_envs.checks: jsonable, json_text, write_json)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from etc_envs import checks
from etc_envs.checks import UsageError, json_text, jsonable, write_json

DATA = {"a": np.float64(0.1), "b": np.int64(3), "c": np.bool_(True), 4: [np.float32(0.5)],
        "d": (1, 2.5), "e": np.arange(3), "f": np.array(2.0), "p": Path("x/y"),
        "nan": math.nan, "inf": np.float64(-np.inf), "s": "t", "n": None}


def test_jsonable_gives_plain_python_values():
    out = jsonable(DATA)
    assert out == {"a": 0.1, "b": 3, "c": True, "4": [0.5], "d": [1, 2.5], "e": [0, 1, 2],
                   "f": 2.0, "p": "x/y", "nan": None, "inf": None, "s": "t", "n": None}
    assert type(out["a"]) is float and type(out["b"]) is int and type(out["c"]) is bool
    assert type(out["e"][0]) is int and type(out["f"]) is float


def test_the_nonfinite_modes():
    assert json_text({"x": math.nan, "y": [np.inf]}) == '{"x": null, "y": [null]}'
    assert json_text({"x": np.float64(math.nan)}, nonfinite="keep") == '{"x": NaN}'
    with pytest.raises(ValueError, match="Out of range"):
        json_text({"x": math.nan}, nonfinite="error")
    with pytest.raises(UsageError, match="nonfinite"):
        json_text({}, nonfinite="zero")


def test_other_objects_are_refused_unless_a_default_converts_them():
    with pytest.raises(TypeError, match="object is not JSON serializable"):
        json_text({"x": object()})
    assert json_text({"x": complex(1, 2)}, default=str) == '{"x": "(1+2j)"}'


def test_floats_keep_their_bits_and_json_layout():
    """The text is json.dumps's for the same Python values: repr of every float, its indents."""
    values = {"r": [0.1 + 0.2, 1e-300, 2.0 ** 60, -0.0], "k": {"1": 2}}
    for indent in (None, 0, 1, 2):
        assert json_text(values, indent=indent) == json.dumps(values, indent=indent)
    rng = np.random.default_rng(0)
    arr = rng.standard_normal(50)
    assert json.loads(json_text(list(arr))) == arr.tolist()


def test_write_json_is_atomic_and_writes_nothing_on_error(tmp_path):
    path = tmp_path / "a.json"
    write_json(path, {"x": np.int64(1)}, indent=1, sort_keys=True)
    assert path.read_text() == '{\n "x": 1\n}'
    with pytest.raises(ValueError):
        write_json(path, {"x": math.nan}, nonfinite="error")
    assert path.read_text() == '{\n "x": 1\n}' and sorted(tmp_path.iterdir()) == [path]


def test_every_json_output_goes_through_the_one_writer():
    """No module of the package writes JSON with json.dumps but checks.py."""
    root = Path(checks.__file__).resolve().parent
    writers = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                     if "json.dumps(" in p.read_text(encoding="utf-8"))
    # still calling json.dumps themselves, outside this change: scenarios (a fingerprint's
    # canonical text), training (a policy zip's member), the topology codec, the tuned tables
    assert [w for w in writers if w not in ("checks.py", "scenarios.py", "training.py",
                                            "topology/_codec.py", "experiments/tuned.py")] == []
