"""Adam's update without the optimiser's per-step Python: the training loops' :class:`AdamStep`.

``torch.optim.Adam(..., fused=True).step()`` spends ~80 us a step in Python before the two
kernels it ends in; at aril's network sizes that is a tenth of a training step. The loops
call those kernels directly, on the same tensors with the same arguments, so every update is
bit-identical (``tests/test_adam_step.py``; the pinned weights of ``tests/test_fit.py``).
The kernels are private torch functions: a torch without them, or whose call is refused,
falls back to ``opt.step()`` for good, with the step counts restored first.
"""

from __future__ import annotations

import torch

_PLAIN_ADAM = {"amsgrad": False, "weight_decay": 0, "maximize": False, "capturable": False}
_PLAIN_ADAM |= {"differentiable": False, "fused": True, "decoupled_weight_decay": False}


class AdamStep:
    """``zero_grad(set_to_none=True)`` and ``step()`` of a plain one-group fused Adam: the
    ``_foreach_add_`` on the step counts and the ``_fused_adam_`` that ``Adam.step`` ends in.
    The first step, a step where a parameter lacks its gradient, any other optimiser and a
    torch without the kernels use ``opt.step()``."""

    def __init__(self, opt: torch.optim.Optimizer) -> None:
        self.opt, g = opt, opt.param_groups[0]
        self.group, self.params = g, [p for p in g["params"] if p.requires_grad]
        self.fast = len(opt.param_groups) == 1 and hasattr(torch, "_fused_adam_")
        self.fast &= all(g.get(k) == v for k, v in _PLAIN_ADAM.items())
        b1, b2 = g["betas"]
        self.kw = {"beta1": b1, "beta2": b2, "eps": g["eps"], "weight_decay": g["weight_decay"]}
        self.state: list[list[torch.Tensor]] | None = None

    def zero_grad(self) -> None:
        """``opt.zero_grad(set_to_none=True)``."""
        for p in self.group["params"]:
            p.grad = None

    def step(self) -> None:
        """``opt.step()``, bit for bit."""
        grads = [p.grad for p in self.params]
        if not self.fast or self.state is None or any(x is None for x in grads):
            self.opt.step()
            if self.fast and all(x is not None for x in grads):
                st = [self.opt.state[p] for p in self.params]
                self.state = [[s[k] for s in st] for k in ("exp_avg", "exp_avg_sq", "step")]
            return
        m, v, steps = self.state
        with torch.no_grad():
            torch._foreach_add_(steps, 1)
            try:
                torch._fused_adam_(
                    self.params, grads, m, v, [], steps, amsgrad=False, lr=self.group["lr"],
                    maximize=False, grad_scale=None, found_inf=None, **self.kw,
                )  # fmt: skip
            except (TypeError, RuntimeError):  # another torch's kernel signature
                torch._foreach_sub_(steps, 1)
                self.fast = False
                self.opt.step()


__all__ = ["AdamStep"]
