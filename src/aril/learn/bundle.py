"""The saved model: normalisers, the :class:`ModelBundle` and its directory format.

A bundle holds everything a learner deploys: policy, dynamics model, DAE, optional
baselines, the normalisers, the training config, the training data and the train-set score
statistics. :func:`aril.learn.train.fit` makes one; :meth:`ModelBundle.save` and
:meth:`ModelBundle.load` write and read its directory (:data:`MANIFEST` plus one weight file
per network, :data:`NET_FILES`, and :data:`TRAIN_DATA`). Its networks run through the numpy
inference path (:attr:`ModelBundle.fast`, :class:`aril.learn.inference.FastNets`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from aril.data.demos import umask_mode
from aril.envs import check_stored_task
from aril.learn.actions import to_unit
from aril.learn.config import TrainConfig
from aril.learn.inference import FastNets
from aril.learn.nets import (
    DenoisingAutoencoder,
    Dynamics,
    Policy,
    PolicyEnsemble,
    RandomDistillation,
)
from aril.tasks import Task, get_task
from aril.version import __version__

BUNDLE_FORMAT = "aril-model-bundle"
BUNDLE_VERSION = 1
MANIFEST = "manifest.json"
TRAIN_DATA = "train_data.npz"
NET_FILES = {
    "policy": "policy.pt",
    "dynamics": "dynamics.pt",
    "dae": "dae.pt",
    "mc_dropout": "mc_dropout.pt",
    "ensemble": "ensemble.pt",
    "rnd": "rnd.pt",
}
"""The weight file of each network in a bundle directory (baselines only when trained)."""

BASELINES = ("mc_dropout", "ensemble", "rnd")
"""Optional baseline networks (uncertainty scorers only; the main policy always acts)."""


class BundleError(ValueError):
    """A model bundle is missing, corrupt, or for another task. The message names the path."""


# --- normalisation ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-feature affine normalisation ``z = (x - mean) / std``, fit on training data."""

    mean: np.ndarray
    """Per-feature mean, ``(D,)`` float64."""
    std: np.ndarray
    """Per-feature std after the floor, ``(D,)`` float64, every entry >= the floor."""

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=np.float64)
        std = np.array(self.std, dtype=np.float64)
        if mean.ndim != 1 or std.shape != mean.shape:
            raise ValueError(f"mean and std must be 1-D of one size, got {mean.shape}, {std.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("normaliser mean/std must be finite with std > 0")
        for a in (mean, std):
            a.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @classmethod
    def fit(cls, x: np.ndarray, std_floor: float, scalar: bool = False) -> Normalizer:
        """Mean and std of each column of ``x`` ``(N, D)``, std floored at ``std_floor``.

        The floor is what keeps a feature that is constant in the data (std 0) finite, and a
        nearly constant one from turning noise into huge normalised values.

        With ``scalar``, one mean and one std of all entries of ``x``, the same for every
        feature (the authors' whole-state normalisation, :attr:`TrainConfig.state_norm`).
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] < 1:
            raise ValueError(f"need a non-empty (N, D) array to fit a normaliser, got {x.shape}")
        if std_floor <= 0:
            raise ValueError(f"std_floor must be positive, got {std_floor}")
        if scalar:
            d = x.shape[1]
            return cls(np.full(d, x.mean()), np.full(d, max(float(x.std()), std_floor)))
        return cls(x.mean(axis=0), np.maximum(x.std(axis=0), std_floor))

    @property
    def dim(self) -> int:
        """Number of features."""
        return int(self.mean.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) / std`` in float64."""
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalize`."""
        return np.asarray(z, dtype=np.float64) * self.std + self.mean

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready; Python's float repr makes the round trip exact."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalizer:
        """Inverse of :meth:`to_dict`."""
        return cls(np.asarray(d["mean"]), np.asarray(d["std"]))


# --- the bundle ------------------------------------------------------------------------------


class ModelBundle:
    """Everything a learner deploys: networks, normalisers, config and train-set statistics.

    Treat a bundle as immutable once built (:func:`aril.learn.train.fit`, :meth:`load`): its numpy
    inference form (:attr:`fast`) is built once from the weights. Every retrain makes a new
    bundle.
    """

    def __init__(
        self,
        task: str,
        config: TrainConfig,
        state_normalizer: Normalizer,
        delta_normalizer: Normalizer,
        policy: Policy,
        dynamics: Dynamics | None,
        dae: DenoisingAutoencoder,
        train_states: np.ndarray,
        train_actions: np.ndarray,
        mc_dropout: Policy | None = None,
        ensemble: PolicyEnsemble | None = None,
        score_stats: dict[str, dict[str, float]] | None = None,
        info: dict[str, Any] | None = None,
        *,
        rnd: RandomDistillation | None = None,
    ) -> None:
        self.spec: Task = get_task(task)
        self.task = task
        self.config = config
        self.state_normalizer = state_normalizer
        """Per-feature normaliser of the flat state (all ``state_dim`` features)."""
        self.delta_normalizer = delta_normalizer
        """Normaliser of the one-step difference of the non-goal features (dynamics target)."""
        self.policy = policy
        """The policy that acts (and that imagined rollouts use)."""
        self.dynamics = dynamics
        """The dynamics model, or ``None`` if it was not trained (``fit(with_dynamics=False)``:
        nothing but an imagined rollout uses it)."""
        self.dae = dae
        self.mc_dropout = mc_dropout
        """MC-dropout baseline policy (scoring only), or ``None``."""
        self.ensemble = ensemble
        """Bootstrap ensemble baseline (scoring only), or ``None``."""
        self.rnd = rnd
        """Random-network-distillation baseline (scoring only), or ``None``."""
        self.train_states = np.asarray(train_states, dtype=np.float64)
        """The states the networks were trained on ``(N, D)`` (train-set score statistics)."""
        self.train_actions = np.asarray(train_actions, dtype=np.float64)
        """Their expert actions ``(N, action_dim)``, in the env's units (to add a baseline
        later)."""
        self.score_stats: dict[str, dict[str, float]] = dict(score_stats or {})
        """Train-set score statistics per estimator key (see :mod:`aril.gate.uncertainty`)."""
        self.info: dict[str, Any] = dict(info or {})
        """Training record: losses, times, dataset size."""
        self._fast: FastNets | None = None

    @property
    def state_dim(self) -> int:
        """Flat state size of the task."""
        return self.spec.state_dim

    @property
    def state_layout(self) -> tuple[str, ...]:
        """One name per flat-state feature."""
        return self.spec.state_layout

    @property
    def fast(self) -> FastNets:
        """The numpy inference form, built on first use."""
        if self._fast is None:
            self._fast = FastNets(self)
        return self._fast

    def check_states(self, states: np.ndarray) -> np.ndarray:
        """``states`` as a ``(B, state_dim)`` array; raises ``ValueError`` on another shape."""
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(
                f"states must have shape (B, {self.state_dim}) for task "
                f"{self.task!r}, got {s.shape}"
            )
        return s

    def act(self, states: np.ndarray) -> np.ndarray:
        """The policy's actions ``(B, action_dim)`` (float64, within the task's action
        bounds) for raw states ``(B, D)``."""
        return self.fast.act(self.check_states(states))

    def predict_next(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The dynamics model's next raw states ``(B, D)``; the goal is copied unchanged."""
        s = self.check_states(states)
        a = np.asarray(to_unit(self.spec, actions), dtype=np.float32).reshape(
            s.shape[0], self.spec.action_dim
        )
        f = self.fast
        xn = f.normalize(s)
        f.step(xn, a)
        nxt = xn.astype(np.float64) * self.state_normalizer.std + self.state_normalizer.mean
        nxt[:, self.spec.goal_slice] = s[:, self.spec.goal_slice]
        return nxt

    # --- persistence ------------------------------------------------------------------------

    def nets(self) -> dict[str, nn.Module]:
        """The trained networks by name (baselines only if present)."""
        out: dict[str, nn.Module] = {"policy": self.policy, "dae": self.dae}
        if self.dynamics is not None:
            out["dynamics"] = self.dynamics
        if self.mc_dropout is not None:
            out["mc_dropout"] = self.mc_dropout
        if self.ensemble is not None:
            out["ensemble"] = self.ensemble
        if self.rnd is not None:
            out["rnd"] = self.rnd
        return out

    def manifest(self) -> dict[str, Any]:
        """The JSON manifest written by :meth:`save`."""
        return {
            "format": BUNDLE_FORMAT,
            "format_version": BUNDLE_VERSION,
            "aril_version": __version__,
            "task": self.task,
            "family": self.spec.family,
            "state_dim": self.state_dim,
            "state_layout": list(self.state_layout),
            "config": self.config.to_dict(),
            "normalizers": {
                "state": self.state_normalizer.to_dict(),
                "delta": self.delta_normalizer.to_dict(),
            },
            "nets": {
                name: {
                    "file": NET_FILES[name],
                    "shapes": {k: list(v.shape) for k, v in net.state_dict().items()},
                }
                for name, net in self.nets().items()
            },
            "train_data": {"file": TRAIN_DATA, "rows": int(self.train_states.shape[0])},
            "score_stats": self.score_stats,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the bundle to directory ``path`` atomically.

        Everything goes to a temporary sibling directory first, which is then renamed into
        place; an existing bundle at ``path`` is replaced only after the new one is complete.
        A reader sees the old bundle or the new one, never a half-written one.

        Raises:
            FileExistsError: ``path`` exists and is not a model bundle (nothing is touched).
        """
        path = Path(path)
        if path.exists() and not (
            path.is_dir() and ((path / MANIFEST).is_file() or not any(path.iterdir()))
        ):
            raise FileExistsError(f"{path}: exists and is not a model bundle; not overwriting")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
        try:
            tmp.chmod(umask_mode(0o777))
            for name, net in self.nets().items():
                torch.save(net.state_dict(), tmp / NET_FILES[name])
            np.savez(tmp / TRAIN_DATA, states=self.train_states, actions=self.train_actions)
            (tmp / MANIFEST).write_text(json.dumps(self.manifest(), indent=1))
            for f in tmp.iterdir():
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
            if path.exists():
                old = Path(
                    tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent)
                )
                os.replace(path, old / "bundle")
                os.replace(tmp, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, task: str | None = None) -> ModelBundle:
        """Load a bundle directory, checking it against its task.

        Args:
            path: the directory written by :meth:`save`.
            task: if given, the task the bundle must be for.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            BundleError: one line naming the path and the problem (wrong task, missing file,
                corrupt manifest, weights whose shapes do not fit the config).
        """
        path = Path(path)

        def fail(problem: str) -> BundleError:
            return BundleError(f"{path}: {problem}")

        if not path.exists():
            raise FileNotFoundError(f"{path}: no such model bundle directory")
        if not path.is_dir():
            raise fail("not a directory (a model bundle is a directory)")
        mpath = path / MANIFEST
        if not mpath.is_file():
            raise fail(f"not a model bundle (missing {MANIFEST})")
        try:
            man = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise fail(f"corrupt {MANIFEST} ({e})") from None
        if not isinstance(man, dict) or man.get("format") != BUNDLE_FORMAT:
            raise fail(f"{MANIFEST} is not an aril model bundle manifest")
        if man.get("format_version") != BUNDLE_VERSION:
            raise fail(f"unsupported bundle format version {man.get('format_version')!r}")
        spec = check_stored_task(man, task, "model bundle", fail)
        btask = spec.name
        try:
            config = TrainConfig.from_dict(man["config"])
            s_norm = Normalizer.from_dict(man["normalizers"]["state"])
            d_norm = Normalizer.from_dict(man["normalizers"]["delta"])
        except (KeyError, TypeError, ValueError) as e:
            raise fail(f"invalid manifest ({type(e).__name__}: {e})") from None
        if s_norm.dim != spec.state_dim or d_norm.dim != spec.state_dim - spec.goal_dim:
            raise fail("normaliser sizes do not match the task's state")
        listed = man.get("nets", {})
        missing = [n for n in ("policy", "dae") if n not in listed]
        if missing:
            raise fail(f"manifest lists no {', '.join(missing)} network")
        built = _build_nets(spec, config, listed)
        for name, net in built.items():
            f = path / NET_FILES[name]
            if not f.is_file():
                raise fail(f"missing weight file {NET_FILES[name]}")
            try:
                sd = torch.load(f, map_location="cpu", weights_only=True)
            except Exception as e:  # torch raises many types for a bad file
                raise fail(f"cannot read {NET_FILES[name]} ({type(e).__name__})") from None
            _check_state_dict(fail, NET_FILES[name], net, sd)
            net.load_state_dict(sd)
            net.eval()
        tpath = path / TRAIN_DATA
        if not tpath.is_file():
            raise fail(f"missing {TRAIN_DATA}")
        try:
            with np.load(tpath, allow_pickle=False) as z:
                tstates, tactions = z["states"], z["actions"]
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise fail(f"cannot read {TRAIN_DATA} ({e})") from None
        if (
            tstates.ndim != 2
            or tstates.shape[1] != spec.state_dim
            or tactions.shape != (tstates.shape[0], spec.action_dim)
        ):
            raise fail(
                f"{TRAIN_DATA} has shapes {tstates.shape}, {tactions.shape}; expected "
                f"(N, {spec.state_dim}) and (N, {spec.action_dim})"
            )
        return cls(
            btask,
            config,
            s_norm,
            d_norm,
            built["policy"],
            built.get("dynamics"),
            built["dae"],
            tstates,
            tactions,
            built.get("mc_dropout"),
            built.get("ensemble"),
            man.get("score_stats", {}),
            man.get("info", {}),
            rnd=built.get("rnd"),
        )


def _build_nets(spec: Task, config: TrainConfig, names: Collection[str]) -> dict[str, nn.Module]:
    """Untrained networks of the shapes ``config`` gives: policy and DAE always, the other
    networks of :data:`NET_FILES` when ``names`` lists them (to load weights into)."""
    d, a, g = spec.state_dim, spec.action_dim, spec.goal_dim
    nets: dict[str, nn.Module] = {
        "policy": Policy(d, config.policy_hidden, a, config.activation),
        "dae": DenoisingAutoencoder(d, config.dae_hidden, config.dae_activation),
    }
    if "dynamics" in names:
        nets["dynamics"] = Dynamics(d - g, config.dynamics_hidden, a, config.activation)
    if "mc_dropout" in names:
        nets["mc_dropout"] = Policy(
            d, config.policy_hidden, a, config.activation, config.mc_dropout_p
        )
    if "ensemble" in names:
        nets["ensemble"] = PolicyEnsemble(
            config.ensemble_size, d, config.policy_hidden, a, config.activation
        )
    if "rnd" in names:
        nets["rnd"] = RandomDistillation(d, config.rnd_hidden, config.rnd_out, config.activation)
    return nets


def _check_state_dict(
    fail: Callable[[str], BundleError], fname: str, net: nn.Module, sd: Any
) -> None:
    """Raise ``fail(problem)`` unless ``sd`` (read from ``fname``) is a state dict with
    exactly ``net``'s keys and shapes, so that a mismatch names the file and the tensor
    instead of surfacing as a torch error."""
    if not isinstance(sd, dict):
        raise fail(f"{fname} is not a state_dict")
    want = net.state_dict()
    if set(sd) != set(want):
        extra, lack = sorted(set(sd) - set(want)), sorted(set(want) - set(sd))
        raise fail(
            f"{fname} does not match the config's network (unexpected {extra}, missing {lack})"
        )
    for k, v in want.items():
        got = tuple(getattr(sd[k], "shape", ()))
        if got != tuple(v.shape):
            raise fail(
                f"{fname}: {k} has shape {list(got)}, the config's network needs {list(v.shape)}"
            )


__all__ = [
    "BASELINES",
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "MANIFEST",
    "NET_FILES",
    "TRAIN_DATA",
    "BundleError",
    "ModelBundle",
    "Normalizer",
]
