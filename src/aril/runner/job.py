"""A job: an experiment's method on a task for one seed, with its params; its id and params
hash name its record (:mod:`aril.runner.records`) and its place in a grid's dependencies
(:mod:`aril.runner.needs`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

_NAME_RE = re.compile(r"^[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]*$")


def _canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True)
class Job:
    """One unit of work: an experiment's method on a task for one seed."""

    experiment: str
    """Experiment name, e.g. ``"table1"``; also a directory name under ``records/``."""
    task: str
    """Task name, e.g. ``"pick_and_place"``."""
    method: str
    """Method name, e.g. ``"al_dae"`` or ``"gamma0.25"``."""
    seed: int
    """Experiment seed, >= 0."""
    params: dict[str, Any] = field(default_factory=dict)
    """JSON-ready parameters that determine the result (preset name, sizes, ...). They are
    normalised through JSON (tuples become lists) and hashed into :attr:`params_hash`."""
    needs: tuple[str, ...] = ()
    """The :attr:`key` of every job whose record this job reads
    (:func:`aril.runner.needs.needed_records`).
    The runner runs those first and hands their records over, locally and on Ray; they
    are part of :attr:`params_hash`, so a changed source makes a new job."""

    def __post_init__(self) -> None:
        for name in ("experiment", "task", "method"):
            v = getattr(self, name)
            if not isinstance(v, str) or not _NAME_RE.match(v):
                raise ValueError(
                    f"job {name} must be a non-empty name of letters, digits and _.+- "
                    f"(not starting with '.'), got {v!r}"
                )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"job seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.params, Mapping):
            raise ValueError(f"job params must be a dict, got {type(self.params).__name__}")
        try:
            text = _canonical_json(dict(self.params))
        except (TypeError, ValueError) as e:
            raise ValueError(f"job params must be JSON-ready (finite numbers): {e}") from None
        object.__setattr__(self, "params", json.loads(text))
        needs = self.needs
        if isinstance(needs, str) or not all(isinstance(k, str) and "@" in k for k in needs):
            raise ValueError(f"job needs must be job keys 'JOB_ID@PARAMS_HASH', got {needs!r}")
        object.__setattr__(self, "needs", tuple(needs))

    # Frozen, but params is a dict: hash what identifies the job instead of every field.
    def __hash__(self) -> int:
        return hash((self.job_id, self.params_hash))

    @property
    def job_id(self) -> str:
        """Stable id, e.g. ``"table1/pick_and_place/al_dae/seed-003"``."""
        return f"{self.experiment}/{self.task}/{self.method}/seed-{self.seed:03d}"

    @property
    def params_hash(self) -> str:
        """First 10 hex digits of the SHA-256 of the canonical JSON of :attr:`params` (and
        of :attr:`needs`, when the job has any)."""
        what: Any = self.params if not self.needs else {"params": self.params, "needs": self.needs}
        return hashlib.sha256(_canonical_json(what).encode()).hexdigest()[:10]

    @property
    def key(self) -> str:
        """``job_id@params_hash``: what another job's :attr:`needs` names this one by."""
        return f"{self.job_id}@{self.params_hash}"

    def as_dict(self) -> dict[str, Any]:
        """The job's fields as a JSON-ready dict (what a record stores under ``"job"``); a
        job without needs stores none, as every record before them."""
        d = dataclasses.asdict(self)
        if self.needs:
            d["needs"] = list(self.needs)
        else:
            d.pop("needs")
        return d
