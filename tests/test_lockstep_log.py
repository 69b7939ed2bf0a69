"""The lock-step engine's log sink: packed batches through the writer process."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from common.logs.mcap_read import read_mcap


def _sink(out: Path, **kwargs: Any) -> Any:
    from common.logs.lockstep_log import LockstepLogSink

    return LockstepLogSink(out, {r: {"program": r} for r in ("master", "slave")}, 1e-3,
                           **kwargs)


def _pids(sink: Any) -> list[int]:
    return [w.proc.pid for w in sink._writers.pair]


def test_lockstep_sink_logs_every_record_value_exactly(tmp_path: Path) -> None:
    """The engine's packed batches come out of the writer process as the same numbers."""
    import random

    from common.control.node import TickRecord

    rng = random.Random(3)

    def vec(n: int = 2) -> list[float]:
        return [rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-20, 2) for _ in range(n)]

    def record(k: int) -> TickRecord:
        return TickRecord(k, vec(), vec(), vec(), vec(), vec(), vec(), vec(), vec(), vec(),
                          vec(), vec(), rng.randint(0, 4000), rng.randint(0, 4000),
                          k - rng.randint(-1, 600), vec(3))

    keys = ("in_contact", "force")
    sink = _sink(tmp_path, contact_keys=keys, batch=2)  # batches of 2 ticks: 20,
    assert sink._slots < 20  # more than the ring's slots, so the ring wraps around
    ticks = [(record(k), record(k), {"in_contact": float(k % 2), "force": rng.random()})
             for k in range(41)]  # and a partial batch at the end
    for rec_m, rec_s, contact in ticks:
        sink.add(rec_m, rec_s, contact)
    sink.close()
    logs = {role: read_mcap(tmp_path / f"{role}.mcap").topics for role in ("master", "slave")}
    for k, (rec_m, rec_s, contact) in enumerate(ticks):
        for role, rec in (("master", rec_m), ("slave", rec_s)):
            state = logs[role][f"/{role}/state"][k][1]
            gen = logs[role][f"/{role}/generator"][k][1]
            pred = logs[role][f"/{role}/prediction"][k][1]
            assert state["k"] == k and state["q"] == rec.q and state["qd"] == rec.qd
            assert state["tau_cmd"] == rec.tau_cmd and state["tau_ext"] == rec.tau_ext
            assert state["e"] == rec.e and state["theta_hat"] == rec.theta_hat
            assert gen["q_d"] == rec.q_d and gen["qd_d"] == rec.qd_d
            assert gen["qdd_d"] == rec.qdd_d and gen["r"] == rec.r
            assert pred["rhat"] == rec.rhat and pred["replica"] == rec.replica
            assert (pred["n"], pred["n_replica"], pred["sample_k"]) == (
                rec.n, rec.n_replica, rec.sample_k)
        c = logs["slave"]["/slave/contact"][k][1]
        assert (c["in_contact"], c["force"]) == (contact["in_contact"], contact["force"])


def test_writers_run_beside_the_engine_and_the_engine_gets_its_cpus_back(
        tmp_path: Path) -> None:
    """On two CPUs or more the engine keeps one CPU for the run and the two writers run on
    the others (``split_cpus``); the engine's affinity is restored afterwards."""
    import os
    import time

    import pytest

    from common.lockstep import run_lockstep
    from common.logs.lockstep_log import split_cpus
    from common.scenario import load_scenario

    split = split_cpus()
    if split is None:
        pytest.skip("needs two CPUs or more (Linux)")
    engine, writers = split
    mine = os.sched_getaffinity(0)
    assert len(engine) == 1 and engine | writers == mine and not engine & writers
    sink = _sink(tmp_path, writer_cpus=writers)
    try:
        deadline = time.monotonic() + 10.0
        for writer in sink._writers.pair:  # each sets its affinity as it opens its file
            while os.sched_getaffinity(writer.proc.pid) != writers:
                assert time.monotonic() < deadline, "a writer did not move to its CPUs"
                time.sleep(0.01)
    finally:
        sink.close()
    sc = load_scenario("paper-sim", ["duration_s=0.2"])
    run_lockstep(sc, "proposed", tmp_path / "run")
    assert os.sched_getaffinity(0) == mine
    assert read_mcap(tmp_path / "run" / "slave.mcap").complete


def test_writers_serve_run_after_run_and_a_dead_one_is_replaced(tmp_path: Path) -> None:
    """The writer processes stay for the engine's next run (their start-up is paid once);
    one that died between runs is replaced, and each run's files are complete."""
    import os
    import signal
    import time

    first = _sink(tmp_path / "a")
    first_pids = _pids(first)
    first.close()
    second = _sink(tmp_path / "b")
    assert _pids(second) == first_pids
    second.close()
    os.kill(first_pids[1], signal.SIGKILL)
    deadline = time.monotonic() + 10
    while second._writers.alive():
        assert time.monotonic() < deadline
        time.sleep(0.01)
    third = _sink(tmp_path / "c")
    assert set(_pids(third)).isdisjoint(first_pids)
    third.close()
    for run in ("a", "b", "c"):
        for role in ("master", "slave"):
            assert read_mcap(tmp_path / run / f"{role}.mcap").complete


def test_a_forked_engine_starts_its_own_writers(tmp_path: Path) -> None:
    """A process forked from an engine (a sweep's worker) must not write into its parent's
    writers: it starts its own, and both runs' files come out complete."""
    import os

    parent = _sink(tmp_path / "parent")
    parent_pids = _pids(parent)
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child reports through its exit status
        code = 1
        try:
            child = _sink(tmp_path / "child")
            ok = set(_pids(child)).isdisjoint(parent_pids)
            child.close()
            code = 0 if ok else 3
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    parent.close()
    assert os.waitstatus_to_exitcode(status) == 0
    for run in ("parent", "child"):
        for role in ("master", "slave"):
            assert read_mcap(tmp_path / run / f"{role}.mcap").complete


def test_a_writer_that_cannot_write_its_file_is_one_clear_error(tmp_path: Path) -> None:
    """A log directory that cannot be made (a file is in the way): the sink raises a
    one-line error naming the writer, and the next sink works with fresh writers."""
    import pytest

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(RuntimeError, match=r"lock-step log writer lockstep-log-\w+ failed"):
        _sink(blocker / "logs")
    sink = _sink(tmp_path / "ok")
    sink.close()
    assert read_mcap(tmp_path / "ok" / "slave.mcap").complete


def test_a_writer_that_dies_during_a_run_stops_the_run_with_a_clear_error(
        tmp_path: Path) -> None:
    """A writer killed mid-run: at the next batch sent to it (its pipe broken), or once
    the ring is full, the engine raises a one-line error naming the writer, instead of
    failing with the pipe's error or waiting for ever; the other side's file is complete."""
    import os
    import signal

    import pytest

    from common.logs.lockstep_log import record_from_row

    sink = _sink(tmp_path, batch=1)
    slave = sink._writers.pair[1]
    os.kill(slave.proc.pid, signal.SIGKILL)
    slave.proc.wait(10)  # gone: its end of the pipe is closed
    rec = record_from_row([0.0] * 29)
    with pytest.raises(RuntimeError, match=r"writer lockstep-log-slave stopped reading"):
        for _ in range(10 * sink._slots):
            sink.add(rec, rec)
    sink.close()  # nothing more to do: the run is over
    assert read_mcap(tmp_path / "master.mcap").complete


def test_the_engine_waits_for_a_writer_that_falls_behind_and_reports_the_wait(
        tmp_path: Path) -> None:
    """A writer stopped for 0.3 s: once the ring is full the engine waits for it (the wait
    is reported as ``waited_s``, what ``teleop bench sim`` shows as ``log_wait_ms_all``),
    then goes on; not a tick is lost."""
    import os
    import signal
    import threading
    import time

    from common.logs.lockstep_log import record_from_row

    sink = _sink(tmp_path, batch=2)
    slave = _pids(sink)[1]
    os.kill(slave, signal.SIGSTOP)
    resume = threading.Timer(0.3, os.kill, (slave, signal.SIGCONT))
    t0 = time.perf_counter()
    resume.start()
    n = 3 * 2 * sink._slots  # three times what the ring holds
    try:
        for k in range(n):
            rec = record_from_row([float(k)] + [0.5] * 28)
            sink.add(rec, rec)
    finally:
        resume.join()
    sink.close()
    elapsed = time.perf_counter() - t0
    assert 0.25 < sink.waited_s <= elapsed
    states = read_mcap(tmp_path / "slave.mcap").topics["/slave/state"]
    assert [m["k"] for _t, m in states] == list(range(n))
