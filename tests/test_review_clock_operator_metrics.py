"""The review's clock and operator figures (``common.review.clocks``,
``common.review.operator``) on hand-built end-of-run messages; every expected value is
worked out by hand in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import RunError
from common.review import clocks, operator
from tests.synthetic_run import bound_at, run, side

T = np.arange(6) * 0.1


def test_longest_stretch_of_bad_samples() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    bad = np.array([True, True, False, True, True, True, False])
    assert clocks.longest_stretch(t, bad) == 2.0  # 3 .. 5, first to last
    assert clocks.longest_stretch(t, np.zeros(7, dtype=bool)) == 0.0
    assert clocks.longest_stretch(t[:1], np.array([True])) == 0.0


def test_the_tick_from_the_metadata() -> None:
    assert clocks._dt(run(side(T, metadata={"dt": "0.002"}), side(T))) == 0.002
    assert clocks._dt(run(side(T, metadata={"dt": "fast"}), side(T))) == 0.001
    assert clocks._dt(run(side(T), side(T))) == 0.001


def clock_msg(**over) -> dict:
    # offsets estimated at 0.0, 0.1, 0.2, 0.3 s: errors 1, 3, -2, 5 microseconds
    msg = {"rec_t": [0.0, 0.1, 0.2, 0.3], "offset_est_ns": [6000, 8000, 3000, 10000],
           "offset_true_ns": [5000, 5000, 5000, 5000], "sync": True,
           "filter": {"resets": 2, "n_inconsistent": 1, "n_rtt": 4, "n_deviation": 0,
                      "reply_auth": 3, "reply_replay": 1},
           "rate_est_ppm": [10.0, 12.5], "rate_true_ppm": [12.0],
           "steps_s": [1.5], "held": 3, "dropped_pre_step": 2, "untrusted_ticks": 250,
           "trusted": [1.0, 0.0, 0.0, 1.0], "mode": "emulated",
           "err_t": [0.0, 0.1, 0.2, 0.3, 0.4], "err_ns": [-500, 2_000_000, 1_500_000,
                                                        -3_000_000, 100]}
    msg.update(over)
    return msg


def clock_run(master_msg=None, slave_msg=None, dt="0.001"):
    m = {"/master/clock": [(0, {"rec_t": []}), (1, master_msg)]} if master_msg else {}
    s = {"/slave/clock": [(0, slave_msg)]} if slave_msg else {}
    return run(side(T, metadata={"dt": dt}, extra_topics=m), side(T, extra_topics=s))


def test_clock_figures_of_one_side() -> None:
    got = clocks.clock_metrics(clock_run(master_msg=clock_msg()), (0.0, 1.0))
    c = got["clock"]["master"]
    assert set(got["clock"]) == {"master"}
    assert c["sync"] is True
    assert c["offset_err_max_s"] == pytest.approx(5e-6)
    assert c["offset_err_p99_s"] == pytest.approx((3 + 0.97 * 2) * 1e-6)  # rank 2.97
    assert c["rate_est_ppm"] == 12.5 and c["rate_true_ppm"] == 12.0  # the last ones
    assert c["resets"] == 2 and c["steps_s"] == [1.5]
    assert c["held"] == 5  # held 3 + 2 sent before the step
    assert c["untrusted_s"] == pytest.approx(0.25)
    assert c["untrusted_samples"] == 2
    assert c["rejected"] == {"inconsistent": 1, "rtt": 4, "deviation": 0}
    assert c["replies_rejected"] == {"auth": 3, "replay": 1, "malformed": 0}
    # the master receives s2m: errors -0.5 us, 2, 1.5, -3 ms, 0.1 us
    d = got["delay_meas_err"]["s2m"]
    assert d["p50"] == pytest.approx(0.1e-6)  # sorted: -3 ms, -0.5 us, 0.1 us, ...
    assert d["max"] == pytest.approx(3e-3)
    assert d["p99"] == pytest.approx((2 + 0.96 * 1) * 1e-3)  # |e| sorted: rank 3.96
    assert d["n"] == 5
    # more than one tick (1 ms) wrong on 0.1 .. 0.3 s: 0.2 s in a row
    assert d["over_tick_s"] == pytest.approx(0.2)


def test_clock_figures_in_a_window() -> None:
    lo, hi = bound_at(0.1, "lo"), bound_at(0.2, "hi")  # ticks 0.1 and 0.2 exactly
    got = clocks.clock_metrics(clock_run(slave_msg=clock_msg()), (lo, hi))
    c = got["clock"]["slave"]
    assert c["offset_err_max_s"] == pytest.approx(3e-6)
    assert c["untrusted_samples"] == 2
    d = got["delay_meas_err"]["m2s"]
    assert d["n"] == 2 and d["p50"] == pytest.approx(1.75e-3)
    assert d["over_tick_s"] == pytest.approx(0.1)
    later = clocks.clock_metrics(clock_run(slave_msg=clock_msg()), (0.15, 0.25))
    assert later["clock"]["slave"]["offset_err_max_s"] == pytest.approx(2e-6)
    assert later["delay_meas_err"]["m2s"]["n"] == 1


def test_clock_figures_with_the_tick_of_the_run() -> None:
    # with 2.5 ms ticks only the 3 ms error exceeds one tick: no stretch longer than 0;
    # with 1.4 ms ticks 2, 1.5 and 3 ms all do: 0.1 .. 0.3 s
    got = clocks.clock_metrics(clock_run(master_msg=clock_msg(), dt="0.0025"), (0.0, 1.0))
    assert got["delay_meas_err"]["s2m"]["over_tick_s"] == 0.0
    got = clocks.clock_metrics(clock_run(master_msg=clock_msg(), dt="0.0014"), (0.0, 1.0))
    assert got["delay_meas_err"]["s2m"]["over_tick_s"] == pytest.approx(0.2)


def test_an_error_of_exactly_one_tick_is_not_over_a_tick() -> None:
    # 2 ms ticks; errors 2, 2 (exactly one tick: not over it) and 2.5 ms at 0, 0.1, 0.2 s:
    # only the last exceeds a tick, a stretch of one sample (0 s); 2.0000001 ms would make
    # it 0.2 s (2_000_000 ns x 1e-9 is 0.002 exactly in binary64)
    msg = clock_msg(err_t=[0.0, 0.1, 0.2], err_ns=[2_000_000, -2_000_000, 2_500_000])
    got = clocks.clock_metrics(clock_run(master_msg=msg, dt="0.002"), (0.0, 1.0))
    assert got["delay_meas_err"]["s2m"]["over_tick_s"] == 0.0
    msg = clock_msg(err_t=[0.0, 0.1, 0.2], err_ns=[2_000_001, -2_000_001, 2_500_000])
    got = clocks.clock_metrics(clock_run(master_msg=msg, dt="0.002"), (0.0, 1.0))
    assert got["delay_meas_err"]["s2m"]["over_tick_s"] == pytest.approx(0.2)


@pytest.mark.parametrize(("over", "role", "lengths"), [
    # a list missing beside full ones: the writers append to a group's lists together
    ({"rec_t": None}, "master", "rec_t 0, offset_est_ns 4, offset_true_ns 4"),
    ({"offset_est_ns": None}, "slave", "rec_t 4, offset_est_ns 0, offset_true_ns 4"),
    ({"offset_true_ns": [1.0]}, "master", "rec_t 4, offset_est_ns 4, offset_true_ns 1"),
    ({"rec_t": 0.5}, "slave", "rec_t not a list, offset_est_ns 4, offset_true_ns 4"),
    ({"err_t": None}, "master", "err_t 0, err_ns 5"),
    ({"err_ns": [1, 2, 3]}, "slave", "err_t 5, err_ns 3"),
    ({"trusted": [1.0]}, "master", "rec_t 4, trusted 1"),
])
def test_a_damaged_clock_message_is_named_in_one_line(over, role, lengths) -> None:
    msg = clock_msg()
    for key, value in over.items():
        if value is None:
            del msg[key]
        else:
            msg[key] = value
    keys = lengths.replace(" not a list", "").split(", ")
    names = ", ".join(k.split(" ")[0] for k in keys)
    runs = clock_run(master_msg=msg) if role == "master" else clock_run(slave_msg=msg)
    with pytest.raises(RunError) as err:
        clocks.clock_metrics(runs, (0.0, 1.0))
    assert str(err.value) == (
        f"{role}.mcap: /{role}/clock: the lists {names} must be lists of numbers of one "
        f"length, one entry per sample ({lengths})")


def test_a_clock_message_without_samples() -> None:
    msg = {"sync": False, "mode": "emulated"}
    got = clocks.clock_metrics(clock_run(master_msg=msg), (0.0, 1.0))
    c = got["clock"]["master"]
    assert c["sync"] is False
    assert math.isnan(c["offset_err_max_s"]) and math.isnan(c["offset_err_p99_s"])
    assert math.isnan(c["rate_est_ppm"]) and math.isnan(c["rate_true_ppm"])
    assert c["resets"] == 0 and c["held"] == 0 and c["untrusted_s"] == 0.0
    assert c["untrusted_samples"] == 0 and c["steps_s"] == []
    assert c["rejected"] == {"inconsistent": 0, "rtt": 0, "deviation": 0}
    assert c["replies_rejected"] == {"auth": 0, "replay": 0, "malformed": 0}
    d = got["delay_meas_err"]["s2m"]  # emulated: reported, though empty
    assert d["n"] == 0 and d["over_tick_s"] == 0.0
    assert all(math.isnan(d[k]) for k in ("p50", "p99", "max"))


def test_hosts_own_clocks_have_no_delay_truth() -> None:
    msg = clock_msg(err_t=[], err_ns=[], mode="realtime")
    got = clocks.clock_metrics(clock_run(master_msg=msg, slave_msg=msg), (0.0, 1.0))
    assert set(got["clock"]) == {"master", "slave"}
    assert "delay_meas_err" not in got
    assert clocks.clock_metrics(clock_run(), (0.0, 1.0)) == {}


def test_clock_invalid_reasons_above_one_second() -> None:
    assert clocks.MAX_OVER_TICK_S == 1.0
    ok = {"delay_meas_err": {"m2s": {"over_tick_s": 1.0}, "s2m": {}}}
    assert clocks.clock_invalid_reasons(ok) == []
    bad = {"delay_meas_err": {"s2m": {"over_tick_s": 2.5}}}
    assert clocks.clock_invalid_reasons(bad, dt=0.0005) == [
        "delay s2m measured more than one tick (0.5 ms) wrong for 2.5 s in a row (> 1 s): "
        "clocks not synchronized"]
    assert clocks.clock_invalid_reasons(bad)[0].startswith(
        "delay s2m measured more than one tick (1 ms)")
    assert clocks.clock_invalid_reasons({}) == []
    both = {"delay_meas_err": {"m2s": {"over_tick_s": 1.5}, "s2m": {"n": 3}}}
    got = clocks.clock_invalid_reasons(both)  # s2m has no stretch figure: not a reason
    assert len(got) == 1 and got[0].startswith("delay m2s measured")


def test_untrusted_samples_need_the_trusted_flags() -> None:
    msg = clock_msg()
    del msg["trusted"]
    got = clocks.clock_metrics(clock_run(master_msg=msg), (0.0, 1.0))
    assert got["clock"]["master"]["untrusted_samples"] == 0


# -- operator --------------------------------------------------------------------------


def op_run(inputs=(), status=()):
    topics = {}
    if inputs:
        topics[operator.INPUT_TOPIC] = list(enumerate(inputs))
    if status:
        topics[operator.STATUS_TOPIC] = list(enumerate(status))
    return run(side(T, extra_topics=topics), side(T))


INPUTS = [{"t": 0.0, "source": "hand", "latency_ms": 0.4},
          {"t": 0.1, "source": "hand", "latency_ms": 0.2},
          {"t": 0.2, "source": "keys", "latency_ms": 0.9},
          {"t": 0.5, "source": "hand", "latency_ms": 5.0}]


def test_operator_inputs_and_latency_in_the_window() -> None:
    got = operator.operator_metrics(op_run(INPUTS), (bound_at(0.0, "lo"), 0.3))["operator"]
    assert got["inputs"] == {"hand": 2, "keys": 1}
    assert got["latency_ms"]["n"] == 3
    assert got["latency_ms"]["p50"] == pytest.approx(0.4)
    assert got["latency_ms"]["max"] == pytest.approx(0.9)
    assert "accepted" not in got
    end = operator.operator_metrics(op_run(INPUTS), (0.45, bound_at(0.5, "hi")))["operator"]
    assert end["inputs"] == {"hand": 1} and end["latency_ms"]["mean"] == 5.0
    none = operator.operator_metrics(op_run(INPUTS), (0.6, 0.7))["operator"]
    assert none["inputs"] == {} and none["latency_ms"]["n"] == 0


def test_operator_counters_from_the_latest_status() -> None:
    status = [{"t": 2.0, "accepted": 40, "superseded": 3, "rejected": {"malformed": 1}},
              {"t": 1.0, "accepted": 20, "superseded": 1, "rejected": {}}]
    got = operator.operator_metrics(op_run(status=status), (0.0, 1.0))["operator"]
    assert got["accepted"] == 40 and got["superseded"] == 3
    assert got["rejected"] == {"malformed": 1}
    assert got["inputs"] == {}
    old = [{"t": 1.0, "accepted": 5, "rejected": {"too_frequent": 2}}]
    got = operator.operator_metrics(op_run(status=old), (0.0, 1.0))["operator"]
    assert got["superseded"] == 0  # a status from before the counter existed


def test_no_operator_topics() -> None:
    assert operator.operator_metrics(op_run(), (0.0, 1.0)) == {}
    assert operator.INPUT_TOPIC == "/operator/input"
    assert operator.STATUS_TOPIC == "/operator/status"


def _rt_clock(t0_ns: int, period_ns: int) -> list[tuple[int, dict]]:
    return [(0, {"t": 0.0, "mode": "realtime-emulated", "tick0_true_ns": t0_ns,
                 "tick_period_true_ns": period_ns})]


def test_real_time_sides_on_emulated_clocks_pair_by_true_time() -> None:
    """Master 80 ppm fast, slave 40 ppm slow, the slave's loop started 3 ms (true)
    after the master's, both for 20 s. Each side's q is a function of the true time
    (sin 2 pi 0.5 tau), so the slave's q paired with the master's tick i must be
    sin(2 pi 0.5 tau_m(i)), tau_m(i) = i P_m: that is what pairing by true time gives (to
    the linear interpolation's error, (2 pi 0.5)^2 / 8 * (1 ms)^2 = 1.2e-6), while
    pairing tick i with tick i is off by 120 ppm x 20 s + 3 ms = 5.4 ms of motion
    (up to 2 pi 0.5 x 5.4e-3 = 0.017)."""
    from common.review.run_data import align_slave, pairing_times

    k = np.arange(20_000)
    p_m = round(1e6 / (1 + 80e-6))
    p_s = round(1e6 / (1 - 40e-6))
    tau_m = k * p_m * 1e-9
    tau_s = 3e-3 + k * p_s * 1e-9
    w = 2 * math.pi * 0.5
    m = side(k * 1e-3, q=np.column_stack([np.sin(w * tau_m)] * 2),
             extra_topics={"/master/clock": _rt_clock(1_000_000_000, p_m)})
    s = side(k * 1e-3, q=np.column_stack([np.sin(w * tau_s)] * 2),
             extra_topics={"/slave/clock": _rt_clock(1_003_000_000, p_s)})
    m_t, s_t = pairing_times(m, s)
    assert m_t[-1] == pytest.approx(tau_m[-1], abs=1e-12)
    assert s_t[0] == pytest.approx(3e-3, abs=1e-12)
    paired = align_slave(m, s)["q"][:, 0]
    inside = tau_m >= tau_s[0]  # before the slave's first tick: its first value held
    assert np.max(np.abs(paired[inside] - np.sin(w * tau_m[inside]))) < 2e-6
    naive = np.max(np.abs(s["q"][:, 0] - np.sin(w * tau_m)))
    assert naive > 0.01  # what pairing by tick count would have reviewed
    # the lock-step engine and the host's clock: tick k with tick k, the arrays as they are
    for over in ({"mode": "lockstep-emulated"}, {"mode": "realtime"},
                 {"tick_period_true_ns": 0}, {"tick0_true_ns": "soon"}):
        msg = {**_rt_clock(1_003_000_000, p_s)[0][1], **over}
        s2 = side(k * 1e-3, q=s["q"], extra_topics={"/slave/clock": [(0, msg)]})
        assert align_slave(m, s2)["q"] is s2["q"], over
