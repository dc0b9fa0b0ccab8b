"""Runner: atomic records written exactly once, resume, failures, kill-and-resume, Ctrl-C, Ray."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from aril import __version__
from aril.runner.job import Job
from aril.runner.records import _dir_lock, load_records, record_path
from aril.runner.run import JobsFailedError, run_jobs

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))  # worker processes get the parent's sys.path under spawn

import runner_jobs  # noqa: E402


def _records_on_disk(out: Path) -> list[Path]:
    return sorted(p for p in (out / "records").rglob("*") if p.is_file())


def _log_counts(log: Path) -> Counter:
    return Counter(log.read_text().split()) if log.exists() else Counter()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_group_gone(pgid: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _group_alive(pgid):
            return True
        time.sleep(0.05)
    return False


def _script(out: Path, n: int, sleep: float, workers: int, log: Path) -> list[str]:
    return [
        sys.executable,
        str(TESTS / "runner_jobs.py"),
        str(out),
        str(n),
        str(sleep),
        str(workers),
        str(log),
    ]


# --- jobs --------------------------------------------------------------------------------------


def test_job_id_and_params_hash():
    j = Job("table1", "pick_and_place", "al_dae", 3, {"preset": "quick", "n": 60})
    assert j.job_id == "table1/pick_and_place/al_dae/seed-003"
    same = Job("table1", "pick_and_place", "al_dae", 3, {"n": 60, "preset": "quick"})
    assert j.params_hash == same.params_hash and hash(j) == hash(same) and j == same
    other = Job("table1", "pick_and_place", "al_dae", 3, {"preset": "quick", "n": 61})
    assert other.params_hash != j.params_hash
    assert record_path("out", j) != record_path("out", other)
    assert Job("e", "t", "m", 0, {"sizes": (1, 2)}).params == {"sizes": [1, 2]}
    for bad in [
        dict(experiment="a/b"),
        dict(method=".hidden"),
        dict(seed=-1),
        dict(seed=1.5),
        dict(params={"x": float("nan")}),
        dict(params={"x": object()}),
    ]:
        kw = dict(experiment="e", task="t", method="m", seed=0, params={}) | bad
        with pytest.raises(ValueError):
            Job(**kw)


def test_duplicate_job_rejected(tmp_path):
    jobs = runner_jobs.sleepy_jobs(2, 0.0) + runner_jobs.sleepy_jobs(1, 0.0)
    with pytest.raises(ValueError, match="twice"):
        run_jobs(jobs, runner_jobs.sleepy, tmp_path, workers=1, progress=False)


def test_local_function_rejected(tmp_path):
    def local(job):
        return {"metrics": {}}

    with pytest.raises(ValueError, match="top-level"):
        run_jobs(runner_jobs.sleepy_jobs(1, 0.0), local, tmp_path, workers=1, progress=False)


# --- records ----------------------------------------------------------------------------------


def test_records_written_once_and_rerun_skips(tmp_path):
    out, log = tmp_path / "run", tmp_path / "log.txt"
    jobs = runner_jobs.sleepy_jobs(4, 0.0, str(log))
    recs = run_jobs(jobs, runner_jobs.sleepy, out, workers=1, progress=False)

    assert [r["job_id"] for r in recs] == [j.job_id for j in jobs]
    files = _records_on_disk(out)
    assert files == sorted(record_path(out, j) for j in jobs)  # one file per job, no temp
    for job, rec in zip(jobs, recs, strict=True):
        on_disk = json.loads(record_path(out, job).read_text())
        assert on_disk == rec
        assert rec["params_hash"] == job.params_hash
        assert rec["job"] == {
            "experiment": "dummy",
            "task": "task",
            "method": "sleep",
            "seed": job.seed,
            "params": job.params,
        }
        assert rec["metrics"] == {
            "value": 2 * job.seed + 1,
            "square": float(job.seed**2),
            "method": "sleep",
        }
        assert rec["aril_version"] == __version__
        assert set(rec["code"]) == {"commit", "dirty"}  # aril.provenance.code_provenance
        assert rec["timings"]["runner_wall_s"] >= 0 and "sleep_s" in rec["timings"]
        assert rec["host"] and rec["started_at"] <= rec["finished_at"]
    assert _log_counts(log) == Counter({j.job_id: 1 for j in jobs})

    before = {p: p.read_bytes() for p in files}
    again = run_jobs(jobs, runner_jobs.sleepy, out, workers=1, progress=False)
    assert again == recs
    assert _log_counts(log) == Counter({j.job_id: 1 for j in jobs})  # nothing re-ran
    assert {p: p.read_bytes() for p in _records_on_disk(out)} == before


def test_changed_params_are_not_reused(tmp_path):
    log = tmp_path / "log.txt"
    run_jobs(
        runner_jobs.sleepy_jobs(2, 0.0, str(log)),
        runner_jobs.sleepy,
        tmp_path / "r",
        workers=1,
        progress=False,
    )
    bigger = [
        Job(j.experiment, j.task, j.method, j.seed, j.params | {"size": 2})
        for j in runner_jobs.sleepy_jobs(2, 0.0, str(log))
    ]
    run_jobs(bigger, runner_jobs.sleepy, tmp_path / "r", workers=1, progress=False)
    assert sum(_log_counts(log).values()) == 4
    assert len(_records_on_disk(tmp_path / "r")) == 4


def test_corrupt_record_and_stray_temp_are_redone(tmp_path):
    out, log = tmp_path / "run", tmp_path / "log.txt"
    jobs = runner_jobs.sleepy_jobs(3, 0.0, str(log))
    run_jobs(jobs, runner_jobs.sleepy, out, workers=1, progress=False)
    bad = record_path(out, jobs[1])
    bad.write_bytes(bad.read_bytes()[:40])  # a torn file (only possible by outside damage)
    stray = bad.parent / f".{bad.name}.abc123.tmp"
    stray.write_text("{half")

    with pytest.warns(RuntimeWarning, match="corrupt"):
        assert len(load_records(out)) == 2
    with pytest.warns(RuntimeWarning, match="corrupt"):
        recs = run_jobs(jobs, runner_jobs.sleepy, out, workers=1, progress=False)
    assert not stray.exists()
    assert _log_counts(log) == Counter({jobs[0].job_id: 1, jobs[1].job_id: 2, jobs[2].job_id: 1})
    assert json.loads(bad.read_text()) == recs[1]
    assert len(load_records(out)) == 3 and len(load_records(out, "dummy")) == 3
    assert load_records(out, "other") == []


def test_nonfinite_and_numpy_values_become_strict_json(tmp_path):
    recs = run_jobs(
        [Job("dummy", "t", "m", 0, {"metrics": {"a": None}})],
        runner_jobs.echo,
        tmp_path,
        workers=1,
        progress=False,
    )
    assert recs[0]["metrics"] == {"a": None}
    import numpy as np

    from aril.runner.records import _jsonable

    seen: list[str] = []
    assert _jsonable({"x": np.float32(0.5), "y": [float("inf"), np.arange(2)]}, "m", seen) == {
        "x": 0.5,
        "y": [None, [0, 1]],
    }
    assert seen == ["m.y[0]"]


def test_second_run_on_same_dir_is_refused(tmp_path):
    with _dir_lock(tmp_path), pytest.raises(RuntimeError, match="another run"):
        run_jobs(
            runner_jobs.sleepy_jobs(1, 0.0), runner_jobs.sleepy, tmp_path, workers=1, progress=False
        )


# --- local pool ---------------------------------------------------------------------------


def test_pool_failures_are_collected_and_others_finish(tmp_path):
    out = tmp_path / "run"
    jobs = [Job("dummy", "task", "flaky", s, {"fail": [1], "crash": [2]}) for s in range(5)]
    with pytest.raises(JobsFailedError) as info:
        run_jobs(jobs, runner_jobs.flaky, out, workers=2, progress=False)
    err = info.value
    assert [jid for jid, _ in err.failures] == [jobs[1].job_id, jobs[2].job_id]
    assert err.failures[0][1] == "ValueError: seed 1 is set to fail"
    assert "exit code 7" in err.failures[1][1]
    assert str(err).startswith("2 of 5 jobs failed")
    assert [r["job"]["seed"] for r in err.records] == [0, 3, 4]
    assert sorted(r["job"]["seed"] for r in load_records(out)) == [0, 3, 4]
    assert "Traceback" in (out / "errors.log").read_text()
    # The records are the same as an in-process run's.
    ref = run_jobs(
        [jobs[0], jobs[3], jobs[4]], runner_jobs.flaky, tmp_path / "ref", workers=1, progress=False
    )
    assert [r["metrics"] for r in ref] == [r["metrics"] for r in err.records]
    assert {r["pid"] for r in ref} == {os.getpid()} and os.getpid() not in {
        r["pid"] for r in err.records
    }


def test_unimportable_job_function_is_reported(tmp_path, monkeypatch):
    # A module the driver can import but the spawned workers cannot (it is only in
    # sys.modules here): each job fails with the reason, and the run still ends.
    import types

    mod = types.ModuleType("only_in_driver")
    exec("def job(j):\n    return {'metrics': {}}\n", mod.__dict__)
    mod.job.__module__ = "only_in_driver"
    monkeypatch.setitem(sys.modules, "only_in_driver", mod)
    with pytest.raises(JobsFailedError) as info:
        run_jobs(runner_jobs.sleepy_jobs(2, 0.0), mod.job, tmp_path, workers=2, progress=False)
    assert len(info.value.failures) == 2
    assert all(
        "cannot load the job in the worker" in m and "only_in_driver" in m
        for _, m in info.value.failures
    )


def test_pool_workers_are_single_threaded(tmp_path):
    env_before = dict(os.environ)
    recs = run_jobs(
        [Job("dummy", "t", "threads", s) for s in range(2)],
        runner_jobs.threads,
        tmp_path,
        workers=2,
        progress=False,
    )
    for r in recs:
        assert r["metrics"]["env"] == dict.fromkeys(r["metrics"]["env"], "1")
        assert r["metrics"]["torch_threads"] == 1
    assert dict(os.environ) == env_before


def test_kill_and_resume(tmp_path):
    out, log = tmp_path / "run", tmp_path / "log.txt"
    n = 8
    proc = subprocess.Popen(
        _script(out, n, 0.6, 2, log),
        start_new_session=True,
        stderr=subprocess.PIPE,
        # As from a terminal: a shell's background job (``cmd &``) inherits SIGINT ignored,
        # and Python then never installs its KeyboardInterrupt handler.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    pgid = proc.pid
    deadline = time.monotonic() + 30
    try:
        while len(load_records(out)) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no records appeared"
            time.sleep(0.02)
    finally:
        os.killpg(pgid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert _wait_group_gone(pgid), "worker processes survived the SIGKILL"
    first = {p: p.read_bytes() for p in _records_on_disk(out)}
    assert 2 <= len(first) < n, f"kill came too late: {len(first)} records"
    finished_before = {json.loads(b)["job_id"] for b in first.values()}
    # As if the kill had landed inside a write.
    (out / "records" / "dummy" / "task" / "sleep" / ".seed-007-x.json.q1w2.tmp").write_text("{")

    res = subprocess.run(_script(out, n, 0.6, 2, log), capture_output=True, timeout=60)
    assert res.returncode == 0, res.stderr.decode()

    files = _records_on_disk(out)
    assert not [p for p in files if p.name.endswith(".tmp")]
    recs = [json.loads(p.read_bytes()) for p in files]  # every file parses
    jobs = runner_jobs.sleepy_jobs(n, 0.6, str(log))
    assert Counter(r["job_id"] for r in recs) == Counter({j.job_id: 1 for j in jobs})
    assert sorted(files) == sorted(record_path(out, j) for j in jobs)
    for p, b in first.items():
        assert p.read_bytes() == b  # finished jobs were not redone
    counts = _log_counts(log)
    assert all(counts[j.job_id] >= 1 for j in jobs)
    assert all(counts[jid] == 1 for jid in finished_before)


def test_ctrl_c_stops_cleanly_and_resumes(tmp_path):
    out, log = tmp_path / "run", tmp_path / "log.txt"
    n = 6
    proc = subprocess.Popen(
        _script(out, n, 0.6, 2, log),
        start_new_session=True,
        stderr=subprocess.PIPE,
        # As from a terminal: a shell's background job (``cmd &``) inherits SIGINT ignored,
        # and Python then never installs its KeyboardInterrupt handler.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    pgid = proc.pid
    deadline = time.monotonic() + 30
    while not load_records(out):
        assert proc.poll() is None and time.monotonic() < deadline, "no records appeared"
        time.sleep(0.02)
    time.sleep(0.2)  # the next jobs are running now
    os.killpg(pgid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    try:
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(pgid, signal.SIGKILL)
    assert proc.returncode == 130, err.decode()
    assert "re-running the same command resumes" in err.decode()
    assert "Traceback" not in err.decode()  # workers ignore SIGINT; the driver stops them
    assert _wait_group_gone(pgid, 5), "workers left running after Ctrl-C"
    n_before = len(load_records(out))
    assert 1 <= n_before < n
    assert f"{n_before} of {n} jobs have records" in err.decode()

    res = subprocess.run(_script(out, n, 0.6, 2, log), capture_output=True, timeout=60)
    assert res.returncode == 0, res.stderr.decode()
    assert len(load_records(out)) == n
    assert sum(_log_counts(log).values()) <= n + 2  # at most the 2 interrupted jobs ran twice


# --- job dependencies ---------------------------------------------------------------------------


def _dependent_grid(sleep: float = 0.0, fail: tuple[int, ...] = ()) -> list[Job]:
    """Two sources and three readers, the readers listed first (the runner must reorder)."""
    src = [Job("dep", "t", "src", s, {"sleep": sleep, "fail": list(fail)}) for s in (1, 2)]
    readers = [
        Job("dep", "t", "both", 0, {}, (src[0].key, src[1].key)),
        Job("dep", "t", "one", 0, {}, (src[1].key,)),
        Job("dep", "t", "both-again", 0, {}, (src[0].key, src[1].key)),
    ]
    return readers + src


def test_a_job_reads_the_records_it_needs(tmp_path):
    # In this process (the pool's dispatch is the failure test's, and Ray's below).
    jobs = _dependent_grid(sleep=0.3)
    recs = run_jobs(jobs, runner_jobs.reader, tmp_path, workers=1, progress=False)
    by = {r["job"]["method"]: r for r in recs}
    # src seeds 1 and 2 have values 3 and 5 (sleepy): the readers summed their records.
    assert by["both"]["metrics"]["value"] == 8 and by["one"]["metrics"]["value"] == 5
    assert by["both"]["metrics"]["read"] == ["dep/t/src/seed-001", "dep/t/src/seed-002"]
    for m in ("both", "one", "both-again"):  # each started after its sources finished
        assert by[m]["started_at"] >= max(by[m]["metrics"]["finished"])
    assert by["both"]["job"]["needs"] == list(jobs[0].needs)
    assert "needs" not in by["src"]["job"]  # a job without needs records none, as before
    # Needs are part of the job's identity: a reader of other sources is another job.
    other = Job("dep", "t", "both", 0, {}, (jobs[3].key,))
    assert other.params_hash != jobs[0].params_hash
    assert Job("dep", "t", "src", 1, jobs[3].params).params_hash == jobs[3].params_hash


def test_a_needed_record_from_an_earlier_run_is_read_back(tmp_path):
    jobs = _dependent_grid()
    run_jobs(jobs[3:], runner_jobs.reader, tmp_path, workers=1, progress=False)
    recs = run_jobs(jobs, runner_jobs.reader, tmp_path, workers=1, progress=False)
    assert [r["metrics"]["value"] for r in recs[:3]] == [8, 5, 8]


def test_a_job_whose_need_failed_fails_and_the_others_finish(tmp_path):
    # A pool of 2: source 1 and reader "one" (it needs the failing source 2) are dispatched
    # past the readers that wait, and every reader of the failed source fails with one line.
    jobs = _dependent_grid(sleep=0.2, fail=(2,))
    jobs.insert(0, Job("dep", "t", "first", 0, {}, (jobs[3].key,)))  # needs source 1 only
    with pytest.raises(JobsFailedError) as e:
        run_jobs(jobs, runner_jobs.reader, tmp_path, workers=2, progress=False)
    failed = dict(e.value.failures)
    assert set(failed) == {
        "dep/t/src/seed-002", "dep/t/both/seed-000", "dep/t/one/seed-000",
        "dep/t/both-again/seed-000",
    }  # fmt: skip
    assert "needs dep/t/src/seed-002, which failed" in failed["dep/t/one/seed-000"]
    assert [r["job_id"] for r in e.value.records] == ["dep/t/first/seed-000", "dep/t/src/seed-001"]
    assert e.value.records[0]["metrics"]["value"] == 3  # read source 1's record in a worker


def test_needs_outside_the_grid_are_refused(tmp_path):
    # (A cycle cannot be written: a job's key hashes its needs, so no two jobs can name
    # each other's keys.)
    jobs = _dependent_grid()
    with pytest.raises(ValueError, match=r"needs dep/t/src/seed-002@.*not in the grid"):
        run_jobs(jobs[:3] + jobs[3:4], runner_jobs.reader, tmp_path, progress=False)
    a = Job("dep", "t", "a", 0, {}, ("dep/t/b/seed-000@" + "0" * 10,))
    with pytest.raises(ValueError, match="job needs must be job keys"):
        Job("dep", "t", "a", 0, {}, ("no-at-sign",))
    with pytest.raises(ValueError, match="not in the grid"):
        run_jobs([a], runner_jobs.reader, tmp_path, progress=False)


def test_needed_records_outside_the_runner_is_a_clear_error():
    from aril.runner.needs import needed_records

    job = _dependent_grid()[1]
    with pytest.raises(ValueError, match="did not hand over"):
        needed_records(job)


# --- Ray ----------------------------------------------------------------------------------------


def test_ray_backend_matches_local(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    # Ray workers are separate interpreters started by the local raylet: they find the dummy
    # job module through PYTHONPATH, which they inherit.
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join([str(TESTS), *filter(None, [os.environ.get("PYTHONPATH")])])
    )
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    jobs = runner_jobs.sleepy_jobs(2, 0.0)
    ray_recs = run_jobs(
        jobs, runner_jobs.sleepy, tmp_path / "ray", workers=2, backend="ray", progress=False
    )
    local_recs = run_jobs(jobs, runner_jobs.sleepy, tmp_path / "local", workers=1, progress=False)
    assert [r["metrics"] for r in ray_recs] == [r["metrics"] for r in local_recs]
    assert [r["job_id"] for r in ray_recs] == [j.job_id for j in jobs]
    assert {r["backend"] for r in ray_recs} == {"ray"}
    assert {r["pid"] for r in ray_recs}.isdisjoint({os.getpid()})
    assert load_records(tmp_path / "ray") == ray_recs
    # Job dependencies on Ray: the readers get their sources' records too.
    dep = run_jobs(
        _dependent_grid(), runner_jobs.reader, tmp_path / "dep", workers=2, backend="ray",
        progress=False,
    )  # fmt: skip
    assert [r["metrics"]["value"] for r in dep[:3]] == [8, 5, 8]
    import ray

    assert not ray.is_initialized()  # the runner shut down the cluster it started


def test_workers_exit_when_only_the_driver_is_killed(tmp_path):
    # kill -9 of the driver alone (not its process group): a worker in the middle of a
    # 30-second job must not run it to the end for nobody.
    out, log = tmp_path / "run", tmp_path / "log.txt"
    proc = subprocess.Popen(
        _script(out, 4, 30.0, 2, log), start_new_session=True, stderr=subprocess.DEVNULL
    )
    pgid = proc.pid
    try:
        deadline = time.monotonic() + 30
        workers: list[int] = []
        while len(workers) < 2:
            assert proc.poll() is None and time.monotonic() < deadline, "no workers started"
            kids = subprocess.run(
                ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True
            ).stdout.split()
            workers = [int(k) for k in kids]
            time.sleep(0.1)
        time.sleep(1.0)  # both are inside a job now
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        # The multiprocessing resource tracker is a child too; it ends with its pipe.
        end = time.monotonic() + 20
        alive = workers
        while alive and time.monotonic() < end:
            alive = [w for w in alive if _pid_alive(w)]
            time.sleep(0.1)
        assert not alive, f"workers {alive} outlived their driver"
        assert not log.exists()  # no job finished
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, signal.SIGKILL)


def _pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_dry_run_plan_counts_records_and_estimates_the_rest(tmp_path):
    from aril.runner.plan import plan_run

    out = tmp_path / "run"
    jobs = runner_jobs.sleepy_jobs(4, 0.05)
    run_jobs(jobs[:2], runner_jobs.sleepy, out, workers=1, progress=False)
    other = Job("dummy", "task", "other", 0, {"sleep": 0.0})
    before = sorted(out.rglob("*"))
    plan = plan_run([*jobs, other], out)
    assert sorted(out.rglob("*")) == before  # it only reads
    assert plan.total == {"dummy": 5} and plan.done == {"dummy": 2} and plan.left == 3
    # The two jobs left of method "sleep" cost the mean of the two finished ones; the
    # "other" job has no finished job of its method to go by.
    times = [r["timings"]["runner_wall_s"] for r in load_records(out)]
    assert plan.left_job_s == pytest.approx(2 * sum(times) / len(times))
    assert plan.unestimated == 1
    text = "\n".join(plan.lines(workers=2))
    assert "2 of 5 jobs have records" in text and "to run: 3 jobs" in text
    assert "1 with no finished job" in text
