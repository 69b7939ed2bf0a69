"""The lock-step engine's log sink: packed batches through the writer process."""

from __future__ import annotations

from pathlib import Path

from common.logs.mcap_read import read_mcap


def test_lockstep_sink_logs_every_record_value_exactly(tmp_path: Path) -> None:
    """The engine's packed batches come out of the writer process as the same numbers."""
    import random

    from common.control.node import TickRecord
    from common.logs.lockstep_log import LockstepLogSink

    rng = random.Random(3)

    def vec(n: int = 2) -> list[float]:
        return [rng.uniform(-1e3, 1e3) * 10 ** rng.randint(-20, 2) for _ in range(n)]

    def record(k: int) -> TickRecord:
        return TickRecord(k, vec(), vec(), vec(), vec(), vec(), vec(), vec(), vec(), vec(),
                          vec(), vec(), rng.randint(0, 4000), rng.randint(0, 4000),
                          k - rng.randint(-1, 600), vec(3))

    keys = ("in_contact", "force")
    sink = LockstepLogSink(tmp_path, {r: {"program": r} for r in ("master", "slave")}, 1e-3,
                           keys, batch=7)  # batches of 7 ticks: full ones and a partial one
    ticks = [(record(k), record(k), {"in_contact": float(k % 2), "force": rng.random()})
             for k in range(40)]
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
    from common.logs.lockstep_log import LockstepLogSink, split_cpus
    from common.scenario import load_scenario

    split = split_cpus()
    if split is None:
        pytest.skip("needs two CPUs or more (Linux)")
    engine, writers = split
    mine = os.sched_getaffinity(0)
    assert len(engine) == 1 and engine | writers == mine and not engine & writers
    sink = LockstepLogSink(tmp_path, {r: {"program": r} for r in ("master", "slave")}, 1e-3,
                           writer_cpus=writers)
    try:
        deadline = time.monotonic() + 10.0
        for proc in sink._procs:  # each sets its affinity as it starts
            while os.sched_getaffinity(proc.pid) != writers:
                assert time.monotonic() < deadline, "a writer did not move to its CPUs"
                time.sleep(0.01)
    finally:
        sink.close()
    sc = load_scenario("paper-sim", ["duration_s=0.2"])
    run_lockstep(sc, "proposed", tmp_path / "run")
    assert os.sched_getaffinity(0) == mine
    assert read_mcap(tmp_path / "run" / "slave.mcap").complete
