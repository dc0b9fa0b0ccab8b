"""The reset rule the families' envs share (aril.tasks.reset)."""

from __future__ import annotations

import dataclasses

import pytest

from aril.tasks.reset import InstanceSeeds, check_instance, split_options


@dataclasses.dataclass(frozen=True)
class _Inst:
    task: str
    seed: int


def test_split_options_names_the_unknown_option_and_keeps_allowed_ones():
    inst = _Inst("a", 1)
    assert split_options(None) == (None, {})
    assert split_options({"instance": inst}) == (inst, {})
    assert split_options({"flag": True}, allowed=("flag",)) == (None, {"flag": True})
    with pytest.raises(ValueError, match=r"unknown reset options: \['bogus'\]"):
        split_options({"instance": inst, "flag": True, "bogus": 1}, allowed=("flag",))


def test_seed_reseeds_the_stream_and_unseeded_resets_continue_it():
    a, b = InstanceSeeds(), InstanceSeeds()
    assert a.next(7) == 7
    first = [a.next(None) for _ in range(3)]
    assert b.next(7) == 7
    assert [b.next(None) for _ in range(3)] == first
    assert len(set(first)) == 3 and all(0 <= s < 2**31 - 1 for s in first)
    assert InstanceSeeds().next(8) == 8
    c = InstanceSeeds()
    c.next(8)
    assert c.next(None) != first[0]


def test_check_instance_names_the_type_and_the_task():
    check_instance(_Inst("a", 1), _Inst, "a")
    with pytest.raises(TypeError, match="must be a _Inst, got <class 'int'>"):
        check_instance(3, _Inst, "a")
    with pytest.raises(ValueError, match="instance is for task 'b', but this env runs 'a'"):
        check_instance(_Inst("b", 1), _Inst, "a")
