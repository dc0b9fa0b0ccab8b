"""The family interface (:class:`aril.tasks.protocol.TaskEnv`): every built-in family's env
gives all of it, a new family's missing members are named at registration, and the default
step timer works on any env that gives it."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import pytest

from aril.tasks import TASKS, Task, get_task, register_task, registry_scope
from aril.tasks.protocol import MEMBERS, TaskEnv, missing_members


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_built_in_task_env_gives_the_whole_interface(name):
    env = get_task(name).make_env()
    try:
        assert missing_members(env) == []
        assert isinstance(env, TaskEnv)
    finally:
        env.close()


def test_the_protocol_lists_every_member_with_a_docstring():
    for name in MEMBERS:
        member = getattr(TaskEnv, name, None)
        if member is None:  # an annotated attribute
            assert name in TaskEnv.__annotations__
        else:
            doc = member.fget.__doc__ if isinstance(member, property) else member.__doc__
            assert doc and doc.strip(), name


def test_missing_members_names_what_an_env_lacks():
    class Half:
        task = max_steps = steps = physics_steps = instance = None
        model = data = None

        def reset(self, *, seed=None, options=None):
            return None, {}

        advance = step = flat_state = is_success = reset
        snapshot = restore = render = close = reset
        prepare_render = 3  # not callable: counts as missing

    assert missing_members(Half()) == ["configure_camera", "prepare_render"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class _HalfFamilyTask(Task):
    family: ClassVar[str] = "half"

    def make_env(self, **kwargs: Any) -> Any:
        class Env:
            def close(self) -> None:
                pass

        return Env()


def test_a_new_family_whose_env_lacks_members_is_refused_in_one_line():
    base = get_task("pick_and_place")
    task = _HalfFamilyTask(
        name="half_task",
        title="half",
        max_steps=5,
        state_layout=base.state_layout,
        expert=base.expert,
    )
    with registry_scope():
        with pytest.raises(ValueError) as e:
            register_task(task)
        msg = str(e.value)
        assert "\n" not in msg
        assert "'half_task'" in msg and "family 'half'" in msg
        assert "lacks reset, advance, step" in msg and "TaskEnv" in msg
        assert "half_task" not in TASKS
