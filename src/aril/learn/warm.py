"""Warm-started retraining: a trained network carried over to a new normalisation.

Active learning retrains every network after each round on a dataset that has grown by a
few demonstrations. Starting each retrain from the previous round's weights, for a fraction
of the cold budget (:attr:`aril.learn.config.TrainConfig.warm_start_fraction`), costs a fraction
of the time.

The new dataset has its own normalisers (mean and std per feature), so a carried-over
network would see differently scaled inputs. Every network here is affine at its input and
output, so the change of normalisation is folded into its first (and, where its output is a
normalised quantity, its last) linear layer: the carried-over network computes the same
function of the raw state as before (up to float32 rounding), and training resumes from
there. With ``x_old = (x - m1) / s1`` and ``x = x_new * s2 + m2``::

    x_old = a * x_new + c,    a = s2 / s1,    c = (m2 - m1) / s1
    W x_old + b = (W * a) x_new + (W c + b)

and an output normalised by ``(m1, s1)`` becomes one normalised by ``(m2, s2)`` with
``y_new = y_old * s1 / s2 + (m1 - m2) / s2``.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from aril.learn.bundle import ModelBundle, Normalizer
from aril.learn.config import TrainConfig
from aril.learn.nets import DenoisingAutoencoder, Dynamics, Policy, PolicyEnsemble


def _input_map(old: Normalizer, new: Normalizer) -> tuple[np.ndarray, np.ndarray]:
    """``(a, c)`` with ``x_old = a * x_new + c``."""
    return new.std / old.std, (new.mean - old.mean) / old.std


def _output_map(old: Normalizer, new: Normalizer) -> tuple[np.ndarray, np.ndarray]:
    """``(r, q)`` with ``y_new = r * y_old + q``."""
    return old.std / new.std, (old.mean - new.mean) / new.std


@torch.no_grad()
def _fold_input(lin: nn.Linear, a: np.ndarray, c: np.ndarray, cols: int | None = None) -> None:
    """Fold ``x_old = a * x_new + c`` into ``lin`` (its first ``cols`` input columns)."""
    w = lin.weight.detach().double()
    k = w.shape[1] if cols is None else cols
    at, ct = torch.from_numpy(a[:k]), torch.from_numpy(c[:k])
    bias = lin.bias.detach().double() + w[:, :k] @ ct
    w[:, :k] = w[:, :k] * at
    lin.weight.copy_(w.float())
    lin.bias.copy_(bias.float())


@torch.no_grad()
def _fold_output(lin: nn.Linear, r: np.ndarray, q: np.ndarray) -> None:
    """Fold ``y_new = r * y_old + q`` into the output layer ``lin``."""
    rt, qt = torch.from_numpy(r), torch.from_numpy(q)
    lin.weight.copy_((lin.weight.detach().double() * rt[:, None]).float())
    lin.bias.copy_((lin.bias.detach().double() * rt + qt).float())


def _linears(body: nn.Sequential) -> list[nn.Linear]:
    return [m for m in body if isinstance(m, nn.Linear)]


def carry_policy(net: Policy, old: Normalizer, new: Normalizer) -> Policy:
    """A copy of a policy (or the MC-dropout baseline) that reads ``new``-normalised states."""
    out = copy.deepcopy(net)
    _fold_input(_linears(out.body)[0], *_input_map(old, new))
    return out


def carry_dae(net: DenoisingAutoencoder, old: Normalizer, new: Normalizer) -> DenoisingAutoencoder:
    """A copy of a DAE that reads and reconstructs ``new``-normalised states."""
    out = copy.deepcopy(net)
    lins = _linears(out.body)
    _fold_input(lins[0], *_input_map(old, new))
    _fold_output(lins[-1], *_output_map(old, new))
    return out


def carry_dynamics(
    net: Dynamics,
    old: Normalizer,
    new: Normalizer,
    old_delta: Normalizer,
    new_delta: Normalizer,
) -> Dynamics:
    """A copy of a dynamics model for new state and delta normalisers.

    Its input is the normalised non-goal state (the first ``old_delta.dim`` features of the
    state normaliser) followed by the raw action, and its output the normalised delta.
    """
    out = copy.deepcopy(net)
    lins = _linears(out.body)
    ng = old_delta.dim
    a, c = _input_map(old, new)
    _fold_input(lins[0], a[:ng], c[:ng], cols=ng)
    _fold_output(lins[-1], *_output_map(old_delta, new_delta))
    return out


@torch.no_grad()
def carry_ensemble(net: PolicyEnsemble, old: Normalizer, new: Normalizer) -> PolicyEnsemble:
    """A copy of the stacked ensemble that reads ``new``-normalised states."""
    out = copy.deepcopy(net)
    a, c = (torch.from_numpy(v) for v in _input_map(old, new))
    w = out.weights[0].detach().double()  # (M, in, out)
    bias = out.biases[0].detach().double() + torch.einsum("i,mio->mo", c, w)[:, None, :]
    out.weights[0].copy_((w * a[None, :, None]).float())
    out.biases[0].copy_(bias.float())
    return out


def warm_config(config: TrainConfig) -> TrainConfig:
    """``config`` with every budget cut to ``warm_start_fraction`` (at least one step)."""
    f = config.warm_start_fraction
    return config.replace(
        **{k: max(1, round(f * getattr(config, k))) for k in _STEP_FIELDS},
    )


_STEP_FIELDS = ("policy_steps", "dae_steps", "dynamics_steps")


def check_init(init: ModelBundle, task: str, config: TrainConfig) -> None:
    """A warm start needs the previous bundle of the same task and network sizes."""
    if not isinstance(init, ModelBundle):
        raise TypeError(f"init must be a ModelBundle, got {type(init).__name__}")
    if init.task != task:
        raise ValueError(f"init is a bundle for task {init.task!r}, not {task!r}")
    fields = ("policy_hidden", "dynamics_hidden", "dae_hidden", "activation", "dae_activation")
    fields += ("ensemble_size",)
    bad = [f for f in fields if getattr(init.config, f) != getattr(config, f)]
    if bad:
        raise ValueError(
            f"cannot warm-start from a bundle with other network sizes ({', '.join(bad)})"
        )


def carry_bundle(init: ModelBundle, s_norm: Normalizer, d_norm: Normalizer) -> dict[str, nn.Module]:
    """``init``'s networks, carried over to the normalisers of the new dataset."""
    old, old_d = init.state_normalizer, init.delta_normalizer
    nets: dict[str, nn.Module] = {
        "policy": carry_policy(init.policy, old, s_norm),
        "dae": carry_dae(init.dae, old, s_norm),
    }
    if init.dynamics is not None:
        nets["dynamics"] = carry_dynamics(init.dynamics, old, s_norm, old_d, d_norm)
    if init.mc_dropout is not None:
        nets["mc_dropout"] = carry_policy(init.mc_dropout, old, s_norm)
    if init.ensemble is not None:
        nets["ensemble"] = carry_ensemble(init.ensemble, old, s_norm)
    return nets


__all__ = [
    "carry_bundle",
    "carry_dae",
    "carry_dynamics",
    "carry_ensemble",
    "carry_policy",
    "check_init",
    "warm_config",
]
