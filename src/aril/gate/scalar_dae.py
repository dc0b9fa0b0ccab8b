"""``dae_scalar``: the DAE gate with the authors' whole-state scalar normalisation, and
nothing else changed.

:attr:`aril.learn.config.TrainConfig.state_norm` ``= "scalar"`` normalises the state of every
network that way, the policy's too, and on 1 cube that breaks the policy (``aril gates``,
quick seed 0: PL 0.05 against 0.85). This estimator isolates the gate: it trains its own
DAE, with the bundle's DAE settings and seed, on the bundle's training states normalised
by one mean and one std over all features, and scores a state by that DAE's denoising
error in the same scalar units. The policy that acts is the bundle's, untouched, so the
``dae_scalar_gate`` method of ``aril gates`` differs from ``dae`` in the gate alone.

The DAE is trained once per bundle (the first time the estimator is made on it, about a
second) and cached with the bundle; importing this module registers the estimator in
:data:`aril.gate.estimators.ESTIMATORS`. It lives apart from :mod:`aril.gate.estimators` because it
trains a network (:mod:`aril.learn.train` imports the estimators, so they cannot import it).
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from aril.gate.estimators import ESTIMATORS
from aril.learn.bundle import Normalizer
from aril.learn.nets import DenoisingAutoencoder
from aril.learn.train import torch_threads, train_dae
from aril.settings import params_key

if TYPE_CHECKING:
    from aril.learn.bundle import ModelBundle

_CACHE: weakref.WeakKeyDictionary[Any, tuple[Normalizer, DenoisingAutoencoder]] = (
    weakref.WeakKeyDictionary()
)
"""The scalar-normalised DAE of each bundle, trained on first use."""


def scalar_dae(bundle: ModelBundle) -> tuple[Normalizer, DenoisingAutoencoder]:
    """The bundle's scalar normaliser and the DAE trained on its scalar-normalised training
    states (with the bundle's config: the same DAE sizes, budget, noise and seed)."""
    hit = _CACHE.get(bundle)
    if hit is None:
        cfg = bundle.config
        norm = Normalizer.fit(bundle.train_states, cfg.state_std_floor, scalar=True)
        with torch_threads(1):
            net, _ = train_dae(norm.normalize(bundle.train_states), cfg)
        net.eval()
        hit = (norm, net)
        _CACHE[bundle] = hit
    return hit


class ScalarDaeScore:
    """``dae_scalar``: the denoising error ``sum_i (x_i - g(x)_i)^2`` of a DAE trained and
    scored on whole-state scalar-normalised states (see the module docstring).

    Args:
        bundle: the trained bundle (its policy acts; its own DAE is not used).
    """

    name = "dae_scalar"

    def __init__(self, bundle: ModelBundle) -> None:
        self.bundle = bundle
        self.params: dict[str, Any] = {}
        self.norm, self.net = scalar_dae(bundle)

    @property
    def key(self) -> str:
        """See :class:`aril.gate.estimators.Estimator`."""
        return params_key(self.name, self.params)

    def score(self, states: np.ndarray) -> np.ndarray:
        """Scores ``(B,)`` float64 of raw flat states ``(B, state_dim)``."""
        s = self.bundle.check_states(states)
        x = torch.as_tensor(self.norm.normalize(s), dtype=torch.float32)
        with torch.no_grad():
            r = self.net(x) - x
        return (r * r).sum(dim=1).double().numpy()


ESTIMATORS.setdefault("dae_scalar", ScalarDaeScore)

__all__ = ["ScalarDaeScore", "scalar_dae"]
