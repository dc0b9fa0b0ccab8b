"""Run a grid of jobs locally or on Ray, with one resumable JSON record per finished job.

The runner is generic: a job is (experiment, task, method, seed, params) and the work is any
top-level, importable function ``fn(job) -> {"metrics": {...}, "config": {...}, "timings":
{...}}``. It knows nothing about networks or environments.

Records live at ``OUT/records/<experiment>/<task>/<method>/seed-<seed>-<params hash>.json``.
Each is written once, atomically (temporary file, fsync, rename), by the driver process, so
a reader, a crash or a ``SIGKILL`` can never leave half a record behind. A job counts as done
when its record parses and names the same job id and params hash; re-running the same grid
therefore skips finished jobs and runs the rest. Changing a job's params (e.g. a preset's
sizes) changes its hash, so old records are never taken for new ones.

Backends:

- ``local`` (default): a pool of ``workers`` spawned processes, each single-threaded
  (``OMP_NUM_THREADS=1`` and friends in its environment, ``torch.set_num_threads(1)`` before
  each job when torch is loaded), so that K workers on K cores do not oversubscribe them.
  With ``workers=1`` the jobs run in the calling process instead, one after another: no
  start-up cost, and debuggers and profilers see the job's code directly.
- ``ray``: the same jobs as Ray tasks (``num_cpus=1`` each) on an existing cluster
  (``address``) or on a local one of ``workers`` CPUs. Workers only compute; the driver
  writes the records, since a cluster's nodes need not share a filesystem.

Only one run may use an output directory at a time (an advisory lock enforces it); the lock
dies with its process, so a killed run never blocks the next one.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import signal
import socket
import sys
import threading
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from aril import kernels
from aril.data.demos import atomic_write_bytes
from aril.provenance import code_provenance
from aril.runner.job import Job
from aril.runner.needs import _INPUTS, dependency_order, needed_records
from aril.runner.records import (
    _clean_stray_temps,
    _dir_lock,
    _jsonable,
    load_records,
    record_path,
    valid_record_for,
)
from aril.version import __version__

RECORD_SCHEMA = 1
"""Version of the record layout written by :func:`run_jobs`."""

BACKENDS = ("local", "ray")
"""Valid values of ``run_jobs(backend=...)``."""

THREAD_ENV_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)
"""Thread-count variables set to 1 in every worker: native libraries read them at load time."""

JobFn = Callable[["Job"], Mapping[str, Any]]
"""What a job function looks like: it takes the job and returns metrics, config, timings."""


# --- jobs -------------------------------------------------------------------------------------


class JobsFailedError(RuntimeError):
    """Some jobs raised; the records of all the others were written."""

    def __init__(
        self, failures: list[tuple[str, str]], records: list[dict[str, Any]], total: int
    ) -> None:
        self.failures = failures
        """(job id, one-line error) per failed job."""
        self.records = records
        """Records of the jobs that did finish (including earlier runs'), in job order."""
        shown = "; ".join(f"{jid}: {msg}" for jid, msg in failures[:5])
        more = f"; and {len(failures) - 5} more" if len(failures) > 5 else ""
        super().__init__(
            f"{len(failures)} of {total} jobs failed (the others' records are written): "
            f"{shown}{more}"
        )


# --- executing one job (in a worker, a Ray task, or in-process) -------------------------------


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _limit_torch_threads() -> int | None:
    """Make an already-imported torch single-threaded; return its previous thread count."""
    torch = sys.modules.get("torch")
    if torch is None:
        return None
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    return previous


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _execute(
    job: Job, fn: JobFn, backend: str, inputs: dict[str, dict[str, Any]] | None = None
) -> tuple[str, str]:
    """Run ``fn(job)`` and build its record; ``inputs`` are its needs' records.

    Returns:
        ``("ok", record JSON text)`` or ``("error", one-line message + "\\n" + traceback)``.
        Exceptions never escape (except ``KeyboardInterrupt``/``SystemExit``), so a failing
        job cannot take its worker down with it.
    """
    _limit_torch_threads()
    started = _now()
    t0 = time.perf_counter()
    _INPUTS.clear()
    _INPUTS.update(inputs or {})
    try:
        result = fn(job)
        wall = time.perf_counter() - t0
        if not isinstance(result, Mapping) or not isinstance(result.get("metrics"), Mapping):
            raise TypeError(
                f"job function must return a dict with a 'metrics' dict, got {type(result)}"
            )
        for key in ("config", "timings"):
            if not isinstance(result.get(key, {}), Mapping):
                raise TypeError(f"job function's {key!r} must be a dict")
        nonfinite: list[str] = []
        record = {
            "schema": RECORD_SCHEMA,
            "job_id": job.job_id,
            "params_hash": job.params_hash,
            "job": job.as_dict(),
            "aril_version": __version__,
            # The git commit this ran from, and whether the tree had uncommitted changes.
            "code": code_provenance(),
            "metrics": _jsonable(result["metrics"], "metrics", nonfinite),
            "config": _jsonable(result.get("config", {}), "config", nonfinite),
            "timings": {
                **_jsonable(result.get("timings", {}), "timings", nonfinite),
                "runner_wall_s": wall,
            },
            "host": socket.gethostname(),
            # Float-kernel results differ by CPU unless the deterministic mode was on.
            "machine": kernels.machine_info(),
            "pid": os.getpid(),
            "backend": backend,
            "started_at": started,
            "finished_at": _now(),
        }
        if nonfinite:
            record["nonfinite"] = nonfinite
        return "ok", json.dumps(record, indent=1, allow_nan=False)
    except Exception as e:
        return "error", f"{_one_line(e)}\n{traceback.format_exc()}"
    finally:
        _INPUTS.clear()


def _exit_with_parent(parent: int, period: float = 1.0) -> None:
    """End this worker as soon as its driver (pid ``parent``) is gone, even inside a job: a
    driver killed outright cannot stop its workers, which would otherwise finish long jobs
    for nobody. The unfinished job has no record, so a resumed run redoes it."""
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, name="aril-parent-watch", daemon=True).start()


def _worker_main(conn: mp_connection.Connection, parent: int) -> None:
    """Loop of a local pool worker: receive (index, job, fn), send back (index, result)."""
    # Ctrl-C reaches the whole process group; only the driver acts on it (it then
    # terminates the workers), so a job is never half-interrupted inside a worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(parent)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the driver is gone
            return
        if msg is None:
            return
        index, blob = msg
        try:
            # Unpickled here rather than by recv(), so that a job function this process
            # cannot import is reported as that job's error instead of killing the worker.
            job, fn, backend, inputs = pickle.loads(blob)
        except Exception as e:
            result = (
                "error",
                f"cannot load the job in the worker: {_one_line(e)}\n{traceback.format_exc()}",
            )
        else:
            result = _execute(job, fn, backend, inputs)
        conn.send((index, result))


@contextlib.contextmanager
def _single_thread_env() -> Iterator[None]:
    """Set the thread variables to 1 while worker processes are started (they inherit the
    environment at spawn time), then restore the driver's own."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV_VARS}
    os.environ.update(dict.fromkeys(THREAD_ENV_VARS, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# --- the run ---------------------------------------------------------------------------------


class _Run:
    """Book-keeping of one :func:`run_jobs` call, shared by the backends."""

    def __init__(
        self,
        jobs: list[Job],
        out_dir: Path,
        progress: bool,
        done: dict[int, dict[str, Any]],
        error_log: Path,
    ) -> None:
        self.jobs = jobs
        self.out_dir = out_dir
        self.records: dict[int, dict[str, Any]] = {}
        self.earlier = done
        """Records of jobs finished by earlier runs."""
        index = {j.key: i for i, j in enumerate(jobs)}
        self.needs = [[index[k] for k in j.needs] for j in jobs]
        """Per job, the indices of the jobs it needs."""
        self.failures: list[tuple[int, str]] = []
        self.new = 0
        self.error_log = error_log
        self.bar = tqdm(
            total=len(jobs),
            initial=len(done),
            desc="jobs",
            unit="job",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
            smoothing=0.1,
        )

    def record(self, i: int) -> dict[str, Any] | None:
        return self.records.get(i, self.earlier.get(i))

    def ready(self, i: int) -> bool:
        """Whether every job that job ``i`` needs has its record."""
        return all(self.record(d) is not None for d in self.needs[i])

    def failed_need(self, i: int) -> str | None:
        """The id of a job that job ``i`` needs and that failed, if any."""
        bad = {f for f, _ in self.failures}
        return next((self.jobs[d].job_id for d in self.needs[i] if d in bad), None)

    def inputs(self, i: int) -> dict[str, dict[str, Any]]:
        """The records job ``i`` needs, by key."""
        return {self.jobs[d].key: self.record(d) for d in self.needs[i]}  # type: ignore[misc]

    def take(self, pending: deque[int]) -> int | None:
        """Remove and return the first pending job whose needs are done; fail, on the way,
        the ones whose needs failed. ``None``: none is ready yet."""
        for i in list(pending):
            bad = self.failed_need(i)
            if bad is not None:
                pending.remove(i)
                self.finish(i, "error", f"RuntimeError: it needs {bad}, which failed\n")
            elif self.ready(i):
                pending.remove(i)
                return i
        return None

    def fail_stuck(self, pending: deque[int]) -> None:
        """Fail the jobs still pending when nothing runs (their needs never finished)."""
        while pending:
            i = pending.popleft()
            bad = self.failed_need(i) or "a job that never finished"
            self.finish(i, "error", f"RuntimeError: it needs {bad}, which failed\n")

    def finish(self, index: int, status: str, payload: str) -> None:
        job = self.jobs[index]
        if status == "ok":
            atomic_write_bytes(record_path(self.out_dir, job), payload.encode())
            self.records[index] = json.loads(payload)
            self.new += 1
        else:
            line, _, tb = payload.partition("\n")
            self.failures.append((index, line))
            self.bar.write(f"job {job.job_id} failed: {line}", file=sys.stderr)
            with open(self.error_log, "a") as f:
                f.write(f"[{_now()}] {job.job_id} (params {job.params_hash}): {line}\n{tb}\n")
            self.bar.set_postfix(failed=len(self.failures), refresh=False)
        self.bar.update(1)


def run_jobs(
    jobs: Sequence[Job],
    fn: JobFn,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run every job that has no valid record yet, and write one record per finished job.

    Args:
        jobs: The grid. A job id may repeat with different params (e.g. one method at two
            sizes); an identical job twice is an error.
        fn: Top-level importable function ``fn(job) -> {"metrics": {...}, "config": {...},
            "timings": {...}}`` (config and timings optional). Values must be JSON-ready;
            numpy values are converted and non-finite floats stored as ``null`` (listed in
            the record's ``"nonfinite"``). It should not draw its own progress bars.
        out_dir: Directory of the run; records go under ``out_dir/records``, full
            tracebacks of failed jobs are appended to ``out_dir/errors.log``.
        workers: Parallel jobs; default: the number of cores. With ``backend="local"`` and
            ``workers=1`` the jobs run in this process.
        backend: ``"local"`` (process pool) or ``"ray"``.
        address: Ray cluster address (``backend="ray"`` only); default: start a local one.
        progress: Show a progress bar on stderr (finished records count as done upfront).

    Returns:
        The records of all ``jobs``, in order (read back for jobs done earlier).

    Raises:
        JobsFailedError: Some jobs raised; all the others finished and were written.
        KeyboardInterrupt: On Ctrl-C, after stopping the workers; re-running resumes.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("address is only used with backend='ray'")
    workers = default_workers() if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    jobs = list(jobs)
    seen: set[tuple[str, str]] = set()
    for job in jobs:
        if not isinstance(job, Job):
            raise ValueError(f"jobs must be Job instances, got {type(job).__name__}")
        key = (job.job_id, job.params_hash)
        if key in seen:
            raise ValueError(f"job {job.job_id} appears twice with the same params")
        seen.add(key)
    order = dependency_order(jobs)
    _check_importable(fn)
    out = Path(out_dir)

    with _dir_lock(out):
        _clean_stray_temps(out)
        done: dict[int, dict[str, Any]] = {}
        todo: list[int] = []
        for i in order:
            job = jobs[i]
            path = record_path(out, job)
            rec = valid_record_for(path, job)
            if rec is not None:
                done[i] = rec
                continue
            if path.exists():
                warnings.warn(
                    f"re-running {job.job_id}: its record {path} is corrupt",
                    RuntimeWarning,
                    stacklevel=2,
                )
                path.unlink()
            todo.append(i)

        run = _Run(jobs, out, progress, done, out / "errors.log")
        try:
            if todo:
                if backend == "ray":
                    _run_ray(run, todo, fn, workers, address)
                elif workers == 1:
                    _run_in_process(run, todo, fn)
                else:
                    _run_pool(run, todo, fn, workers)
        except KeyboardInterrupt:
            run.bar.close()
            print(
                f"\ninterrupted: {len(done) + run.new} of {len(jobs)} jobs have records "
                f"({run.new} finished in this run) under {out}; re-running the same command "
                "resumes from there.",
                file=sys.stderr,
            )
            raise
        run.bar.close()

    done.update(run.records)
    records = [done[i] for i in sorted(done)]
    if run.failures:
        failures = [(jobs[i].job_id, msg) for i, msg in sorted(run.failures)]
        raise JobsFailedError(failures, records, len(jobs))
    return records


def _check_importable(fn: Callable) -> None:
    """Fail early, in the driver, if ``fn`` cannot be sent to a worker by reference."""
    name = getattr(fn, "__qualname__", "")
    if not callable(fn) or "<locals>" in name or "<lambda>" in name:
        raise ValueError(f"the job function must be a top-level importable function, got {fn!r}")


def _run_in_process(run: _Run, todo: list[int], fn: JobFn) -> None:
    previous = _limit_torch_threads()
    pending = deque(todo)  # in dependency order: the next one is always ready or blocked
    try:
        while pending:
            i = run.take(pending)
            if i is None:
                break
            run.finish(i, *_execute(run.jobs[i], fn, "local", run.inputs(i)))
        run.fail_stuck(pending)
    finally:
        if previous is not None:
            sys.modules["torch"].set_num_threads(previous)


@dataclass
class _Worker:
    process: Any
    conn: mp_connection.Connection
    index: int | None = None
    """Index of the job it is running, or ``None`` when idle."""


def _run_pool(run: _Run, todo: list[int], fn: JobFn, workers: int) -> None:
    # spawn, not fork: the driver may hold threads (tqdm's monitor, torch's pools) and fork
    # would copy their locks mid-use.
    ctx = mp.get_context("spawn")
    pending = deque(todo)
    pool: list[_Worker] = []

    def start_worker() -> _Worker:
        parent, child = ctx.Pipe(duplex=True)
        # Not daemonic: a daemonic process may not start children, and a job may (e.g. a
        # subprocess vector env). The finally below stops the workers on every exit path.
        p = ctx.Process(target=_worker_main, args=(child, os.getpid()), name="aril-worker")
        with _single_thread_env():
            p.start()
        child.close()
        w = _Worker(p, parent)
        pool.append(w)
        return w

    def dispatch(w: _Worker) -> None:
        w.index = run.take(pending)
        if w.index is not None:
            blob = pickle.dumps((run.jobs[w.index], fn, "local", run.inputs(w.index)))
            w.conn.send((w.index, blob))

    try:
        for _ in range(min(workers, len(todo))):
            dispatch(start_worker())
        while any(w.index is not None for w in pool):
            for w in pool:  # a worker left idle while jobs waited on their needs
                if w.index is None and pending:
                    dispatch(w)
            busy = [w for w in pool if w.index is not None]
            waitables = [w.conn for w in busy] + [w.process.sentinel for w in busy]
            ready = set(mp_connection.wait(waitables, timeout=1.0))
            for w in busy:
                if w.conn in ready or w.conn.poll():
                    try:
                        index, (status, payload) = w.conn.recv()
                    except (EOFError, OSError):
                        pass  # it died; handled below via its sentinel
                    else:
                        run.finish(index, status, payload)
                        dispatch(w)
                        continue
                if w.process.sentinel in ready or not w.process.is_alive():
                    w.process.join()
                    run.finish(
                        w.index,
                        "error",
                        f"worker process died (exit code {w.process.exitcode}) "
                        "while running this job\n",
                    )
                    w.conn.close()
                    pool.remove(w)
                    if pending:
                        dispatch(start_worker())
            if not any(w.index is not None for w in pool):
                for w in pool:
                    if pending:
                        dispatch(w)
        run.fail_stuck(pending)
        for w in pool:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        for w in pool:
            w.process.join(timeout=5)
    finally:
        # Normal exit: the workers are gone already. Ctrl-C or an error in the driver: stop
        # them now; their jobs have no records, so a re-run does them again.
        for w in pool:
            if w.process.is_alive():
                w.process.terminate()
        for w in pool:
            w.process.join(timeout=5)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()


def _import_ray() -> Any:
    try:
        import ray  # optional (aril[ray]): needed by the ray backend alone
    except ImportError:
        raise RuntimeError(
            "the ray backend needs ray: pip install 'aril[ray]' (or use --backend local)"
        ) from None
    return ray


def _run_ray(run: _Run, todo: list[int], fn: JobFn, workers: int, address: str | None) -> None:
    ray = _import_ray()
    started_here = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, log_to_driver=True)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=True)
        started_here = True
    # max_retries covers system failures (a node or worker lost); _execute itself never
    # raises for an error in fn, so a failing job is not retried.
    task = ray.remote(num_cpus=1, max_retries=2)(_execute)
    refs: dict[Any, int] = {}
    pending = deque(todo)

    def submit() -> None:
        while (i := run.take(pending)) is not None:
            refs[task.remote(run.jobs[i], fn, "ray", run.inputs(i))] = i

    try:
        submit()
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in ready:
                i = refs.pop(ref)
                try:
                    status, payload = ray.get(ref)
                except Exception as e:  # the task itself was lost (worker crash, OOM kill)
                    status, payload = "error", f"{_one_line(e)}\n"
                run.finish(i, status, payload)
            submit()
        run.fail_stuck(pending)
    finally:
        for ref in refs:  # only left over on Ctrl-C or a driver error
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


__all__ = [
    "BACKENDS",
    "RECORD_SCHEMA",
    "THREAD_ENV_VARS",
    "Job",
    "JobFn",
    "JobsFailedError",
    "default_workers",
    "load_records",
    "needed_records",
    "record_path",
    "run_jobs",
    "valid_record_for",
]
