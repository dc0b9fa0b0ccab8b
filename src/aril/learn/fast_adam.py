"""Adam's update without the optimiser: the training loops' :class:`AdamStep`.

``torch.optim.Adam(..., fused=True).step()`` spends ~80 us a step in Python before the two
kernels it ends in; at aril's network sizes that is a tenth of a training step. And the
first ``torch.optim`` optimiser a process builds imports ``torch._dynamo`` (its methods are
wrapped in ``torch._disable_dynamo``): 1.5-2 s with byte-compiled modules, several seconds
more without, paid by the first training of every worker process. :class:`AdamStep` builds
no optimiser. It keeps ``Adam``'s state (the two moments, created at a parameter's first
step as ``Adam`` creates them, and the step counts) and calls the kernel that ``Adam``'s
step ends in with the same tensors and arguments, so every update is bit-identical
(``tests/test_adam_step.py``; the pinned weights of ``tests/test_fit.py``). The kernel is a
private torch function: a torch without it, or whose call is refused, falls back to a
``torch.optim.Adam`` for good, carrying the state over.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

BETAS = (0.9, 0.999)
"""``torch.optim.Adam``'s default betas, the ones every aril network trains with."""

EPS = 1e-8
"""``torch.optim.Adam``'s default eps."""


class AdamStep:
    """``zero_grad(set_to_none=True)`` and ``step()`` of ``torch.optim.Adam(params, lr,
    fused=True)`` with its defaults otherwise: per step, the step counts' increment and the
    ``_fused_adam_`` that ``Adam.step`` ends in. As in ``Adam``, a parameter without a
    gradient at a step is left alone, its step count included; one that does not require a
    gradient never trains. ``lr`` may change between steps.

    The step counts are Python integers. While every parameter has taken the same number of
    steps (always, in aril's loops) the kernel reads one float32 count tensor for all of
    them, incremented once, where ``Adam`` keeps one per parameter and increments them all
    (``_foreach_add_``, ~20 us a step); the counts it reads are the same floats."""

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float) -> None:
        self.params = [p for p in params if p.requires_grad]
        self.lr = float(lr)
        self.moments: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        """Per parameter (by position): ``exp_avg`` and ``exp_avg_sq``, as ``Adam`` names them."""
        self.counts = [0] * len(self.params)
        """Steps each parameter has taken."""
        self.shared = torch.zeros((), dtype=torch.float32)
        """The step count every parameter reads while their counts agree."""
        self.fast = hasattr(torch, "_fused_adam_")
        self.opt: torch.optim.Optimizer | None = None
        """The fallback optimiser, once the kernels are refused."""
        self._all: tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]] | None = None
        """Parameters, exp_avgs and exp_avg_sqs, once every parameter has both moments and
        all counts agree (the kernel's arguments of every later step)."""

    def zero_grad(self) -> None:
        """``opt.zero_grad(set_to_none=True)``."""
        for p in self.params:
            p.grad = None

    def _moments(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        if k not in self.moments:
            p = self.params[k]
            self.moments[k] = (
                torch.zeros_like(p, memory_format=torch.preserve_format),
                torch.zeros_like(p, memory_format=torch.preserve_format),
            )
        return self.moments[k]

    def step(self, grads: Sequence[torch.Tensor | None] | None = None) -> None:
        """``opt.step()``, bit for bit.

        Args:
            grads: the gradients, one per parameter in order (``None``: no gradient), as
                they would be in ``p.grad``; by default each ``p.grad``. The training steps
                without autograd pass them here rather than setting ``.grad`` (~1 us a
                parameter)."""
        if grads is None:
            grads = [p.grad for p in self.params]
        elif len(grads) != len(self.params):
            raise ValueError(f"{len(grads)} gradients for {len(self.params)} parameters")
        if not self.fast:
            return self._fallback_step(grads)
        shared = self._all if all(g is not None for g in grads) else None
        if shared is not None:  # the loops' every step after the first
            live: Sequence[int] = range(len(self.params))
            ps, m, v = shared
            live_grads = list(grads)
            self.shared.add_(1)
            steps = [self.shared] * len(ps)
        else:
            live = [k for k, g in enumerate(grads) if g is not None]
            if not live:
                return None
            self._all = None  # until the counts agree again
            ps = [self.params[k] for k in live]
            m = [self._moments(k)[0] for k in live]
            v = [self._moments(k)[1] for k in live]
            live_grads = [grads[k] for k in live]
            steps = [torch.full((), self.counts[k] + 1.0, dtype=torch.float32) for k in live]
        try:
            with torch.no_grad():
                torch._fused_adam_(
                    ps, live_grads, m, v, [], steps, amsgrad=False, lr=self.lr, beta1=BETAS[0],
                    beta2=BETAS[1], weight_decay=0, eps=EPS, maximize=False, grad_scale=None,
                    found_inf=None,
                )  # fmt: skip
        except (TypeError, RuntimeError):  # another torch's kernel signature
            if shared is not None:
                self.shared.sub_(1)
            self.fast = False
            return self._fallback_step(grads)
        for k in live:
            self.counts[k] += 1
        complete = len(self.moments) == len(self.params)
        if self._all is None and complete and len(set(self.counts)) == 1:
            self.shared.fill_(float(self.counts[0]))  # from now on one count for all
            pairs = [self.moments[k] for k in range(len(self.params))]
            self._all = (list(self.params), [a for a, _ in pairs], [b for _, b in pairs])
        return None

    def _fallback_step(self, grads: Sequence[torch.Tensor | None]) -> None:
        """``torch.optim.Adam``'s own step, with this object's state carried over."""
        for p, g in zip(self.params, grads, strict=True):
            p.grad = g
        if self.opt is None:
            fused = hasattr(torch, "_fused_adam_")
            self.opt = torch.optim.Adam(self.params, lr=self.lr, fused=fused or None)
            for k, (m, v) in self.moments.items():
                step = torch.full((), float(self.counts[k]), dtype=torch.float32)
                self.opt.state[self.params[k]] = {"step": step, "exp_avg": m, "exp_avg_sq": v}
        self.opt.param_groups[0]["lr"] = self.lr
        self.opt.step()


__all__ = ["BETAS", "EPS", "AdamStep"]
