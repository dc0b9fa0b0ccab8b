"""The compute floor of training: this machine's float32 GEMM rate at each network's own
layer shapes, and what a training would cost if it did nothing but those GEMMs.

What the floor is. One gradient step of an MLP with batch ``B`` does, for each linear layer
``n -> m``, three matrix products (the layouts are those of ``nn.Linear`` and its autograd):

=============  =====================================  ==============================
GEMM           product                                torch call timed
=============  =====================================  ==============================
forward        ``(B, n) @ (n, m)``, bias added        ``addmm(b, x, W.t(), out=y)``
input grad     ``(B, m) @ (m, n)``                    ``mm(gy, W, out=gx)``
weight grad    ``(m, B) @ (B, n)``                    ``mm(gy.t(), x, out=gW)``
=============  =====================================  ==============================

each ``2 B n m`` FLOPs. The first layer has no input grad (its input needs none, so autograd
never computes it), and a layer that does not train (RND's fixed target) has only its
forward. The ensemble's stacked members are one batched product per layer (``baddbmm`` /
``bmm``, as :class:`~aril.learn.nets.PolicyEnsemble` runs them).

Each product is timed alone, on one thread, with raw ``torch.addmm`` / ``torch.mm`` (or
``baddbmm`` / ``bmm``) into preallocated outputs, in a tight loop long enough to read
(:attr:`GemmTimer.min_repeat_s`), after a warm-up, as the median of repeated loops. So a
GEMM's time includes one torch call's dispatch (a few microseconds: a sizeable share of the
DAE's 25-50 us products), and nothing else.

A network's *training arithmetic floor* is ``steps x`` the sum of its step's GEMM times.
It is **not** a full training: the activations and their gradients, the loss and its
gradient, the bias gradients (column sums), the minibatch gather, the noise draws,
autograd's bookkeeping and Adam's update are all left out, and so is everything of a fit
outside its training loops (normalisers, the train-set score statistics). Its ratio
measured/floor is how far a training is from doing only its arithmetic.

Floors of finished jobs (:func:`record_training_floor`) are approximate: a record states
how many retrains a loop did and how many were warm, but not each retrain's data size, so
each retrain's rows are estimated from the loop's schedule (``n_demos``, ``gamma``, ``mu``)
times the record's mean labelled steps per demonstration (every retrain at the final size if
the schedule does not match the count), and a step's batch is ``min(batch, rows)`` (rows
rounded to a multiple of :data:`ROWS_QUANTUM`). Hold-out fractions are ignored. Warm
retrains (the ``warm_retrains`` between the first and the last) take the warm budget
(:func:`aril.learn.warm.warm_config`). The networks are the policy and the DAE at every retrain,
the dynamics model when the job's gate imagines rollouts (never for a ``pl`` job; always
for a job with no gate in its params, as :func:`aril.gate.fitting.fit` defaults), and the
baselines its final config trains.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from aril.gate.uncertainty import gate_training
from aril.learn.config import TrainConfig
from aril.learn.train import torch_threads
from aril.learn.warm import warm_config
from aril.settings import Gate, dae_gate
from aril.tasks import get_task

KINDS = ("forward", "input_grad", "weight_grad")
"""The three GEMMs of a linear layer's training step."""

NETS = ("policy", "dae", "dynamics", "mc_dropout", "ensemble", "rnd")
"""The networks :func:`aril.gate.fitting.fit` may train."""

_BUDGET = {
    "policy": "policy",
    "mc_dropout": "policy",
    "ensemble": "policy",
    "dae": "dae",
    "dynamics": "dynamics",
    "rnd": "rnd",
}
"""Whose ``TrainConfig`` budget (``<budget>_batch``, ``_steps``) each network trains with."""

ROWS_QUANTUM = 16
"""Estimated data sizes of past retrains are rounded to a multiple of this (the batches
of :func:`record_training_floor`), so that a sweep has fewer distinct shapes to time (a
853-job paper run: about 600, timed in ~8 s)."""


@dataclass(frozen=True)
class Gemm:
    """One matrix product of a training step: ``kind`` of the layer ``n_in -> n_out`` at
    batch ``batch``, for ``members`` stacked networks (1: a plain ``nn.Linear``)."""

    kind: str
    batch: int
    n_in: int
    n_out: int
    members: int = 1

    @property
    def flops(self) -> int:
        """Multiply-adds counted twice: ``2 x members x batch x n_in x n_out``."""
        return 2 * self.members * self.batch * self.n_in * self.n_out


def layer_gemms(
    batch: int, sizes: Sequence[int], members: int = 1, trainable: bool = True
) -> list[Gemm]:
    """The GEMMs of one training step of an MLP with layer widths ``sizes`` (input first):
    per layer the forward, then (if it trains) the weight grad and, from the second layer
    on, the input grad."""
    out = []
    for i, (n, m) in enumerate(itertools.pairwise(sizes)):
        out.append(Gemm("forward", batch, n, m, members))
        if trainable:
            out.append(Gemm("weight_grad", batch, n, m, members))
            if i > 0:
                out.append(Gemm("input_grad", batch, n, m, members))
    return out


def net_sizes(net: str, config: TrainConfig, task: str) -> list[int]:
    """Layer widths of network ``net`` for ``task`` (as :mod:`aril.learn.train` builds it)."""
    spec = get_task(task)
    d, a = spec.state_dim, spec.action_dim
    ng = d - spec.goal_dim
    if net in ("policy", "mc_dropout", "ensemble"):
        return [d, *config.policy_hidden, a]
    if net == "dae":
        return [d, *config.dae_hidden, d]
    if net == "dynamics":
        return [ng + a, *config.dynamics_hidden, ng]
    if net == "rnd":
        return [d, *config.rnd_hidden, config.rnd_out]
    raise ValueError(f"unknown network {net!r}; valid: {', '.join(NETS)}")


def net_budget(net: str, config: TrainConfig, rows: float | None = None) -> tuple[int, int]:
    """``(batch, steps)`` of a training of ``net``: the batch is ``min(batch, rows)``."""
    budget = _BUDGET[net]
    batch, steps = getattr(config, f"{budget}_batch"), getattr(config, f"{budget}_steps")
    if rows is not None:
        batch = min(batch, max(1, math.ceil(rows)))
    return int(batch), int(steps)


def step_gemms(net: str, config: TrainConfig, task: str, batch: int) -> list[Gemm]:
    """The GEMMs of one training step of ``net`` at ``batch``."""
    sizes = net_sizes(net, config, task)
    if net == "ensemble":
        return layer_gemms(batch, sizes, members=config.ensemble_size)
    if net == "rnd":  # the fixed target's forward, then the predictor's step
        return layer_gemms(batch, sizes, trainable=False) + layer_gemms(batch, sizes)
    return layer_gemms(batch, sizes)


class GemmTimer:
    """Seconds per call of each :class:`Gemm`, measured once and cached.

    Args:
        clock: the clock (``time.perf_counter``; ``time.thread_time`` reads CPU time, which
            a loaded machine inflates less).
        repeats: timed loops per GEMM; the result is their median.
        min_repeat_s: a loop repeats the call until it lasts about this long.
        threads: torch threads while timing (1: as training runs).
    """

    def __init__(
        self,
        clock: Callable[[], float] = time.perf_counter,
        repeats: int = 9,
        min_repeat_s: float = 1e-3,
        threads: int | None = 1,
    ) -> None:
        self.clock = clock
        self.repeats = int(repeats)
        self.min_repeat_s = float(min_repeat_s)
        self.threads = threads
        self._cache: dict[Gemm, float] = {}

    def seconds(self, g: Gemm) -> float:
        """Median seconds of one call of ``g`` (timed now if it is not cached)."""
        if g not in self._cache:
            self.measure([g])
        return self._cache[g]

    def total(self, gemms: Sequence[Gemm]) -> float:
        """Seconds of all of ``gemms``, one call each."""
        self.measure(gemms)
        return sum(self._cache[g] for g in gemms)

    def measure(self, gemms: Sequence[Gemm]) -> None:
        """Time every GEMM of ``gemms`` not yet cached, in interleaved rounds (one loop of
        each per round), so that a drift in the machine's speed touches them all alike."""
        todo = list(dict.fromkeys(g for g in gemms if g not in self._cache))
        if not todo:
            return
        clock = self.clock
        with torch_threads(self.threads), torch.no_grad():
            calls = [_gemm_call(g) for g in todo]
            reps = []
            for call in calls:  # warm-up, then how many calls make a readable loop
                call()
                t = clock()
                call()
                one = max(clock() - t, 1e-7)
                reps.append(max(1, min(100_000, math.ceil(self.min_repeat_s / one))))
            times: list[list[float]] = [[] for _ in todo]
            for r in range(self.repeats + 1):  # the first round warms up
                for call, n, out in zip(calls, reps, times, strict=True):
                    t = clock()
                    for _ in range(n):
                        call()
                    if r:
                        out.append((clock() - t) / n)
        for g, ts in zip(todo, times, strict=True):
            self._cache[g] = statistics.median(ts)


def _gemm_call(g: Gemm) -> Callable[[], Any]:
    """A closure running ``g`` once into a preallocated output."""
    gen = torch.Generator().manual_seed(0)  # never the global stream

    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(shape, generator=gen)

    b, n, m, k = g.batch, g.n_in, g.n_out, g.members
    if k == 1:
        x, w, gy = rand(b, n), rand(m, n), rand(b, m)  # nn.Linear's weight is (out, in)
        if g.kind == "forward":
            bias, y = rand(m), torch.empty(b, m)
            return lambda: torch.addmm(bias, x, w.t(), out=y)
        if g.kind == "input_grad":
            gx = torch.empty(b, n)
            return lambda: torch.mm(gy, w, out=gx)
        gw = torch.empty(m, n)
        return lambda: torch.mm(gy.t(), x, out=gw)
    x, w, gy = rand(k, b, n), rand(k, n, m), rand(k, b, m)  # PolicyEnsemble: (M, in, out)
    if g.kind == "forward":
        bias, y = rand(k, 1, m), torch.empty(k, b, m)
        return lambda: torch.baddbmm(bias, x, w, out=y)
    if g.kind == "input_grad":
        gx = torch.empty(k, b, n)
        return lambda: torch.bmm(gy, w.transpose(1, 2), out=gx)
    gw = torch.empty(k, n, m)
    return lambda: torch.bmm(x.transpose(1, 2), gy, out=gw)


# --- one retrain ----------------------------------------------------------------------------


def net_floor(
    net: str, config: TrainConfig, task: str, rows: float | None, timer: GemmTimer
) -> dict[str, Any]:
    """The training arithmetic floor of one training of ``net`` on ``rows`` rows.

    Returns:
        ``batch``, ``steps``, ``sizes`` (layer widths), ``gflop_per_step``, the GEMM rate
        at these shapes ``gemm_gflops``, ``step_floor_us``, ``floor_s`` (steps x step) and
        the step's seconds ``by_kind`` (forward, input grad, weight grad).
    """
    batch, steps = net_budget(net, config, rows)
    gemms = step_gemms(net, config, task, batch)
    step = timer.total(gemms)
    flops = sum(g.flops for g in gemms)
    by_kind = {k: sum(timer.seconds(g) for g in gemms if g.kind == k) for k in KINDS}
    return {
        "batch": batch,
        "steps": steps,
        "sizes": net_sizes(net, config, task),
        "gflop_per_step": flops * 1e-9,
        "gemm_gflops": flops / step * 1e-9,
        "step_floor_us": step * 1e6,
        "floor_s": steps * step,
        "by_kind_us": {k: v * 1e6 for k, v in by_kind.items()},
    }


def retrain_floor(
    config: TrainConfig,
    task: str,
    rows: int,
    measured_s: dict[str, float],
    timer: GemmTimer | None = None,
) -> dict[str, dict[str, Any]]:
    """Floor, measured seconds and their ratio of each network a :func:`~aril.gate.fitting.fit`
    trained: the networks of ``measured_s`` (``bundle.info["seconds"]``, its ``total``
    ignored), on ``rows`` transitions with ``config``."""
    timer = timer or GemmTimer()
    nets = [n for n in measured_s if n in NETS]
    timer.measure(
        [g for n in nets for g in step_gemms(n, config, task, net_budget(n, config, rows)[0])]
    )
    out = {}
    for net in nets:
        s = measured_s[net]
        f = net_floor(net, config, task, rows, timer)
        f.update(measured_s=float(s), ratio=float(s) / f["floor_s"])
        out[net] = f
    return out


# --- the retrains of a finished job ----------------------------------------------------------


def _retrain_count(record: dict[str, Any]) -> int:
    """Retrains of a job: its loop's count, else one if it spent time training; none for a
    twin (:mod:`aril.runner.twins`), whose metrics are its source's."""
    if (record.get("config") or {}).get("twin_of"):
        return 0
    n = (record.get("metrics") or {}).get("retrains")
    if isinstance(n, int) and not isinstance(n, bool):
        return max(0, n)
    train_s = (record.get("timings") or {}).get("train_s")
    return 1 if isinstance(train_s, (int, float)) and train_s > 0 else 0


def retrain_rows(record: dict[str, Any]) -> list[float | None]:
    """Estimated training rows of each retrain of a job (``None``: unknown; see the module
    docstring for the schedule)."""
    n = _retrain_count(record)
    m, p = record.get("metrics") or {}, (record.get("job") or {}).get("params") or {}
    demos, steps = m.get("n_demos"), m.get("labelled_steps")
    if not (isinstance(demos, int) and demos > 0 and isinstance(steps, (int, float))):
        return [None] * n
    per_demo = steps / demos
    total = int(p.get("n_demos", demos))
    counts = [total] * n
    if n > 1 and "gamma" in p and isinstance(p.get("mu"), int) and p["mu"] > 0:
        n_active = round(float(p["gamma"]) * total)
        n_passive = total - n_active
        rounds = math.ceil(n_active / p["mu"])
        sched = [n_passive] if n_passive else []
        sched += [min(n_passive + (i + 1) * p["mu"], total) for i in range(rounds)]
        if len(sched) == n:
            counts = sched
    return [c * per_demo for c in counts]


def _trains_dynamics(record: dict[str, Any]) -> bool:
    job = record.get("job") or {}
    p = job.get("params") or {}
    if isinstance(p.get("gate"), dict):
        return gate_training(Gate.from_dict(p["gate"]))[0]
    if "horizon" in p and "k" in p:
        return gate_training(dae_gate(float(p["k"]), int(p["horizon"])))[0]
    return job.get("method") != "pl"


def record_nets(record: dict[str, Any], config: TrainConfig) -> list[str]:
    """The networks each retrain of a job trained (see the module docstring)."""
    nets = ["policy", "dae"]
    if _trains_dynamics(record):
        nets.append("dynamics")
    nets += [b for b in ("mc_dropout", "ensemble", "rnd") if getattr(config, f"train_{b}")]
    return nets


def record_trainings(record: dict[str, Any]) -> list[tuple[str, TrainConfig, int | None]]:
    """Every network training of a finished job: ``(network, config, rows)`` per network
    per retrain (rows estimated and rounded to :data:`ROWS_QUANTUM`; ``None``: unknown)."""
    n = _retrain_count(record)
    if n == 0:
        return []
    cfg_dict = (record.get("config") or {}).get("train")
    cfg = TrainConfig.from_dict(cfg_dict) if isinstance(cfg_dict, dict) else TrainConfig()
    warm_n = (record.get("metrics") or {}).get("warm_retrains", 0)
    warm_n = min(warm_n, max(0, n - 1)) if isinstance(warm_n, int) else 0
    warm_cfg = warm_config(cfg) if warm_n else cfg
    nets = record_nets(record, cfg)
    out = []
    for i, rows in enumerate(retrain_rows(record)):
        c = warm_cfg if 1 <= i <= warm_n else cfg  # warm: between the first and the last
        r = None if rows is None else max(1, round(rows / ROWS_QUANTUM)) * ROWS_QUANTUM
        out += [(net, c, r) for net in nets]
    return out


def _record_gemms(record: dict[str, Any]) -> list[Gemm]:
    task = record["job"]["task"]
    return [
        g
        for net, cfg, rows in record_trainings(record)
        for g in step_gemms(net, cfg, task, net_budget(net, cfg, rows)[0])
    ]


def record_training_floor(record: dict[str, Any], timer: GemmTimer) -> dict[str, Any]:
    """The training arithmetic floor of every retrain of a finished job (approximate: see
    the module docstring).

    Returns:
        ``training_floor_s``, ``retrains``, ``warm_retrains``, the floor ``by_net``; 0 s
        for a job that did not train.
    """
    trainings = record_trainings(record)
    timer.measure(_record_gemms(record))
    by_net: dict[str, float] = {}
    for net, cfg, rows in trainings:
        f = net_floor(net, cfg, record["job"]["task"], rows, timer)["floor_s"]
        by_net[net] = by_net.get(net, 0.0) + f
    return {
        "training_floor_s": sum(by_net.values()),
        "retrains": _retrain_count(record),
        "warm_retrains": (record.get("metrics") or {}).get("warm_retrains", 0),
        "by_net": by_net,
    }


def records_training_floor(
    records: Sequence[dict[str, Any]], timer: GemmTimer
) -> list[dict[str, Any] | None]:
    """:func:`record_training_floor` of each record, in order (``None`` for a record whose
    training cannot be read: a gate or config it cannot parse, an unknown task); the GEMMs
    of all of them are timed first, in one interleaved pass."""
    gemms: list[Gemm] = []
    readable = []
    for r in records:
        try:
            gemms += _record_gemms(r)
            readable.append(True)
        except (KeyError, TypeError, ValueError):
            readable.append(False)
    timer.measure(gemms)
    return [
        record_training_floor(r, timer) if ok else None
        for r, ok in zip(records, readable, strict=True)
    ]


__all__ = [
    "KINDS",
    "NETS",
    "ROWS_QUANTUM",
    "Gemm",
    "GemmTimer",
    "layer_gemms",
    "net_budget",
    "net_floor",
    "net_sizes",
    "record_nets",
    "record_training_floor",
    "record_trainings",
    "records_training_floor",
    "retrain_floor",
    "retrain_rows",
    "step_gemms",
]
