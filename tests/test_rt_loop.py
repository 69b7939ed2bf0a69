"""Functional tests of the rate loop: no drift, missed ticks counted, stats, helpers.

Timing assertions are loose bounds a correct loop meets on a saturated 2-vCPU machine;
the loop's timing figures are measured by `teleop bench net`.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from common.realtime import rate_loop as rt_loop
from common.realtime.rate_loop import (
    LatenessStats,
    RateLoop,
    cpu_times,
    freeze_gc,
    steal_time_fraction,
    try_realtime,
)

PERIOD = 1_000_000


def test_no_drift_over_300_ticks() -> None:
    loop = RateLoop(PERIOD)
    loop.start()
    t0 = loop.t0_ns
    k = -1
    body = 0
    late_at_return: list[int] = []
    while k < 299:
        k = loop.wait()
        late_at_return.append(time.monotonic_ns() - (t0 + k * PERIOD))
        # a body of varying length (0 to 0.8 ms, 0.4 ms on average) must not shift later
        # deadlines: a loop timing each period from its last wake-up would end ~120 ms
        # (300 x 0.4 ms) behind t0 + 299 periods
        body = (body + 1) % 5
        end = time.monotonic_ns() + body * 200_000
        while time.monotonic_ns() < end:
            pass
    assert k >= 299  # past 299 only if the machine made the loop skip ticks at the end
    assert min(late_at_return) >= 0  # never early
    # the typical lateness of the last ticks stays far below that drift; the bound is
    # loose (30 ms) because a saturated 2-vCPU machine delays single wake-ups by ms
    assert float(np.median(late_at_return[-50:])) < 30 * PERIOD
    # every tick is either executed or counted missed
    assert loop.stats.count + loop.missed == k + 1


def test_missed_ticks_are_counted_and_skipped() -> None:
    loop = RateLoop(PERIOD)
    loop.start()
    ks = []
    long_at = None
    for _ in range(30):
        k = loop.wait()
        ks.append(k)
        if long_at is None and k >= 10:  # (a stalled machine may have skipped 10 itself)
            long_at = k
            time.sleep(3 * PERIOD / 1e9)  # a body 3 periods long
    assert loop.missed >= 2
    assert long_at is not None
    i = ks.index(long_at)
    assert ks[i + 1] - ks[i] >= 3  # the index jumped over the missed ticks
    assert ks == sorted(set(ks))  # strictly increasing
    assert loop.stats.count == 30
    assert loop.stats.count + loop.missed == ks[-1] + 1
    # after a skip, the returned tick is the newest passed deadline: less than one period
    # behind the clock it was picked with (by construction, whatever the machine's load;
    # other ticks may be late by scheduling, which is measured, not asserted)
    lateness = loop.stats.samples_ns()
    assert lateness.size == 30 and lateness.min() >= 0
    assert lateness[i + 1] < PERIOD
    s = loop.stats.summary()
    assert s["missed"] == loop.missed
    assert 0.0 < s["missed_frac"] < 1.0


def test_ticks_are_not_early() -> None:
    loop = RateLoop(PERIOD, spin_ns=200_000)
    loop.start()
    for _ in range(50):
        k = loop.wait()
        assert time.monotonic_ns() >= loop.deadline_ns(k)
    assert loop.stats.samples_ns().min() >= 0


def test_work_before_the_spin_runs_in_the_wait_and_never_when_late() -> None:
    """``wait(before_spin)``: called once per wait, ``lead_ns`` before the deadline, and
    the tick still starts on time; a wait for a tick already due skips it (the caller
    does that work itself first)."""
    loop = RateLoop(2 * PERIOD, spin_ns=300_000, lead_ns=800_000)
    loop.start(time.monotonic_ns() + PERIOD)
    called = 0
    for _ in range(20):
        calls: list[int] = []
        k = loop.wait(lambda calls=calls: calls.append(time.monotonic_ns()))
        assert len(calls) <= 1
        if calls:  # a wait that slept: before the deadline, and the tick on time
            called += 1
            assert loop.deadline_ns(k) - 800_000 <= calls[0] < loop.deadline_ns(k)
            assert loop.deadline_ns(k) <= time.monotonic_ns()
    if called < 15:  # a wait finds its tick already due only after a stall: measured
        overshoots = _sleep_overshoots_us(20, (2 * PERIOD - 800_000) / 1e9)
        stalled = sum(1 for o in overshoots if o > 800)
        if stalled >= 3:
            load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
            pytest.skip(f"the machine stalled the loop: {20 - called} of 20 waits found "
                        f"their tick due; {stalled} of 20 sleeps of 1.2 ms right after woke "
                        f"more than the 0.8 ms lead late (max {max(overshoots):.0f} us; load "
                        f"average {load})")
    assert called >= 15, called
    time.sleep(0.005)  # the next tick is due already
    calls = []
    loop.wait(lambda: calls.append(time.monotonic_ns()))
    assert calls == []


def _sleep_overshoots_us(n: int, seconds: float) -> list[float]:
    """How late (us) each of ``n`` sleeps of ``seconds`` woke: the machine's scheduling
    delay, measured the way a loop's sleep meets it."""
    out = []
    for _ in range(n):
        t = time.monotonic_ns()
        time.sleep(seconds)
        out.append((time.monotonic_ns() - t - seconds * 1e9) / 1e3)
    return out


def test_explicit_start_time() -> None:
    loop = RateLoop(2 * PERIOD)
    t0 = time.monotonic_ns() + 5 * PERIOD
    loop.start(t0)
    assert loop.wait() == 0
    assert time.monotonic_ns() >= t0
    with pytest.raises(ValueError):
        RateLoop(0)


def test_lateness_stats_percentiles_and_ring() -> None:
    st = LatenessStats(capacity=1000)
    for i in range(1000):
        st.record(i * 1000)  # 0 .. 999 us
    s = st.summary()
    assert s["ticks"] == 1000 and s["missed"] == 0 and s["missed_frac"] == 0.0
    assert s["p50_us"] == pytest.approx(499.5)
    assert s["p99_us"] == pytest.approx(989.01, abs=0.01)
    assert s["max_us"] == pytest.approx(999.0)
    st.record(5_000_000)
    for _ in range(999):
        st.record(0)  # overwrite the ring
    st.add_missed(10)
    s = st.summary()
    assert s["ticks"] == 2000 and s["max_us"] == pytest.approx(5000.0)
    assert s["missed_frac"] == pytest.approx(10 / 2010)
    assert st.samples_ns().size == 1000
    assert LatenessStats().summary()["p50_us"] == 0.0


def test_try_realtime_degrades_gracefully(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    msg = try_realtime(10)
    assert "not permitted" in msg
    assert "out" in try_realtime(1000)  # outside the valid priority range


def test_try_realtime_in_subprocess() -> None:
    """The message tells the truth: "enabled" exactly when the kernel reports SCHED_FIFO
    for the process afterwards, else the documented "not permitted" fallback."""
    code = (
        "import os; from common.realtime.rate_loop import try_realtime, reset_scheduler; "
        "m = try_realtime(1); print(m); "
        "print(os.sched_getscheduler(0) == os.SCHED_FIFO); "
        "reset_scheduler() if 'enabled' in m else None"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=30
    )
    assert out.returncode == 0, out.stderr
    message, is_fifo = out.stdout.splitlines()
    if is_fifo == "True":
        assert message == "SCHED_FIFO priority 1 enabled"
    else:
        assert is_fifo == "False"
        assert message.startswith("SCHED_FIFO not permitted (")
        assert message.endswith("); running with the default scheduler")


def test_freeze_gc() -> None:
    try:
        freeze_gc()
        assert gc.get_freeze_count() > 0
        assert gc.isenabled()
    finally:
        gc.unfreeze()


def test_steal_time_fraction(tmp_path) -> None:
    p = tmp_path / "stat"
    p.write_text("cpu  100 0 50 800 10 0 5 5 0 0\ncpu0 1 2 3\n")
    before = cpu_times(str(p))
    p.write_text("cpu  200 0 100 1600 20 0 10 70 0 0\n")
    after = cpu_times(str(p))
    assert before is not None and after is not None
    # deltas: 100 0 50 800 10 0 5 65 -> total 1030, steal 65
    assert steal_time_fraction(before, after) == pytest.approx(65 / 1030)
    assert steal_time_fraction(before, before) is None
    assert steal_time_fraction(None, after) is None
    assert cpu_times(str(tmp_path / "missing")) is None
    if os.path.exists("/proc/stat"):  # the real counters, across some CPU work
        start = rt_loop.cpu_times()
        assert start is not None and len(start) >= 8
        end = time.monotonic() + 0.1
        while time.monotonic() < end or rt_loop.cpu_times() == start:
            pass
        real = steal_time_fraction(start)
        assert real is not None and 0.0 <= real < 1.0


def _in_thread(fn):
    """Run ``fn`` in a fresh thread (its scheduling changes die with it); its result."""
    import threading

    out: list = []
    th = threading.Thread(target=lambda: out.append(fn()))
    th.start()
    th.join()
    return out[0]


def test_priority_budget_moves_the_thread_and_bounds_a_flood() -> None:
    """One message a ms keeps the thread one above the loops; a burst beyond the bucket
    moves it to the loops' own priority, counted, until tokens are back."""
    from common.realtime.rate_loop import PriorityBudget, io_priority

    assert io_priority(50) == 51 and io_priority(99) == 99

    def scenario() -> dict:
        b = PriorityBudget(10, rate_hz=1000.0, burst=5.0)
        t, seen = 1_000_000_000, {}

        def state() -> tuple:
            return (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, b.over,
                    b.high)

        for _ in range(50):  # genuine traffic: one message a ms
            t += 1_000_000
            b.charge(t)
        seen["steady"] = state()
        for _ in range(100):  # a flood, all at once: 4 tokens left, then over budget
            b.charge(t)
        seen["flood"] = state()
        b.charge(t + 10_000_000)  # quiet for 10 ms: the bucket is full again
        seen["after"] = state()
        return seen

    seen = _in_thread(scenario)
    assert [seen[k][2] for k in ("steady", "flood", "after")] == [0, 96, 96]
    if not seen["steady"][3]:
        pytest.skip("SCHED_FIFO not permitted here: counts checked, priorities not")
    assert seen["steady"][:2] == (os.SCHED_FIFO, 11)
    assert seen["flood"][:2] == (os.SCHED_FIFO, 10) and not seen["flood"][3]
    assert seen["after"][:2] == (os.SCHED_FIFO, 11) and seen["after"][3]


def test_the_loop_floor_counts_a_stall_as_catch_up_ticks() -> None:
    """The bare loop of ``bench net``'s loop floor, stopped for 0.2 s by SIGSTOP while it
    runs: the ticks it could not run on time are its missed ticks, each one with its own
    lateness, as the programs count theirs."""
    import json
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "common.bench.loop_floor", "--seconds",
                             "1.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None and "bare loop" in proc.stderr.readline()
        time.sleep(0.4)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.2)
        proc.send_signal(signal.SIGCONT)
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    figures = json.loads(out.strip().splitlines()[-1])
    # ~200 of the 1500 ticks (a few more if the machine stalled it as well)
    assert 0.12 <= figures["missed_frac"] <= 0.25
    assert 190_000 <= figures["lateness_max_us"] <= 400_000
    assert figures["lateness_p50_us"] < 1000 < figures["lateness_p99_us"]


def test_cpu_split_parts_add_up_to_the_loop_thread_and_the_process() -> None:
    """The runner's per-tick CPU split: the tick's steps, the finish work (physics and
    logs, run in the wait or, late, in the tick) and the rest of the wait (sleep calls
    and spin) add up to the loop thread's CPU clock; the other threads are the process's
    clock less the loop thread's. Figures of a made-up span of 1000 ticks, in ns."""
    from common.realtime.runner import CpuSplit

    cpu = CpuSplit()
    # 1000 ticks: steps 80 us each; finish 60 us (physics 40, logs 20) each, 900 of them
    # in the wait and 100 in the tick (a late tick); the wait 150 us each besides its
    # finish work; the process's other threads 70 us a tick
    cpu.tick_ns = 1000 * 80_000 + 100 * 60_000
    cpu.finish_in_tick_ns = 100 * 60_000
    cpu.physics_ns, cpu.logs_ns = 1000 * 40_000, 1000 * 20_000
    cpu.wait_ns = 1000 * 150_000 + 900 * 60_000
    cpu.thread_ns = cpu.tick_ns + cpu.wait_ns
    cpu.proc_ns = cpu.thread_ns + 1000 * 70_000
    split = cpu.per_tick_us(1000)
    assert split["steps"] == pytest.approx(80.0)
    assert split["physics"] == pytest.approx(40.0) and split["logs"] == pytest.approx(20.0)
    assert split["spin_sleep"] == pytest.approx(150.0)
    assert split["steps"] + split["physics"] + split["logs"] + split["spin_sleep"] == \
        pytest.approx(split["loop_thread"])
    assert split["other_threads"] == pytest.approx(70.0)
    assert split["process"] == pytest.approx(80 + 60 + 150 + 70)


def test_a_helper_that_takes_the_lock_runs_one_below_the_loop() -> None:
    """lock_holder_priority: one below the loop, never below the class's lowest; and
    promote_thread moves another thread (by its native id), or says it could not."""
    import threading

    from common.realtime.rate_loop import lock_holder_priority, promote_thread

    assert lock_holder_priority(50) == 49 and lock_holder_priority(1) == 1
    assert promote_thread(None, 10) is False
    go, seen = threading.Event(), []
    th = threading.Thread(target=lambda: (go.wait(5), seen.append(
        (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))))
    th.start()
    moved = promote_thread(th.native_id, lock_holder_priority(10))
    go.set()
    th.join()
    if not moved:
        pytest.skip("SCHED_FIFO not permitted here")
    assert seen == [(os.SCHED_FIFO, 9)]
