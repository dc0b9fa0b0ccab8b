"""Demonstrations: ``Trajectory``, ``DemoDataset`` (one validated file), and collection."""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from aril.envs import check_stored_task, instance_from_dict, make_env, sample_instance
from aril.tasks import get_task, make_expert
from aril.version import __version__

SOURCES = ("passive", "active", "manual", "human")
"""Where a demonstration came from: a full demo on a fresh instance (``passive``), an expert
takeover where the learner raised an alarm (``active``), a full demo on an instance the
learner found unfamiliar (``manual``), or a person teleoperating the robot after an alarm or
a takeover of their own (``human``, recorded by ``aril serve``)."""

FORMAT_VERSION = 1
"""Version of the on-disk dataset layout."""


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, or for another task. The message names the file."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One expert demonstration (possibly starting mid-episode, after a takeover)."""

    states: np.ndarray
    """Flat states the expert acted in, ``(T, state_dim)``, float64."""
    actions: np.ndarray
    """Expert actions, ``(T, action_dim)``, within the task's action bounds."""
    next_states: np.ndarray
    """States after each action, ``(T, state_dim)``: ``next_states[t]`` follows
    ``states[t]`` within this trajectory."""
    instance: Any
    """The task instance of the episode."""
    success: bool
    """Whether the expert solved the task within its step budget."""
    source: str = "passive"
    """One of :data:`SOURCES`."""
    takeover_step: int = 0
    """Episode step at which the expert took over (0 for a full demonstration)."""
    info: dict[str, Any] = field(default_factory=dict)
    """JSON-ready details of how it was recorded (``aril serve``: the gate, the uncertainty at
    the takeover, what ended the segment); empty for the loops' demonstrations."""

    def __post_init__(self) -> None:
        spec = get_task(self.instance.task)
        s = np.asarray(self.states, dtype=np.float64)
        a = np.asarray(self.actions, dtype=np.float64)
        n = np.asarray(self.next_states, dtype=np.float64)
        T = s.shape[0] if s.ndim == 2 else -1
        if s.shape != (T, spec.state_dim) or T < 1:
            raise ValueError(f"states must have shape (T>=1, {spec.state_dim}), got {s.shape}")
        if a.shape != (T, spec.action_dim):
            raise ValueError(f"actions must have shape ({T}, {spec.action_dim}), got {a.shape}")
        if n.shape != s.shape:
            raise ValueError(f"next_states must have shape {s.shape}, got {n.shape}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if self.takeover_step < 0:
            raise ValueError(f"takeover_step must be >= 0, got {self.takeover_step}")
        if not isinstance(self.info, dict):
            raise ValueError(f"info must be a dict, got {type(self.info).__name__}")
        for name, arr in (("states", s), ("actions", a), ("next_states", n)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"trajectory {name} contain NaN or inf")
            arr.setflags(write=False)
        object.__setattr__(self, "states", s)
        object.__setattr__(self, "actions", a)
        object.__setattr__(self, "next_states", n)
        object.__setattr__(self, "success", bool(self.success))
        object.__setattr__(self, "takeover_step", int(self.takeover_step))
        object.__setattr__(self, "info", dict(self.info))

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def task(self) -> str:
        """The task name."""
        return self.instance.task


@dataclass
class DemoDataset:
    """A list of trajectories of one task, with metadata, saved to one ``.npz`` file."""

    task: str
    """Task name; every trajectory belongs to it."""
    trajectories: list[Trajectory] = field(default_factory=list)
    """The demonstrations, in collection order."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Free-form JSON-ready metadata (seeds, counts of failed demonstrations, ...)."""

    def __post_init__(self) -> None:
        get_task(self.task)
        for i, tr in enumerate(self.trajectories):
            if tr.task != self.task:
                raise ValueError(f"trajectory {i} is for task {tr.task!r}, not {self.task!r}")

    def __len__(self) -> int:
        return len(self.trajectories)

    def add(self, traj: Trajectory) -> None:
        """Append a trajectory of this dataset's task."""
        if traj.task != self.task:
            raise ValueError(f"trajectory is for task {traj.task!r}, not {self.task!r}")
        self.trajectories.append(traj)

    def successful(self) -> DemoDataset:
        """A dataset of only the successful trajectories (what learning should use)."""
        return DemoDataset(
            self.task, [t for t in self.trajectories if t.success], dict(self.metadata)
        )

    @property
    def n_transitions(self) -> int:
        """Total number of (state, action, next state) triples."""
        return sum(len(t) for t in self.trajectories)

    def arrays(self) -> dict[str, np.ndarray]:
        """Concatenated ``states``, ``actions``, ``next_states`` and ``traj_index`` (which
        trajectory each row belongs to), for training."""
        if not self.trajectories:
            spec = get_task(self.task)
            d = spec.state_dim
            return {
                "states": np.zeros((0, d)),
                "actions": np.zeros((0, spec.action_dim)),
                "next_states": np.zeros((0, d)),
                "traj_index": np.zeros(0, dtype=np.int64),
            }
        return {
            "states": np.concatenate([t.states for t in self.trajectories]),
            "actions": np.concatenate([t.actions for t in self.trajectories]),
            "next_states": np.concatenate([t.next_states for t in self.trajectories]),
            "traj_index": np.concatenate(
                [np.full(len(t), i, dtype=np.int64) for i, t in enumerate(self.trajectories)]
            ),
        }

    # --- persistence ------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the dataset atomically: a temporary file in the same folder, then a rename."""
        path = Path(path)
        spec = get_task(self.task)
        arr = self.arrays()
        lengths = np.array([len(t) for t in self.trajectories], dtype=np.int64)
        header = {
            "format_version": FORMAT_VERSION,
            "task": self.task,
            "family": spec.family,
            "state_dim": spec.state_dim,
            "state_layout": list(spec.state_layout),
            "aril_version": __version__,
            "metadata": self.metadata,
            "trajectories": [_trajectory_meta(t) for t in self.trajectories],
        }
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
            lengths=lengths,
            states=arr["states"],
            actions=arr["actions"],
            next_states=arr["next_states"],
        )
        atomic_write_bytes(path, buf.getvalue())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, task: str | None = None) -> DemoDataset:
        """Load and validate a dataset file.

        Args:
            path: the ``.npz`` file.
            task: if given, the task the file must be for.

        Raises:
            DatasetError: one line naming the file and the problem.
        """
        path = Path(path)

        def fail(problem: str) -> DatasetError:
            return DatasetError(f"{path}: {problem}")

        if not path.is_file():
            raise fail("no such dataset file")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
            raise fail(f"not a readable aril dataset (truncated or corrupt: {e})") from None
        missing = {"header", "lengths", "states", "actions", "next_states"} - set(data)
        if missing:
            raise fail(f"not an aril dataset (missing {', '.join(sorted(missing))})")
        try:
            header = json.loads(data["header"].tobytes().decode())
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise fail("corrupt header") from None
        if header.get("format_version") != FORMAT_VERSION:
            raise fail(f"unsupported format version {header.get('format_version')!r}")
        spec = check_stored_task(header, task, "dataset", fail)
        file_task, d, n_act = spec.name, spec.state_dim, spec.action_dim
        lengths = data["lengths"]
        metas = header.get("trajectories", [])
        total = int(lengths.sum()) if lengths.size else 0
        if lengths.ndim != 1 or len(metas) != lengths.shape[0] or np.any(lengths < 1):
            raise fail("trajectory table does not match the stored lengths")
        for name, width in (("states", d), ("actions", n_act), ("next_states", d)):
            if data[name].shape != (total, width):
                what = f"task {file_task!r} has {n_act} actions" if name == "actions" else None
                raise fail(
                    f"{name} has shape {data[name].shape}, expected {(total, width)}"
                    + (f" ({what})" if what else "")
                )
        trajs: list[Trajectory] = []
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        try:
            for i, meta in enumerate(metas):
                sl = slice(int(offsets[i]), int(offsets[i + 1]))
                trajs.append(
                    Trajectory(
                        states=data["states"][sl],
                        actions=data["actions"][sl],
                        next_states=data["next_states"][sl],
                        instance=instance_from_dict(meta["instance"]),
                        success=meta["success"],
                        source=meta["source"],
                        takeover_step=meta["takeover_step"],
                        # Older files (and the loops' demonstrations) have no info.
                        info=meta.get("info", {}),
                    )
                )
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"invalid trajectory {len(trajs)}: {e}") from None
        return cls(file_task, trajs, dict(header.get("metadata", {})))


def _trajectory_meta(t: Trajectory) -> dict[str, Any]:
    """A trajectory's entry in the dataset header (``info`` only when it has any, so that
    datasets without it are written exactly as before)."""
    meta: dict[str, Any] = {
        "instance": t.instance.to_dict(),
        "success": t.success,
        "source": t.source,
        "takeover_step": t.takeover_step,
    }
    if t.info:
        meta["info"] = t.info
    return meta


def umask_mode(mode: int = 0o666) -> int:
    """``mode`` as the process umask would leave it for a newly created file or directory.

    ``tempfile`` creates its files 0600 and directories 0700; a result renamed into place
    gets the permissions an ordinary ``open`` or ``mkdir`` would have given it.
    """
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


def atomic_write_bytes(path: str | os.PathLike, payload: bytes) -> None:
    """Write ``payload`` to ``path`` so that readers see the old file or the new, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, umask_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def concat(datasets: Iterable[DemoDataset]) -> DemoDataset:
    """Join datasets of one task (metadata of the first is kept)."""
    ds = list(datasets)
    if not ds:
        raise ValueError("concat needs at least one dataset")
    out = DemoDataset(ds[0].task, [], dict(ds[0].metadata))
    for d in ds:
        for t in d.trajectories:
            out.add(t)
    return out


@dataclass(frozen=True)
class Stream:
    """A named stream of instance seeds: what one kind of instance is drawn from."""

    name: str
    """Stream name, e.g. ``"passive"``."""
    key: int
    """The entropy that tells this stream's seeds apart from every other stream's."""
    held_out: bool = False
    """Odd instance seeds (the test set); every other stream gives even ones, so that no
    test instance can ever be a training instance."""


STREAMS: dict[str, Stream] = {}
"""Every instance stream, by name. Keys never collide: :func:`register_stream` refuses one
that would."""


def _legacy_key(name: str) -> int:
    # The key every stream had before this table: the first 4 bytes of the name, read
    # little-endian. Kept for the streams that existed then, so that their seeds (and every
    # committed record) stay exactly as they were; "calibration" and "calibrate" shared it.
    return int.from_bytes(name.encode(), "little") % (2**32)


def _hashed_key(name: str) -> int:
    # 64 bits of SHA-256 of the whole name, offset past the 32-bit legacy range, so that
    # a new stream can never replay an old one, nor another new one short of a 64-bit clash.
    return 2**32 + int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")


def register_stream(name: str, *, held_out: bool = False, legacy: bool = False) -> Stream:
    """Add an instance stream to :data:`STREAMS`.

    Args:
        name: a new stream name.
        held_out: a test stream (odd seeds).
        legacy: key it as streams were keyed before the table (only for the streams that
            existed then, whose seeds must not move).

    Raises:
        ValueError: the name is taken, or its key collides with a registered stream's.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a stream name must be a non-empty string, got {name!r}")
    if name in STREAMS:
        raise ValueError(f"instance stream {name!r} is already registered")
    key = _legacy_key(name) if legacy else _hashed_key(name)
    for other in STREAMS.values():
        if other.key == key:
            raise ValueError(
                f"instance stream {name!r} would replay stream {other.name!r} (same key {key})"
            )
    stream = Stream(name, key, held_out)
    STREAMS[name] = stream
    return stream


for _name in (
    # Every stream that existed before the table, with its old key.
    "passive",  # full demonstrations of PL and of AL's passive part
    "active",  # instances the agent attempts in autonomous AL
    "manual",  # instances the simulated expert proposes in manual AL
    "calibration",  # expert demonstrations that calibrate quantile thresholds
    "collect",  # aril collect's default
    "expert_check",  # aril expert-check
    "dynamics-check",  # aril train's held-out dynamics error
    "heldout",  # held-out expert states of the tests
    "fresh",  # fresh expert states of the tests
):
    register_stream(_name, legacy=True)
register_stream("test", held_out=True, legacy=True)  # the fixed held-out test set
VALIDATION_STREAM = "validation"
"""The stream design choices are checked on (``aril validate-choices``, the warm-start and
default-gate choices): never ``"test"``."""
register_stream(VALIDATION_STREAM)

CALIBRATION_STREAM = "calibration"
"""The stream of the held-out expert demonstrations that calibrated threshold rules use."""

POLICY_CALIBRATION_STREAM = "policy_calibration"
"""The stream of the policy's own calibration rollouts (the ``success_*`` threshold rules of
the failure-prediction protocol): disjoint from training, validation and test instances."""
register_stream(POLICY_CALIBRATION_STREAM)


def instance_seeds(seed: int, n: int, stream: str) -> list[int]:
    """``n`` instance seeds for experiment seed ``seed`` from stream ``stream``.

    Training streams give even numbers and the ``"test"`` stream odd ones, so that no test
    instance can ever be a training instance.

    Raises:
        ValueError: ``n < 0``, or a stream that is not in :data:`STREAMS`.
    """
    if n < 0:
        raise ValueError(f"number of instance seeds must be >= 0, got {n}")
    try:
        st = STREAMS[stream]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown instance stream {stream!r}; valid streams: {', '.join(sorted(STREAMS))} "
            "(aril.data.demos.register_stream adds one)"
        ) from None
    raw = np.random.SeedSequence([st.key, int(seed)]).generate_state(max(n, 1), dtype=np.uint64)
    base = (raw[:n] >> np.uint64(2)).astype(np.int64) * 2
    return [int(b) + (1 if st.held_out else 0) for b in base]


def held_out_seeds(n: int) -> list[int]:
    """The fixed held-out test instances: the same for every experiment seed."""
    return instance_seeds(0, n, "test")


def summarize(trajs: Sequence[Trajectory]) -> dict[str, Any]:
    """Counts by source and success, and the total number of expert steps."""
    return {
        "trajectories": len(trajs),
        "successful": sum(t.success for t in trajs),
        "expert_steps": sum(len(t) for t in trajs),
        "by_source": {s: sum(t.source == s for t in trajs) for s in SOURCES},
    }


def demonstrate(env, expert, source: str = "passive", max_steps: int | None = None):
    """Let ``expert`` act from the env's current state until the task is solved.

    The expert's step budget (``max_steps``, default the task's episode length) counts from
    the current state, so a takeover late in an episode still gets a full budget.

    Args:
        env: a task's env (:func:`aril.envs.make_env`) after ``reset``, possibly mid-episode.
        expert: an :data:`~aril.tasks.fetch.experts.Expert`.
        source: the :data:`SOURCES` label of the demonstration.
        max_steps: the expert's step budget.

    Returns:
        The :class:`Trajectory` (``success=False`` if the budget ran out), or ``None`` if the
        task is already solved and there is nothing to demonstrate.
    """
    budget = env.task.max_steps if max_steps is None else int(max_steps)
    if budget <= 0:
        raise ValueError(f"expert step budget must be positive, got {budget}")
    takeover = env.steps
    s = env.flat_state()
    if env.is_success():
        return None
    states, actions, nexts = [], [], []
    success = False
    clip = env.task.clip_action  # shape and finiteness checked; bounds as the env applies them
    while len(states) < budget and not success:
        try:
            a = clip(expert(s))
        except ValueError as e:
            raise ValueError(f"the scripted expert returned a bad action: {e}") from None
        s2, success, _ = env.advance(a)  # the expert's budget, not the episode's, limits it
        states.append(s)
        actions.append(a)
        nexts.append(s2)
        s = s2
    return Trajectory(
        states=np.array(states),
        actions=np.array(actions),
        next_states=np.array(nexts),
        instance=env.instance,
        success=success,
        source=source,
        takeover_step=takeover,
    )


def _progress(total: int, desc: str, enabled: bool):
    return tqdm(total=total, desc=desc, unit="demo", disable=not enabled, dynamic_ncols=True)


def collect(
    task: str,
    episodes: int,
    seed: int,
    randomize_gripper: bool = True,
    progress: bool = False,
    stream: str = "collect",
) -> DemoDataset:
    """Collect ``episodes`` successful full expert demonstrations on fresh instances.

    An expert demonstration that fails is discarded, counted in
    ``metadata["failed_demos"]``, and replaced by one on a new instance.

    Args:
        task: task name.
        episodes: number of demonstrations wanted.
        seed: experiment seed; the instance seeds derive from it (:func:`instance_seeds`).
        randomize_gripper: randomise the start as the task's family does (Fetch: the gripper
            start, as the paper's authors did).
        progress: show a progress bar on stderr.
        stream: name of the instance-seed stream (distinct streams give distinct instances).
    """
    if episodes < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes}")
    env = make_env(task, randomize_start=randomize_gripper)
    expert = make_expert(task)
    max_failures = 10 + episodes
    seeds = iter(instance_seeds(seed, episodes + max_failures, stream))
    ds = DemoDataset(task, [], {})
    failed = 0
    with _progress(episodes, f"collect {task}", progress) as bar:
        while len(ds) < episodes:
            inst_seed = next(seeds, None)
            if inst_seed is None:
                raise RuntimeError(f"the {task} expert failed {failed} demonstrations; giving up")
            env.reset(options={"instance": sample_instance(task, inst_seed, randomize_gripper)})
            traj = demonstrate(env, expert, source="passive")
            if traj is None or not traj.success:
                failed += 1
                continue
            ds.add(traj)
            bar.update(1)
    ds.metadata.update(
        {
            "seed": int(seed),
            "stream": stream,
            "failed_demos": failed,
            "randomize_gripper": bool(randomize_gripper),
        }
    )
    return ds


TAKEOVER_STEPS = (5, 30)
"""Range (inclusive) of disturbed steps before the expert takes over in ``expert_check``."""


def expert_check(
    task: str,
    episodes: int,
    seed: int = 0,
    takeover: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Measure the scripted expert: success rate and steps, from reset or after a takeover.

    With ``takeover``, each episode first runs 5 to 30 disturbed actions from the instance
    start: either the task's random actions (:meth:`aril.tasks.Task.random_disturbance`,
    uniform over the action box by default), or the expert's actions plus the task's noise
    (:meth:`aril.tasks.Task.disturbance_noise`, N(0, 0.5) by default), half the episodes
    each. Then the expert takes over with its full step budget.
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    env = make_env(task)
    spec, expert = env.task, make_expert(task)
    rng = np.random.default_rng(seed)
    seeds = instance_seeds(seed, episodes, "expert_check")
    successes, steps, pre_solved = [], [], 0
    with _progress(episodes, f"expert-check {task}", progress) as bar:
        for inst_seed in seeds:
            env.reset(options={"instance": sample_instance(task, inst_seed)})
            if takeover:
                k = int(rng.integers(TAKEOVER_STEPS[0], TAKEOVER_STEPS[1] + 1))
                random_mode = rng.uniform() < 0.5
                for _ in range(k):
                    # The task's disturbances (Task.random_disturbance, disturbance_noise):
                    # by default uniform over the action box, or N(0, 0.5) on the expert's.
                    if random_mode:
                        a = spec.random_disturbance(rng)
                    else:
                        a = spec.clip_action(expert(env.flat_state()) + spec.disturbance_noise(rng))
                    # The lean step: the disturbance needs no reward.
                    _, solved, _ = env.advance(a)
                    if solved:
                        break
            traj = demonstrate(env, expert)
            if traj is None:
                pre_solved += 1
                successes.append(True)
                steps.append(0)
            else:
                successes.append(traj.success)
                steps.append(len(traj))
            bar.update(1)
    ok = np.array(successes)
    st = np.array(steps)
    return {
        "task": task,
        "episodes": episodes,
        "seed": seed,
        "takeover": takeover,
        "success_rate": float(ok.mean()),
        "mean_steps": float(st.mean()),
        "mean_steps_successful": float(st[ok].mean()) if ok.any() else None,
        "max_steps": int(st.max()),
        "expert_budget": env.task.max_steps,
        "solved_before_takeover": pre_solved,
    }
