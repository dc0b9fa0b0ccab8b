""":class:`RobosuiteTask`: a robosuite 1.5.2 Panda task behind aril's task interface.

The env is :class:`~aril.tasks.robosuite.env.RobosuiteEnv` (lean step, exact snapshots), the
instances :class:`~aril.tasks.robosuite.instances.RobosuiteInstance` (the seed of robosuite's
reset generator), the expert a state-feedback phase machine
(:func:`~aril.tasks.robosuite.experts.make_expert`). robosuite is imported only when an env
is first needed (about 1.5 s, and its first step compiles numba code for about 10 s in a
fresh install), so ``import aril`` does not pay for it, and a machine without it gets one
line naming the install command.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from aril.tasks.registry import Task, TaskSizes
from aril.tasks.robosuite.experts import make_expert
from aril.tasks.robosuite.instances import RobosuiteInstance
from aril.tasks.robosuite.specs import (
    ACTION_DIM,
    EEF_POS,
    GOAL_DIM,
    GRIPPER_OPEN,
    MOVE_SCALE,
    RobosuiteSpec,
    get_spec,
)

INSTALL = (
    "pip install --no-deps robosuite==1.5.2 && "
    "pip install numba scipy opencv-python-headless termcolor Pillow"
)
"""How to install robosuite beside aril: ``--no-deps``, since its dependencies pull
``mink==0.0.5``, which forces numpy 1.26; robosuite 1.5.2 runs on aril's numpy 2 and mujoco
3.8.1 with these five of its dependencies."""

ROTATION = slice(3, 6)
"""The rotation numbers of an action (OSC_POSE's axis-angle delta)."""

CAMERA: Mapping[str, Any] = {
    "distance": 1.7,
    "azimuth": 180.0,
    "elevation": -30.0,
    "lookat": (-0.05, 0.0, 0.9),
}
"""The free camera of the robosuite tasks (:attr:`Task.camera`): in front of the table
(world +x), facing the Panda, high enough to see into Can's bins; screen right is about
world -y."""


def require_robosuite() -> None:
    """Raise a one-line ``ValueError`` naming the install command if robosuite is missing."""
    if importlib.util.find_spec("robosuite") is None:
        raise ValueError(f"robosuite tasks need robosuite: run  {INSTALL}")


@dataclass(frozen=True, kw_only=True)
class RobosuiteTask(Task):
    """A robosuite Panda task: what :class:`~aril.tasks.registry.Task` states, and its
    :class:`~aril.tasks.robosuite.specs.RobosuiteSpec` (env name, objects, goal rule).

    The flat state is robosuite's proprioceptive and object observation, the gripper ramp
    and a 3-number goal (table in :mod:`aril.tasks.robosuite.specs`). The action is
    robosuite's OSC_POSE delta (position, axis-angle rotation) and the gripper, each in
    [-1, 1]. Success is robosuite's ``_check_success()``, computed at each step.
    """

    family: ClassVar[str] = "robosuite"

    spec: RobosuiteSpec
    """The robosuite facts of the task."""

    def make_env(
        self,
        randomize_start: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        max_steps: int | None = None,
    ) -> Any:
        """A :class:`~aril.tasks.robosuite.env.RobosuiteEnv`. ``randomize_start`` is
        accepted for the interface: robosuite's own reset noise (joint positions, object
        placement) is the instance, drawn from its seed, and no steps run before step 0."""
        require_robosuite()
        # Here, not at the top: robosuite costs about 1.5 s to import.
        from aril.tasks.robosuite.env import RobosuiteEnv

        env = RobosuiteEnv(
            self.spec.name,
            max_steps=self.max_steps if max_steps is None else max_steps,
            render_mode=render_mode,
            width=width,
            height=height,
        )
        env.task = self
        return env

    def sample_instance(self, seed: int, randomize_start: bool = True) -> Any:
        """The instance of ``seed`` (no env needed: robosuite draws it at reset)."""
        return RobosuiteInstance(task=self.name, seed=seed)

    def instance_from_dict(self, d: Mapping[str, Any]) -> Any:
        """See :meth:`aril.tasks.robosuite.instances.RobosuiteInstance.from_dict`."""
        inst = RobosuiteInstance.from_dict(dict(d))
        if inst.task != self.name:
            raise ValueError(f"instance is for task {inst.task!r}, not {self.name!r}")
        return inst

    def step_timer(self, steps: int, clock: Callable[[], float] = time.perf_counter) -> Any:
        """:class:`~aril.tasks.robosuite.overhead.RobosuiteStepTimer`."""
        require_robosuite()
        # Here, not at the top: the timer imports robosuite.
        from aril.tasks.robosuite.overhead import RobosuiteStepTimer

        return RobosuiteStepTimer(self.name, steps, clock)

    # --- takeover disturbances (expert-check --takeover) ---------------------------------

    def random_disturbance(self, rng: np.random.Generator) -> np.ndarray:
        """A random disturbed action "of the kind a learner's policy makes": uniform on the
        position and gripper numbers, no rotation. Uniform random rotations (0.5 rad a step
        about random axes) twist the Panda's wrist toward its joint limits, where the OSC
        stalls; no imitation policy of these experts turns the hand so. Draws the same 7
        numbers as the default, so the generator's stream stays in step."""
        a = rng.uniform(self.action_low, self.action_high, size=self.action_dim)
        a[ROTATION] = 0.0
        return a

    def disturbance_noise(self, rng: np.random.Generator) -> np.ndarray:
        """Noise on the expert's action for a noisy disturbance: N(0, 0.5) on the position
        and gripper numbers, N(0, 0.05) on the rotation (the same 7 draws, scaled)."""
        noise = rng.normal(0.0, 0.5, self.action_dim)
        noise[ROTATION] *= 0.1
        return noise

    def object_xyz(self) -> tuple[tuple[int, int, int], ...]:
        """The objects' positions (Lift: the cube; Stack: cubes A and B; Can: the can)."""
        names = {"rs_lift": ("cube_pos",), "rs_stack": ("cubeA_pos", "cubeB_pos")}
        out = []
        for obs in names.get(self.name, ("Can_pos",)):
            i = self.spec.obs_index(obs)
            out.append((i, i + 1, i + 2))
        return tuple(out)


def robosuite_task(
    spec: RobosuiteSpec | str,
    presets: Mapping[str, TaskSizes],
    train_defaults: Mapping[str, Any] | None = None,
) -> RobosuiteTask:
    """The :class:`RobosuiteTask` of ``spec`` (a spec or its name), with its phase-machine
    expert; pass it to :func:`aril.tasks.register_task`."""
    if isinstance(spec, str):
        spec = get_spec(spec)
    return RobosuiteTask(
        name=spec.name,
        title=spec.title,
        max_steps=spec.max_steps,
        state_layout=spec.state_layout,
        expert=make_expert(spec.name),
        goal_dim=GOAL_DIM,
        action_dim=ACTION_DIM,
        gym_id=None,
        gripper_xyz=(EEF_POS, EEF_POS + 1, EEF_POS + 2),
        spec=spec,
        presets=dict(presets),
        train_defaults=dict(train_defaults or {}),
        camera=CAMERA,
        gripper_open=GRIPPER_OPEN,
        move_scale=MOVE_SCALE,
    )


__all__ = ["CAMERA", "INSTALL", "RobosuiteTask", "require_robosuite", "robosuite_task"]
