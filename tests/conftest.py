"""Shared fixtures: lock-step runs of the paper scenario, computed once per session."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from common.lockstep import LockstepResult, run_lockstep
from common.review.run_data import load_run
from common.scenario import Scenario, load_scenario

PREDICTOR_NAMES = ("proposed", "conventional", "none")

#: One lock-step run: the scenario, the predictor, the folder of its logs (None: none).
LockstepJob = tuple[Scenario, str, Path | None]


#: a pool worker's queue of the CPUs no run of the pool is using (set when it starts)
_FREE_CPUS: mp.queues.Queue[int] | None = None


def _worker_init(free_cpus: mp.queues.Queue[int]) -> None:
    global _FREE_CPUS
    _FREE_CPUS = free_cpus


def _run_job(job: LockstepJob) -> LockstepResult:
    """A pool worker's run, started on a CPU no other run of the pool is using: the
    engine keeps the CPU it starts on for itself (``split_cpus``: its log writers get the
    others), so two runs at once put their engines on different CPUs."""
    assert _FREE_CPUS is not None
    cpu = _FREE_CPUS.get()
    try:
        allowed = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {cpu})
        os.sched_setaffinity(0, allowed)  # still on ``cpu`` until the scheduler moves it
        return run_lockstep(*job)
    finally:
        _FREE_CPUS.put(cpu)


def run_lockstep_many(jobs: Mapping[str, LockstepJob]) -> dict[str, LockstepResult]:
    """Independent lock-step runs, as many at once as this process has CPUs (forked
    workers of this process; one run alone, one CPU or other threads: one after the other,
    here). Each run is
    deterministic and writes only its own folder, so the results and logs are those of
    the same runs made one after the other."""
    import threading

    cpus = sorted(os.sched_getaffinity(0))
    # forked only from a process with one Python thread, as the review forks its decoder
    # (``run_data._load_sides``): a thread another test left holding a lock would leave it
    # held in the child
    threads = [t for t in threading.enumerate() if not isinstance(t, threading._DummyThread)]
    if len(jobs) < 2 or len(cpus) < 2 or len(threads) > 1:
        return {name: run_lockstep(*job) for name, job in jobs.items()}
    ctx = mp.get_context("fork")
    free_cpus = ctx.Queue()
    for cpu in cpus:
        free_cpus.put(cpu)
    try:
        with cf.ProcessPoolExecutor(max_workers=min(len(jobs), len(cpus)), mp_context=ctx,
                                    initializer=_worker_init, initargs=(free_cpus,)) as pool:
            futures = {name: pool.submit(_run_job, job) for name, job in jobs.items()}
            return {name: future.result() for name, future in futures.items()}
    finally:  # no thread of the pool or the queue outlives it: the review forks only
        free_cpus.close()  # from a process with one thread (``run_data._load_sides``)
        free_cpus.join_thread()


def run_each_predictor(factory: pytest.TempPathFactory, scenario: str) -> dict[str, Path]:
    """A bundled scenario run in lock-step once with each predictor (MCAP logs on), the
    runs side by side (:func:`run_lockstep_many`)."""
    sc = load_scenario(scenario)
    out = {predictor: factory.mktemp(f"{scenario}-{predictor}")
           for predictor in PREDICTOR_NAMES}
    run_lockstep_many({predictor: (sc, predictor, path) for predictor, path in out.items()})
    return out


@pytest.fixture(scope="session")
def paper_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The paper-sim scenario run once with each predictor."""
    return run_each_predictor(tmp_path_factory, "paper-sim")


@pytest.fixture(scope="session")
def paper_data(paper_runs: dict[str, Path]):
    return {name: load_run(path) for name, path in paper_runs.items()}


RAW_FIELDS = ("t", "q", "qd", "r", "rhat", "q_d")


def raw_mcap_series(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """topic -> field -> array (rows = messages), read with the mcap library only.

    Independent of the project's reader and review: tests compare metrics with what
    this returns.
    """
    out: dict[str, dict[str, list]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            msg = json.loads(message.data)
            fields = out.setdefault(channel.topic, {})
            for key, value in msg.items():
                if key in RAW_FIELDS:
                    fields.setdefault(key, []).append(value)
    return {t: {k: np.asarray(v, dtype=float) for k, v in d.items()} for t, d in out.items()}


def raw_sync_errors(run_dir: Path) -> dict[str, np.ndarray]:
    """Per-tick ||q_m - q_s||, ||qd_m - qd_s||, ||rtilde_md||, ||rtilde_sd|| and t, from
    the raw master.mcap and slave.mcap of a run (ticks aligned by their time stamps)."""
    m = raw_mcap_series(run_dir / "master.mcap")
    s = raw_mcap_series(run_dir / "slave.mcap")
    t = m["/master/state"]["t"]
    assert np.array_equal(t, s["/slave/state"]["t"]), "master and slave ticks differ"

    def norm(a: np.ndarray) -> np.ndarray:
        return np.sqrt((a * a).sum(axis=1))

    return {"t": t,
            "pos": norm(m["/master/state"]["q"] - s["/slave/state"]["q"]),
            "vel": norm(m["/master/state"]["qd"] - s["/slave/state"]["qd"]),
            "md": norm(m["/master/generator"]["r"] - s["/slave/prediction"]["rhat"]),
            "sd": norm(s["/slave/generator"]["r"] - m["/master/prediction"]["rhat"]),
            "track_m": norm(m["/master/state"]["q"] - m["/master/generator"]["q_d"])}


def _descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (children first), from /proc."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, frontier = [], [pid]
    while frontier:
        kids = [c for c, pp in parent.items() if pp in frontier]
        out += kids
        frontier = kids
    return out


def kill_process_groups(*procs: subprocess.Popen) -> None:
    """SIGKILL the given programs and everything they launched, by process group.

    The launched programs run in their own sessions (``start_new_session``), so killing
    a parent alone would orphan them; every group found under ``procs`` is killed, but
    never the test runner's own group.
    """
    own = os.getpgrp()
    # the whole tree first: a killed parent's children are re-parented at once
    pids = [pid for proc in procs if proc.poll() is None
            for pid in (proc.pid, *_descendants(proc.pid))]
    for pid in pids:
        try:
            pgid = os.getpgid(pid)
            if pgid == own:
                os.kill(pid, signal.SIGKILL)
            else:
                os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    for proc in procs:
        with contextlib.suppress(subprocess.TimeoutExpired, ValueError):
            proc.communicate(timeout=10)

def communicate_or_dump(proc: subprocess.Popen, timeout: float, name: str) -> tuple[str, str]:
    """``proc.communicate(timeout)`` (stdout and stderr piped as text); a program that has
    not stopped by then is asked for its threads' stacks (SIGUSR1, ``dump_stacks_on_request``),
    killed, and the test fails with where it was waiting."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGUSR1)
        time.sleep(1.0)
        kill_process_groups(proc)
        out, err = proc.communicate()
        pytest.fail(f"{name} did not stop within {timeout:g} s of being told to; its threads "
                    f"then:\n{(err or '')[-6000:]}\nstdout: {(out or '')[-1000:]}")


#: Process groups a test started (``start_new_session=True``) and may leave running:
#: every one is SIGKILLed after the test, pass or fail.
STARTED_GROUPS: list[int] = []


@pytest.fixture(autouse=True)
def _kill_started_groups():
    yield
    while STARTED_GROUPS:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(STARTED_GROUPS.pop(), signal.SIGKILL)


# the mutation check runs the suite on mutated copies of the tree; never collected here
collect_ignore = ["mutation"]
