"""One vocabulary: every closed set of strings is a ``(str, Enum)`` with one ``parse``.

Issue 28 item 1: the action kind, the link delay mode, the reward mode and the objective (as
the link hold and the channel's contention before them) are each defined once, next to the
code that gives them meaning; argparse and tyro read their values, and no other module
compares against the set of their strings (an AST scan of the package, below).
"""

from __future__ import annotations

import ast
import re
import typing
from enum import Enum
from pathlib import Path

import pytest
from paths import ROOT

from etc_envs.actions import ACTION_KINDS, Action, ActionKind
from etc_envs.checks import UsageError
from etc_envs.observation import Observation
from etc_envs.reward import OBJECTIVES, Objective, Reward, RewardMode, check_objective
from etc_envs.sim.channel import Contention
from etc_envs.sim.links import DelayMode, Hold, LinkConfig
from etc_envs.training import Algorithm

#: Each enum, the ``what`` its parse names by default, and its own module (the only one
#: that may spell out its values together).
VOCABULARY: list[tuple[type[Enum], str, str]] = [
    (ActionKind, "action kind", "etc_envs/actions.py"),
    (RewardMode, "reward", "etc_envs/reward.py"),
    (Objective, "objective", "etc_envs/reward.py"),
    (DelayMode, "delay_mode", "etc_envs/sim/links.py"),
    (Hold, "hold", "etc_envs/sim/links.py"),
    (Contention, "contention", "etc_envs/sim/channel.py"),
    (Observation, "observation", "etc_envs/observation.py"),
    (Algorithm, "algo", "etc_envs/training.py"),
]


def values(enum: type[Enum]) -> tuple[str, ...]:
    """The enum's strings, in definition order."""
    return tuple(m.value for m in enum)


def _ids(entry: tuple[type[Enum], str, str]) -> str:
    return entry[0].__name__


@pytest.mark.parametrize("entry", VOCABULARY, ids=_ids)
def test_parse_takes_every_value_and_member(entry):
    enum, _, _ = entry
    if hasattr(enum, "values"):   # the enums the command line lists
        assert enum.values() == values(enum)
    assert len(values(enum)) >= 2
    for member in enum:
        assert enum.parse(member.value) is member
        assert enum.parse(member) is member
        assert member == member.value   # a str enum: comparisons with stored strs hold


@pytest.mark.parametrize("entry", VOCABULARY, ids=_ids)
@pytest.mark.parametrize("bad", ["x", "", None, 1, ["binary"], "BINARY", " team"])
def test_parse_refuses_others_with_one_message_naming_the_values(entry, bad):
    enum, what, _ = entry
    with pytest.raises(UsageError) as info:
        enum.parse(bad)
    message = str(info.value)
    assert message.startswith(f"{what} must be ") and "\n" not in message
    for value in values(enum):
        assert value in message
    with pytest.raises(UsageError, match="^--flag must be "):
        enum.parse(bad, "--flag")


def test_action_stores_the_plain_str_and_the_old_names_still_work():
    action = Action(ActionKind.BINARY)
    assert type(action.kind) is str and action.kind == "binary"
    assert repr(action) == repr(Action("binary"))
    assert ACTION_KINDS == ("binary", "threshold") == ActionKind.values()
    with pytest.raises(UsageError, match="^action kind must be 'binary' or 'threshold', "
                                         "got 'x'$"):
        Action("x")


def test_reward_stores_plain_strs_and_the_old_names_still_work():
    reward = Reward(objective=Objective.EXCESS, mode=RewardMode.LOCAL)
    assert type(reward.objective) is str and type(reward.mode) is str
    assert repr(reward) == repr(Reward(objective="excess", mode="local"))
    assert OBJECTIVES == ("tracking", "excess", "fidelity") == Objective.values()
    assert check_objective(Objective.FIDELITY) == "fidelity"
    assert type(check_objective("tracking")) is str
    with pytest.raises(UsageError, match="^objective must be one of 'tracking', 'excess', "
                                         "'fidelity', got 'x'$"):
        check_objective("x")
    with pytest.raises(UsageError, match="^reward must be 'team' or 'local', got 'x'$"):
        Reward(mode="x")


def test_link_config_stores_the_plain_delay_mode():
    links = LinkConfig(delay=2, delay_mode=DelayMode.RANDOM)
    assert type(links.delay_mode) is str and links.delay_mode == "random"
    assert repr(links) == repr(LinkConfig(delay=2, delay_mode="random"))
    with pytest.raises(UsageError, match="^delay_mode must be 'fixed' or 'random', got 'x'$"):
        LinkConfig(delay_mode="x")


def test_the_command_line_takes_its_delay_modes_from_the_enum():
    from etc_envs.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "evaluate" in a.choices)
    option = next(a for a in sub.choices["evaluate"]._actions
                  if "--delay-mode" in a.option_strings)
    assert tuple(option.choices) == DelayMode.values()


def test_train_config_takes_its_choices_from_the_enums():
    from etc_envs.training import Config

    hints = typing.get_type_hints(Config)
    for name, enum in (("action", ActionKind), ("reward", RewardMode),
                       ("objective", Objective)):
        assert typing.get_args(hints[name]) == enum.values()


# ------------------------------------------------------------------ one place per value set
def _package_files() -> list[Path]:
    return sorted(ROOT.glob("etc_envs/**/*.py"))


def literal_sets(source: str) -> list[tuple[int, frozenset[str]]]:
    """Every tuple, list or set display of two or more string constants: (line, strings)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and len(node.elts) >= 2:
            if all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
                found.append((node.lineno, frozenset(e.value for e in node.elts)))
    return sorted(found, key=lambda item: item[0])


def spelled_out_sets(files: list[Path]) -> list[str]:
    """``path:line`` of every literal set of an enum's values outside the enum's module.

    A set of two or more of one enum's strings (and nothing else) is a check of that
    vocabulary (``x in ("binary", "threshold")``, ``choices=("fixed", "random")``, a
    second ``KINDS = (...)``): it belongs in the enum's parse.
    """
    bad = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        for line, strings in literal_sets(path.read_text(encoding="utf-8")):
            for enum, _, home in VOCABULARY:
                if rel != home and strings <= set(values(enum)):
                    bad.append(f"{rel}:{line} spells out {enum.__name__} {sorted(strings)}")
    return bad


def test_no_module_but_the_enums_own_spells_out_a_value_set():
    assert spelled_out_sets(_package_files()) == []


def test_the_scan_finds_a_planted_check(tmp_path, monkeypatch):
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    planted = tmp_path / "etc_envs" / "planted.py"
    planted.parent.mkdir()
    lines = [f"ok = {values(enum)!r}" for enum, _, _ in VOCABULARY]
    planted.write_text("\n".join(["def f(x):", "    return x in ('threshold', 'binary')",
                                  *lines]) + "\n")
    found = spelled_out_sets([planted])
    assert found[0] == "etc_envs/planted.py:2 spells out ActionKind ['binary', 'threshold']"
    assert len(found) == 1 + len(VOCABULARY)


# ------------------------------------------------------------------ no issue numbers in code
_ISSUE = re.compile(r"\b(?:issues?|item) (?:#?\d+)\b", re.IGNORECASE)


def issue_numbers(paths) -> list[str]:
    """``path:line`` of each issue (or item) number in the package's code and comments."""
    return [f"{path.relative_to(ROOT)}:{k}" for path in paths
            for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if _ISSUE.search(line)]


def test_the_package_names_no_issue_numbers():
    # they belong in CHANGELOG.md: the code says what it does, not which ticket asked
    assert issue_numbers(_package_files()) == []


def test_the_issue_scan_finds_a_planted_number(tmp_path, monkeypatch):
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    planted = tmp_path / "etc_envs" / "planted.py"
    planted.parent.mkdir()
    planted.write_text("x = 1  # fixed for issue 15\ny = 2  # item 3 of the plan\nz = 3\n")
    assert issue_numbers([planted]) == ["etc_envs/planted.py:1", "etc_envs/planted.py:2"]
