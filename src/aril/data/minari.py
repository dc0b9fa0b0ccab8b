"""Demonstration datasets to and from `Minari <https://minari.farama.org>`_ (0.5.x, HDF5).

A :class:`~aril.data.demos.DemoDataset` becomes one Minari episode per trajectory:

- ``observations``: the ``T + 1`` states the episode visited, ``states`` followed by the
  last of ``next_states`` (within a trajectory ``next_states[t]`` is ``states[t + 1]``, so
  nothing else is needed to rebuild both), as the env observes them (:func:`split_state`):
  for a Fetch task the Dict of ``observation``, ``achieved_goal`` and ``desired_goal``,
  which concatenated in that order are aril's flat state;
- ``actions``: the ``T`` expert actions;
- ``rewards``: 1.0 on the step that solved the task, else 0.0;
- ``terminations``: True on the last step of a solved episode; ``truncations``: True on
  the last step of one whose expert ran out of its step budget;
- ``infos["is_success"]``: per observation, whether the task is solved in it (the
  gymnasium-robotics info key), ``T + 1`` values.

The dataset metadata holds an ``"aril"`` block (format version, task name, state size and
layout, aril version, the dataset's own metadata), and each episode's metadata the
trajectory's ``aril_source``, ``aril_takeover_step``, ``aril_success``, ``aril_instance``
(the task instance as JSON, whose floats round-trip exactly) and ``aril_info`` (the
trajectory's :attr:`~aril.data.demos.Trajectory.info`, e.g. what ``aril serve`` recorded of a
human segment, as JSON text). The dataset's ``env_spec`` is the gymnasium spec of the
task's ``gym_id`` (when that id is registered), so ``recover_environment()`` makes the
plain gymnasium env (``FetchPickAndPlace-v4``, ``aril/FetchStack2-v0``): its observations
are the ones stored, but it rewards and ends episodes as a gymnasium-robotics Fetch env does
(sparse -1/0, only a time limit), not as the ``rewards`` and ``terminations`` above. Actions
are stored as float64, as the expert gave them (the env's action space is float32).

Round trip: ``load_minari(id)`` returns trajectories whose states, next states and actions
are bit-identical to the exported ones (float64 throughout), with the same instance,
success, source, takeover step and info, in the same order, and the same dataset metadata.
Datasets of format version 1 (earlier aril exports, flat Box observations, no info, no
``env_spec``) are still read.

Datasets live under Minari's local root: ``$MINARI_DATASETS_PATH`` if set, else
``~/.minari/datasets``. Nothing here touches the network.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box, Space

from aril.data.demos import SOURCES, DatasetError, DemoDataset, Trajectory, summarize
from aril.envs import check_stored_task, instance_from_dict
from aril.tasks import Task, get_task
from aril.version import __version__

FORMAT_VERSION = 2
"""Version of the layout described in the module docstring (``metadata["aril"]``). Version
1 stored the flat state as a Box and no ``aril_info``; :func:`load_minari` reads both."""

_FLAT_VERSION = 1
"""The last format version whose observations are the flat state whatever the task."""

ROOT_ENV = "MINARI_DATASETS_PATH"
"""Environment variable that names Minari's local dataset root."""

ID_FORMAT = "[NAMESPACE/]NAME-vN, e.g. aril/pick_and_place-expert-v0"
"""The dataset id format, for error messages."""

_EPISODE_KEYS = ("aril_source", "aril_takeover_step", "aril_success", "aril_instance")
_INFO_KEY = "aril_info"
"""Episode metadata key of the trajectory's info (format version 2 on)."""

# Minari warns about every optional field left unset. eval_env defaults to the env_spec, a
# task whose env is not registered has no env_spec, and the command line promises one line
# on stderr; the fields a caller can give are parameters of export_minari.
_UNSET_FIELD_WARNINGS = (
    r"`(code_permalink|author|author_email|algorithm_name|description|eval_env)` is set to None",
    r"env_spec is None",
)


def check_dataset_id(dataset_id: str) -> str:
    """Check that ``dataset_id`` is a Minari dataset id, ``[NAMESPACE/]NAME-vN``.

    Minari's own parser accepts ids without a version and then fails on them, and lets
    empty namespace components through (``ns//sub/name-v0``); both are refused here.

    Args:
        dataset_id: The id, e.g. ``"aril/pick_and_place-expert-v0"``.

    Returns:
        The id, unchanged.

    Raises:
        ValueError: One line naming the id and the expected format.
    """
    from minari.dataset.minari_dataset import parse_dataset_id  # lazy: Minari loads h5py

    bad = ValueError(
        f"invalid Minari dataset id {dataset_id!r}: expected {ID_FORMAT} (letters, digits, "
        "'-' and '_'; a namespace has at least two characters)"
    )
    # An empty component would also let a leading "/" make the id an absolute path.
    if not isinstance(dataset_id, str) or "" in dataset_id.split("/"):
        raise bad
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: Minari's int(None) for a missing version
        raise bad from None
    return dataset_id


def datasets_root() -> Path:
    """Minari's local dataset root (created if missing, as Minari does)."""
    from minari.storage import get_dataset_path  # lazy: Minari loads h5py

    return Path(get_dataset_path())


def split_state(spec: Task, states: np.ndarray) -> dict[str, np.ndarray] | np.ndarray:
    """The env's own observation of flat state(s): what a Minari episode stores.

    A task whose gymnasium observation is a Dict (:meth:`aril.tasks.Task.observation_parts`;
    every Fetch task's is ``observation``, ``achieved_goal``, ``desired_goal``) observes the
    flat state cut into those parts, in order. Any other task's observation is the flat
    state itself (a Box).

    Args:
        spec: The task.
        states: Flat states, ``(..., state_dim)``.

    Returns:
        The Dict's parts, in that order (copies), or ``states`` unchanged.
    """
    parts = spec.observation_parts()
    if not parts:
        # A Box: the env's own order (the generic family moves the goal last in the flat
        # state; recover_environment() observes in the env's order).
        return spec.env_observation(states)
    if sum(n for _, n in parts) != spec.state_dim:
        raise ValueError(f"task {spec.name!r}: its observation parts do not cover its state")
    out, i = {}, 0
    for name, n in parts:
        out[name] = states[..., i : i + n].copy()
        i += n
    return out


def _box(n: int) -> Box:
    return Box(-np.inf, np.inf, (n,), np.float64)


def observation_space(spec: Task) -> Space:
    """The observation space of a task's datasets.

    Args:
        spec: The task.

    Returns:
        The space of :func:`split_state`'s result, with the Fetch envs' own bounds and dtype
        (float64, unbounded): for a Fetch task, equal to its env's ``observation_space``.
    """
    parts = split_state(spec, np.zeros(spec.state_dim))
    if isinstance(parts, dict):
        return gym.spaces.Dict({k: _box(v.shape[-1]) for k, v in parts.items()})
    return _box(spec.state_dim)


def _expected_observation_space(spec: Task, version: int) -> Space:
    """The observation space a dataset of ``version`` has for ``spec``."""
    return _box(spec.state_dim) if version <= _FLAT_VERSION else observation_space(spec)


def _action_space(spec: Task) -> Box:
    # float64, not the env's float32: the expert's actions are stored exactly.
    return Box(spec.action_low, spec.action_high, (spec.action_dim,), np.float64)


def _flat_states(spec: Task, observations: Any, version: int) -> np.ndarray:
    """The flat states of an episode's observations (the inverse of :func:`split_state`)."""
    parts = split_state(spec, np.zeros(spec.state_dim)) if version > _FLAT_VERSION else None
    if not isinstance(parts, dict):
        obs = np.asarray(observations)
        return spec.flat_from_observation(obs) if version > _FLAT_VERSION else obs
    if not isinstance(observations, dict):
        raise ValueError(f"observations are a {type(observations).__name__}, not a Dict")
    if set(observations) != set(parts):
        raise ValueError(f"observations have parts {sorted(observations)}, not {sorted(parts)}")
    arrays = [np.asarray(observations[k]) for k in parts]  # split_state's order
    shapes = {k: x.shape for k, x in zip(parts, arrays, strict=True)}
    if any(x.ndim != 2 or x.shape[0] != arrays[0].shape[0] for x in arrays):
        raise ValueError(f"observation parts {shapes} are not one row per observation")
    return np.concatenate(arrays, axis=1)


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Point Minari at another dataset root while the block runs.

    Minari reads its root from the environment on every call and has no other way to be
    told; this is process-wide, so exports must not run concurrently in threads.
    """
    old = os.environ.get(ROOT_ENV)
    os.environ[ROOT_ENV] = str(path)
    try:
        yield
    finally:
        if old is None:
            del os.environ[ROOT_ENV]
        else:
            os.environ[ROOT_ENV] = old


def _episode_buffer(spec: Task, traj: Trajectory):
    from minari.data_collector import EpisodeBuffer  # lazy: Minari loads h5py

    T = len(traj)
    last = [False] * (T - 1)
    return EpisodeBuffer(
        observations=split_state(spec, np.concatenate([traj.states, traj.next_states[-1:]])),
        actions=np.array(traj.actions),
        rewards=[0.0] * (T - 1) + [1.0 if traj.success else 0.0],
        terminations=last + [traj.success],
        truncations=last + [not traj.success],
        infos={"is_success": np.array([False] * T + [traj.success])},
    )


def _check_exportable(dataset: DemoDataset) -> None:
    """Refuse trajectories the Minari layout cannot hold exactly."""
    spec = get_task(dataset.task)
    for i, tr in enumerate(dataset.trajectories):
        # Minari stores one observation sequence per episode; a next state that is not the
        # following state would be silently replaced by it on the way back.
        if not np.array_equal(tr.next_states[:-1], tr.states[1:]):
            raise ValueError(
                f"trajectory {i}: next_states[t] is not states[t + 1], which Minari's "
                "single observation sequence cannot hold"
            )
        if np.any(tr.actions < spec.action_low) or np.any(tr.actions > spec.action_high):
            raise ValueError(
                f"trajectory {i}: actions outside the action space "
                f"[{spec.action_low:g}, {spec.action_high:g}]"
            )
        try:
            json.dumps(tr.info)
        except (TypeError, ValueError) as e:  # refused here, before anything is written
            raise ValueError(f"trajectory {i}: info is not JSON-ready ({e})") from None


def _ensure_namespace(dataset_id: str) -> None:
    """Create the id's namespace in the real root if it has none (Minari lists datasets
    by namespace, and the staged one is not moved)."""
    from minari.dataset.minari_dataset import parse_dataset_id  # lazy: Minari loads h5py
    from minari.namespace import create_namespace, list_local_namespaces  # lazy: h5py

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is None or namespace in list_local_namespaces():
        return
    try:
        create_namespace(namespace)
    except ValueError:
        if namespace not in list_local_namespaces():  # not just another export racing us
            raise


def export_minari(
    dataset: DemoDataset,
    dataset_id: str,
    *,
    algorithm_name: str | None = None,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    description: str | None = None,
) -> Path:
    """Write ``dataset`` as a new Minari dataset in the local root.

    The dataset is built in a hidden folder of the root and renamed into place whole, so
    that no reader ever sees part of it, and an id that exists is never touched.

    Args:
        dataset: The demonstrations (all of them, failed ones included: each episode
            records its success).
        dataset_id: The new dataset's id, ``[NAMESPACE/]NAME-vN``.
        algorithm_name: Minari's ``algorithm_name``; default ``"aril-scripted-expert"``.
        author: Minari's ``author``.
        author_email: Minari's ``author_email``.
        code_permalink: Minari's ``code_permalink``.
        description: Minari's ``description``; default a sentence naming the task, the
            number of demonstrations by source and the state layout.

    Returns:
        The dataset's folder (``<root>/<dataset_id>``).

    Raises:
        ValueError: The id is malformed, or a trajectory cannot be stored exactly.
        FileExistsError: A dataset with this id already exists.
    """
    import minari  # lazy: Minari (and h5py) load only to read or write a dataset

    check_dataset_id(dataset_id)
    _check_exportable(dataset)
    spec = get_task(dataset.task)
    root = datasets_root()
    final = root / dataset_id
    if final.exists():
        raise FileExistsError(
            f"Minari dataset {dataset_id!r} already exists at {final}; "
            "choose another name or version"
        )
    if description is None:
        counts = summarize(dataset.trajectories)["by_source"]
        by_source = ", ".join(f"{n} {s}" for s, n in counts.items() if n) or "none"
        description = (
            f"{len(dataset)} aril expert demonstrations of {spec.name} ({by_source}); "
            + (
                f"observations are as the env gives them, {_space_words(spec)}, which "
                f"joined in that order make aril's flat {spec.state_dim}-number state"
                if isinstance(observation_space(spec), gym.spaces.Dict)
                else f"observations are aril's flat {spec.state_dim}-number state"
            )
            + " (metadata['aril']['state_layout'] names each index)."
        )
    header = {
        "format_version": FORMAT_VERSION,
        "task": spec.name,
        "state_dim": spec.state_dim,
        "state_layout": list(spec.state_layout),
        "aril_version": __version__,
        "metadata": dataset.metadata,
    }
    episodes = [
        {
            "aril_source": tr.source,
            "aril_takeover_step": tr.takeover_step,
            "aril_success": tr.success,
            "aril_instance": json.dumps(tr.instance.to_dict()),
            # JSON text, as aril's own files keep it: HDF5 attributes hold no nested dicts.
            _INFO_KEY: json.dumps(tr.info),
        }
        for tr in dataset.trajectories
    ]
    # A task whose env gymnasium does not know (a plug-in that registers none) gets no
    # env_spec rather than no dataset.
    env_spec = gym.registry.get(spec.gym_id)
    staging = Path(tempfile.mkdtemp(prefix=".aril-export-", dir=root))  # hidden: unlisted
    try:
        with _minari_root(staging), warnings.catch_warnings():
            for pattern in _UNSET_FIELD_WARNINGS:
                warnings.filterwarnings("ignore", message=pattern, category=UserWarning)
            staged = minari.create_dataset_from_buffers(
                dataset_id,
                [_episode_buffer(spec, tr) for tr in dataset.trajectories],
                env=env_spec,
                observation_space=observation_space(spec),
                action_space=_action_space(spec),
                algorithm_name=algorithm_name or "aril-scripted-expert",
                author=author,
                author_email=author_email,
                code_permalink=code_permalink,
                description=description,
                data_format="hdf5",
            )
            staged.storage.update_metadata({"aril": header})
            staged.storage.update_episode_metadata(episodes)
        _ensure_namespace(dataset_id)
        final.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(staging / dataset_id, final)  # fails on a non-empty folder: no damage
        except OSError:
            if final.exists():
                raise FileExistsError(
                    f"Minari dataset {dataset_id!r} appeared at {final} while exporting; "
                    "left it alone"
                ) from None
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final


def _as_int(v: Any, what: str) -> int:
    if isinstance(v, bool | np.bool_) or int(v) != v:
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(v)


def _trajectory(spec: Task, episode, meta: dict[str, Any], version: int) -> Trajectory:
    """Rebuild one trajectory from a Minari episode and its episode metadata."""
    keys = _EPISODE_KEYS if version <= _FLAT_VERSION else (*_EPISODE_KEYS, _INFO_KEY)
    missing = [k for k in keys if k not in meta]
    if missing:
        raise ValueError(f"episode metadata lacks {', '.join(missing)}")
    obs = _flat_states(spec, episode.observations, version)
    actions = np.asarray(episode.actions)
    if obs.ndim != 2 or obs.shape[0] != actions.shape[0] + 1:
        raise ValueError(
            f"observations {obs.shape} are not one more row than actions {actions.shape}"
        )
    success = meta["aril_success"]
    if not isinstance(success, bool | np.bool_):
        raise ValueError(f"aril_success must be a boolean, got {success!r}")
    source = str(meta["aril_source"])
    if source not in SOURCES:
        raise ValueError(f"aril_source must be one of {SOURCES}, got {source!r}")
    instance = instance_from_dict(json.loads(str(meta["aril_instance"])))
    if instance.task != spec.name:
        raise ValueError(f"instance is for task {instance.task!r}, not {spec.name!r}")
    info: Any = {}  # version 1 kept no info
    if version > _FLAT_VERSION:
        try:
            info = json.loads(str(meta[_INFO_KEY]))
        except json.JSONDecodeError as e:
            raise ValueError(f"{_INFO_KEY} is not JSON ({e})") from None
        if not isinstance(info, dict):
            raise ValueError(f"{_INFO_KEY} must be a JSON object, got {type(info).__name__}")
    return Trajectory(
        states=obs[:-1],
        actions=actions,
        next_states=obs[1:],
        instance=instance,
        success=bool(success),
        source=source,
        takeover_step=_as_int(meta["aril_takeover_step"], "aril_takeover_step"),
        info=info,
    )


def load_minari(dataset_id: str, task: str | None = None) -> DemoDataset:
    """Read a Minari dataset written by :func:`export_minari` back into a ``DemoDataset``.

    Args:
        dataset_id: The dataset's id, ``[NAMESPACE/]NAME-vN``, in the local root.
        task: If given, the task the dataset must be for.

    Returns:
        The demonstrations, in episode order, with the exported dataset metadata.

    Raises:
        ValueError: The id is malformed.
        DatasetError: One line naming the dataset and the problem: not found, unreadable,
            no aril task in its metadata, another task, spaces or episodes that do not fit
            the task.
    """
    import minari  # lazy: Minari (and h5py) load only to read or write a dataset

    check_dataset_id(dataset_id)

    def fail(problem: str) -> DatasetError:
        return DatasetError(f"Minari dataset {dataset_id!r}: {problem}")

    path = datasets_root() / dataset_id
    if not (path / "data").is_dir():
        raise fail(f"not found at {path}")
    try:
        mds = minari.load_dataset(dataset_id)
        meta = mds.storage.metadata
    except Exception as e:  # Minari reports broken files with asserts, KeyErrors, OSErrors...
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise fail(f"not readable ({first})") from None
    header = meta.get("aril")
    if not isinstance(header, dict) or header.get("task") is None:
        raise fail("its metadata names no aril task (not written by aril export?)")
    version = header.get("format_version")
    if isinstance(version, bool) or version not in range(1, FORMAT_VERSION + 1):
        raise fail(f"unsupported aril format version {version!r}")
    spec = check_stored_task(header, task, "dataset", fail)
    _check_spaces(spec, version, mds.observation_space, mds.action_space, fail)

    try:
        episodes = list(mds.iterate_episodes())
        metas = list(mds.storage.get_episode_metadata(range(mds.total_episodes)))
    except Exception as e:
        raise fail(f"episodes not readable ({type(e).__name__}: {e})") from None
    if len(episodes) != len(metas):
        raise fail(f"{len(episodes)} episodes but {len(metas)} episode metadata entries")
    trajs: list[Trajectory] = []
    for i, (episode, ep_meta) in enumerate(zip(episodes, metas, strict=True)):
        try:
            trajs.append(_trajectory(spec, episode, ep_meta, version))
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"episode {i}: {e}") from None
    metadata = header.get("metadata", {})
    return DemoDataset(spec.name, trajs, dict(metadata) if isinstance(metadata, dict) else {})


def _fits(space: Any, expected: Space) -> bool:
    """Whether ``space`` has ``expected``'s structure and shapes (Boxes, and Dicts of them)."""
    if isinstance(expected, gym.spaces.Dict):
        return (
            isinstance(space, gym.spaces.Dict)
            and set(space.spaces) == set(expected.spaces)
            and all(_fits(space[k], sub) for k, sub in expected.spaces.items())
        )
    return isinstance(space, Box) and space.shape == expected.shape


def _space_words(spec: Task, version: int = FORMAT_VERSION) -> str:
    """The observation space of ``spec``'s datasets of ``version``, in words."""
    space = _expected_observation_space(spec, version)
    if not isinstance(space, gym.spaces.Dict):
        return f"a Box of {spec.state_dim} numbers"
    parts = split_state(spec, np.zeros(spec.state_dim))  # in the flat state's order
    return "a Dict of " + ", ".join(f"{k} ({v.shape[-1]})" for k, v in parts.items())


def _check_spaces(spec: Task, version: int, obs_space, act_space, fail) -> None:
    """Refuse observation or action spaces that are not those of ``spec``'s datasets."""
    if not _fits(obs_space, _expected_observation_space(spec, version)):
        raise fail(
            f"observation space {obs_space} does not fit task {spec.name!r} "
            f"({_space_words(spec, version)})"
        )
    if (
        not isinstance(act_space, Box)
        or act_space.shape != (spec.action_dim,)
        or not (
            np.all(act_space.low == spec.action_low) and np.all(act_space.high == spec.action_high)
        )
    ):
        raise fail(
            f"action space {act_space} does not fit task {spec.name!r} "
            f"(Box({spec.action_low:g}, {spec.action_high:g}, ({spec.action_dim},)))"
        )
