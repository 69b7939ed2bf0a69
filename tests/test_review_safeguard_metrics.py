"""The review's safe-mode, horizon-guard and playout figures (``common.review.safeguards``)
on hand-built topics: safe-mode spans, the slave's excursion from where it was held
(a distance worked out by hand), guard time (ticks counted by eye) and lock-step delays
from the channel's per-message decisions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.review import safeguards
from tests.synthetic_run import run, side

T = np.arange(11) * 0.1  # 0.0 .. 1.0 s


def msgs(*items: dict) -> list[tuple[int, dict]]:
    return [(i, m) for i, m in enumerate(items)]


def test_safe_intervals_pair_entries_with_the_next_exit() -> None:
    events = [{"t": 0.1, "mode": "normal"}, {"t": 0.2, "mode": "safe", "id": 1},
              {"t": 0.3, "mode": "safe", "id": 2},  # still safe: not a new span
              {"t": 0.4, "mode": "resuming"}, {"t": 0.5, "mode": "normal"},
              {"t": 0.7, "mode": "safe", "id": 3}]
    got = safeguards.safe_intervals(events, t_end=1.5)
    assert [(a, b, e["id"]) for a, b, e in got] == [(0.2, 0.4, 1), (0.7, 1.5, 3)]
    assert safeguards.safe_intervals([], 1.0) == []


def _run(master_topics: dict, slave_topics: dict, q_slave=None, n_master=None,
         tau_master=None, tables=None, dt: str = "0.1"):
    master = side(T, metadata={"dt": dt}, extra_topics=master_topics,
                  n=n_master if n_master is not None else np.zeros((11, 1)),
                  tau_cmd=tau_master if tau_master is not None else np.zeros((11, 2)))
    slave = side(T, extra_topics=slave_topics, tables=tables,
                 q=q_slave if q_slave is not None else np.zeros((11, 2)))
    return run(master, slave)


def test_nothing_without_safeguard_topics() -> None:
    assert safeguards.safeguard_metrics(_run({}, {}), (0.0, 1.0)) == {}


def test_safe_mode_spans_detection_and_slave_excursion() -> None:
    # the slave enters safe mode at 0.2 s held at q = (0.3, 0) (from the message, not
    # where the log has it on that tick) and drifts to (0.3, 0.4) at 0.4 s (distance
    # 0.4; 0.3 back at rest on ticks 2 and 5), then leaves at 0.5 s; it moves to (3, 4)
    # after leaving, which must not count
    q = np.zeros((11, 2))
    q[3] = [0.3, 0.0]
    q[4] = [0.3, 0.4]
    q[6:] = [3.0, 4.0]
    slave_topics = {"/slave/safety": msgs(
        {"t": 0.2, "mode": "safe", "silence_ms": 120.0, "q": [0.3, 0.0]},
        {"t": 0.5000004, "mode": "normal"},  # reported to the microsecond: 0.5
        {"t": 0.8, "mode": "safe", "silence_ms": 250.0, "q": [3.0, 4.0]})}
    master_topics = {"/master/safety": msgs({"t": 0.3000004, "mode": "safe",
                                             "silence_ms": 90.0})}  # 0.3 to the us
    got = safeguards.safeguard_metrics(_run(master_topics, slave_topics, q_slave=q),
                                       (0.0, 1.0))
    sm = got["safe_mode"]
    assert sm["slave"]["intervals"] == [[0.2, 0.5], [0.8, 1.0]]  # open span: run's end
    assert sm["slave"]["detect_ms_max"] == 250.0
    assert sm["slave"]["slave_excursion_max"] == pytest.approx(0.4)
    assert sm["master"] == {"intervals": [[0.3, 1.0]], "detect_ms_max": 90.0,
                            "slave_excursion_max": None}


def test_excursion_from_the_first_position_when_the_message_has_none() -> None:
    q = np.zeros((11, 2))
    q[2:5] = [[1.0, 1.0], [1.0, 2.0], [4.0, 5.0]]  # held at (1, 1): max distance 5
    slave_topics = {"/slave/safety": msgs({"t": 0.2, "mode": "safe", "silence_ms": 1.0},
                                          {"t": 0.4, "mode": "normal"})}
    got = safeguards.safeguard_metrics(_run({}, slave_topics, q_slave=q), (0.0, 1.0))
    assert got["safe_mode"]["slave"]["slave_excursion_max"] == pytest.approx(5.0)


def test_spans_outside_the_window_are_left_out() -> None:
    slave_topics = {"/slave/safety": msgs(
        {"t": 0.1, "mode": "safe", "silence_ms": 500.0}, {"t": 0.2, "mode": "normal"},
        {"t": 0.6, "mode": "safe", "silence_ms": 50.0}, {"t": 0.7, "mode": "normal"})}
    got = safeguards.safeguard_metrics(_run({}, slave_topics), (0.3, 0.6 - 5e-10))
    assert got["safe_mode"]["slave"]["intervals"] == [[0.6, 0.7]]  # within a nanosecond
    assert got["safe_mode"]["slave"]["detect_ms_max"] == 50.0
    got = safeguards.safeguard_metrics(_run({}, slave_topics), (0.2 + 5e-10, 0.5))
    assert got["safe_mode"]["slave"]["intervals"] == [[0.1, 0.2]]
    got = safeguards.safeguard_metrics(_run({}, slave_topics), (0.3, 0.5))
    assert got["safe_mode"]["slave"] == {"intervals": [], "detect_ms_max": None,
                                         "slave_excursion_max": None}


def test_a_span_between_ticks_adds_no_excursion() -> None:
    slave_topics = {"/slave/safety": msgs({"t": 0.21, "mode": "safe", "silence_ms": 1.0},
                                          {"t": 0.29, "mode": "normal"})}
    got = safeguards.safeguard_metrics(_run({}, slave_topics), (0.0, 1.0))
    assert got["safe_mode"]["slave"]["slave_excursion_max"] == 0.0
    # ... and the spans after it still count: held at 0, moved 1 rad at 0.6 s
    q = np.zeros((11, 2))
    q[6] = [0.0, 1.0]
    slave_topics["/slave/safety"] += msgs({"t": 0.5, "mode": "safe", "silence_ms": 1.0},
                                          {"t": 0.7, "mode": "normal"})
    got = safeguards.safeguard_metrics(_run({}, slave_topics, q_slave=q), (0.0, 1.0))
    assert got["safe_mode"]["slave"]["slave_excursion_max"] == pytest.approx(1.0)


def test_a_run_without_ticks_ends_an_open_span_at_zero() -> None:
    t = np.zeros(0)
    slave = side(t, extra_topics={"/slave/safety": msgs(
        {"t": -0.5, "mode": "safe", "silence_ms": 1.0})})
    got = safeguards.safeguard_metrics(run(side(t), slave), (-1.0, 1.0))
    assert got["safe_mode"]["slave"]["intervals"] == [[-0.5, 0.0]]
    assert got["tau_cmd_abs_max"] == {"master": [], "slave": []}


def test_guard_time_horizon_and_commanded_torque() -> None:
    # horizon 3 steps of 0.1 s; sample age n > 3 on ticks 4, 5, 9 (n == 3 is within it)
    n = np.array([0, 1, 2, 3, 4, 5, 3, 2, 1, 7, 0], dtype=float)[:, None]
    tau = np.zeros((11, 2))
    tau[2] = [-4.0, 1.0]
    tau[9] = [9.0, -2.5]
    master_topics = {"/master/safeguards": msgs({"guard_horizon_steps": 99},
                                                {"guard_horizon_steps": 3})}
    got = safeguards.safeguard_metrics(_run(master_topics, {}, n_master=n, tau_master=tau),
                                       (0.0, 1.0))
    assert got["guard"]["master"]["active_s"] == pytest.approx(0.3)
    assert got["guard"]["master"]["horizon_ms"] == pytest.approx(300.0)
    assert got["guard"]["slave"] == {"active_s": 0.0, "horizon_ms": None}
    assert got["tau_cmd_abs_max"]["master"] == [9.0, 2.5]
    got = safeguards.safeguard_metrics(_run(master_topics, {}, n_master=n, tau_master=tau),
                                       (0.0, 0.8))
    assert got["guard"]["master"]["active_s"] == pytest.approx(0.2)
    assert got["tau_cmd_abs_max"]["master"] == [4.0, 1.0]
    got = safeguards.safeguard_metrics(_run(master_topics, {}, n_master=n, tau_master=tau),
                                       (0.45, 1.0))
    assert got["guard"]["master"]["active_s"] == pytest.approx(0.2)  # ticks 5 and 9
    empty = safeguards.safeguard_metrics(_run(master_topics, {}), (5.0, 6.0))
    assert empty["tau_cmd_abs_max"]["master"] == []


def test_the_tick_defaults_to_a_millisecond() -> None:
    master = side(T, extra_topics={"/master/safeguards": msgs({"guard_horizon_steps": 0})},
                  n=np.ones((11, 1)))
    got = safeguards.safeguard_metrics(run(master, side(T)), (0.0, 1.0))
    assert got["guard"]["master"]["active_s"] == pytest.approx(11 * 0.001)


def test_playout_from_the_summary_or_the_last_playout_message() -> None:
    master_topics = {"/master/safeguards": msgs({"playout_mode": "fixed", "t_v_ms": 600.0,
                                                 "late_for_playout": 4})}
    slave_topics = {"/slave/playout": msgs(
        {"mode": "fixed", "t_v_ms": 500.0, "late_for_playout": 0},
        {"mode": "fixed", "t_v_ms": 510.0, "late_for_playout": 1},
        {"mode": "adaptive", "t_v_ms": 530.0, "late_for_playout": 2})}
    got = safeguards.safeguard_metrics(_run(master_topics, slave_topics), (0.0, 1.0))
    assert got["playout"]["master"] == {"mode": "fixed", "t_v_ms": 600.0,
                                        "late_for_playout": 4}
    assert got["playout"]["slave"] == {"mode": "adaptive", "t_v_ms": 530.0,
                                       "late_for_playout": 2}
    only_safety = safeguards.safeguard_metrics(
        _run({"/master/safety": msgs({"t": 0.0, "mode": "normal"})}, {}), (0.0, 1.0))
    assert only_safety["playout"]["slave"] == {"mode": "off", "t_v_ms": 0.0,
                                               "late_for_playout": 0}


def test_lockstep_delays_from_the_channel_decisions() -> None:
    # one decision per tick of dt = 0.1 s, in ticks; -1: never delivered (left out)
    master_topics = {"/master/safeguards": msgs({"delays_ticks": [5, 0, 6, -1, 7, 9]})}
    got = safeguards.safeguard_metrics(_run(master_topics, {}), (0.1, 0.4 + 5e-10))
    # ticks 0.1 .. 0.4: 0, 6, (-1), 7 -> delays 0, 0.6, 0.7 s; the master receives s2m
    d = got["delay_s2m"]
    assert d["n"] == 3 and d["max"] == pytest.approx(0.7)
    assert d["mean"] == pytest.approx(1.3 / 3)
    d = safeguards.safeguard_metrics(_run(master_topics, {}), (0.1 + 5e-10, 0.4))["delay_s2m"]
    assert d["n"] == 3  # both ends within a nanosecond
    assert "delay_m2s" not in got


def test_receivers_that_measured_their_delays_keep_them() -> None:
    slave_topics = {"/slave/safeguards": msgs({"delays_ticks": [5, 5]})}
    tables = {"/slave/rx": {"t": np.zeros(0)}}
    got = safeguards.safeguard_metrics(_run({}, slave_topics, tables=tables), (0.0, 1.0))
    assert "delay_m2s" not in got
    got = safeguards.safeguard_metrics(_run({}, slave_topics), (0.0, 1.0))
    assert got["delay_m2s"]["p50"] == pytest.approx(0.5)
    assert not math.isnan(got["delay_m2s"]["p99"])
