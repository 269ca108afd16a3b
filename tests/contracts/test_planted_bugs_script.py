"""``studies/planted_bugs.py`` can still plant every bug: each original text occurs once.

The script plants each known metric bug into a copy of the checkout and runs the tests that
must catch it; it refuses a bug whose original text no longer occurs exactly once (a
refactor moved it), but it runs outside the test tiers, so such a drift would go unseen
until someone ran it. This keeps it in step with the code on every run of the fast tier.
"""

from __future__ import annotations

import importlib.util

import pytest
from paths import ROOT

_SPEC = importlib.util.spec_from_file_location("planted_bugs", ROOT / "studies" / "planted_bugs.py")
planted_bugs = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(planted_bugs)


@pytest.mark.parametrize("name", sorted(planted_bugs.BUGS))
def test_every_planted_bug_still_has_its_original_text_once(name):
    path, old, new = planted_bugs.BUGS[name]
    source = (ROOT / path).read_text(encoding="utf-8")
    assert source.count(old) == 1, f"{name}: {path} holds its original {source.count(old)} times"
    assert old != new


@pytest.mark.parametrize("name", sorted(planted_bugs.TARGETED))
def test_every_targeted_bug_names_tests_that_exist(name):
    for test in planted_bugs.TARGETED[name][3]:
        assert (ROOT / test.split("::")[0]).is_file(), test
