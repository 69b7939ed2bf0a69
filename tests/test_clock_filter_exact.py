"""The clock filter (``common.control.clock_filter``) at its edges, exchange by exchange.

Exchanges are built exactly (integer nanoseconds, a symmetric path of an even round
trip: NTP's offset theta is then the server's offset exactly), most of them at the
instant of the window's newest exchange, where the rate's slack term of the deviation
tolerance is zero: every threshold of docs/clocks.md (round trip ``min + max(min,
200 us)``, deviation ``max(500 us, 6 sigma)``, a pending deviation held over 1 ms, a
jump of more than 5 ms confirmed by three exchanges, a rate fitted over 1 s once its
standard error is at most 50 ppm) is tried one nanosecond on each side. The fit is
checked against an independent weighted least-squares fit (numpy's ``polyfit`` with
weights ``1 / (q + 20 us)^2``, q the round trip above the window's smallest) and its
slope's standard error against ``polyfit``'s unscaled covariance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control import clock_filter
from common.control.clock_filter import SkewFilter, StepWatch, SyncSchedule

US, MS, S = 1_000, 1_000_000, 1_000_000_000
T0 = 1_700_000_000 * S
SERVER_NS = 10 * US  # the server's time between receiving and replying


def ex(t1: int, offset: int = 0, rtt: int = 100 * US) -> tuple[int, int, int, int]:
    """An exchange sent at client time ``t1`` to a server ``offset`` ns ahead, over a
    symmetric path of round trip ``rtt``: theta = offset (- 1/2 for an odd rtt)."""
    t2 = t1 + rtt // 2 + offset
    t3 = t2 + SERVER_NS
    return t1, t2, t3, t1 + rtt + SERVER_NS


def midpoint(t1: int, rtt: int = 100 * US) -> int:
    return t1 + (rtt + SERVER_NS) // 2


def flat(n: int, gap: int = S, **kw) -> tuple[SkewFilter, int]:
    """A filter fed ``n`` exchanges ``gap`` apart of a server at offset 0 (rate 0):
    a = b = sigma = 0 exactly. Returns it and the newest exchange's t1."""
    f = SkewFilter(**kw)
    for k in range(n):
        assert f.add(*ex(T0 + k * gap)) == "ok"
    return f, T0 + (n - 1) * gap


def reference_fit(window: list[tuple[int, float, int]]) -> tuple[float, float]:
    """Weighted least-squares line (a at the newest midpoint, slope b) by numpy."""
    tm = np.array([s[0] for s in window], dtype=float)
    theta = np.array([s[1] for s in window])
    rtt = np.array([s[2] for s in window], dtype=float)
    w = 1.0 / (rtt - rtt.min() + 20 * US) ** 2
    b, a = np.polyfit(tm - tm[-1], theta, 1, w=np.sqrt(w))
    return float(a), float(b)


# -- the documented defaults, one nanosecond on each side -------------------------------

def test_the_window_holds_the_newest_16_and_at_least_2() -> None:
    f, _ = flat(20)
    assert f.n == 16
    g, _ = flat(5, window=0)  # at least two
    assert g.n == 2


def test_round_trip_limits() -> None:
    # one second at most (inconsistent beyond), zero allowed
    assert SkewFilter().add(*ex(T0, rtt=1 * S)) == "ok"
    assert SkewFilter().add(*ex(T0, rtt=1 * S + 1)) == "inconsistent"
    assert SkewFilter().add(T0, T0 + 5, T0 + 5, T0) == "ok"  # t4 = t1, t3 = t2
    # three 100 us exchanges in the window: limit 100 + max(100, 200) = 300 us
    f, last = flat(3)
    assert f.add(*ex(last, rtt=300 * US + 1)) == "rtt"
    assert f.add(*ex(last, rtt=300 * US)) == "ok"
    assert f.counts == {"ok": 4, "inconsistent": 0, "rtt": 1, "deviation": 0, "reset": 0}
    # two in the window: no round-trip test yet
    g, last = flat(2)
    assert g.add(*ex(last, rtt=900 * US)) == "ok"


def test_a_streak_limit_of_one_accepts_a_high_round_trip_at_once() -> None:
    f, last = flat(4, rtt_streak_limit=0)  # at least one
    assert f.add(*ex(last, rtt=900 * US)) == "ok"
    g, last = flat(4, rtt_streak_limit=2)
    assert [g.add(*ex(last, rtt=900 * US)) for _ in range(2)] == ["rtt", "ok"]


@pytest.mark.parametrize(("dev", "verdict"), [(500 * US, "ok"), (500 * US + 1, "deviation")])
def test_deviation_tolerance_is_500_us_with_no_spread(dev: int, verdict: str) -> None:
    f, last = flat(5)
    assert f.add(*ex(last, offset=dev)) == verdict


@pytest.mark.parametrize(("dev", "trusted"), [(1 * MS, True), (1 * MS + 1, False)])
def test_a_pending_deviation_over_1_ms_holds_the_estimate(dev: int, trusted: bool) -> None:
    f, last = flat(5)
    assert f.add(*ex(last, offset=dev)) == "deviation"
    assert f.trusted is trusted


def test_min_trusted_three_exchanges_and_at_least_one() -> None:
    f = SkewFilter()
    seen = []
    for k in range(4):
        f.add(*ex(T0 + k * S))
        seen.append(f.trusted)
    assert seen == [False, False, True, True]
    g = SkewFilter(min_trusted=0)
    g.add(*ex(T0))
    assert g.trusted


@pytest.mark.parametrize(("jump", "verdicts", "resets"), [
    (5 * MS, ["deviation", "deviation", "ok"], 0),  # 5 ms exactly: joins the window
    (5 * MS + 1, ["deviation", "deviation", "reset"], 1),  # beyond: a jump, reset
])
def test_three_exchanges_confirm_and_5_ms_tells_a_jump(jump, verdicts, resets) -> None:
    f, last = flat(5)
    assert [f.add(*ex(last, offset=jump)) for _ in range(3)] == verdicts
    assert f.resets == resets and f.trusted


def test_a_jump_confirm_of_one_resets_at_once() -> None:
    f, last = flat(5, jump_confirm=0)  # at least one
    assert f.add(*ex(last, offset=10 * MS)) == "reset"


# -- after a join, a reset or a new pending jump ----------------------------------------

def test_pending_deviations_the_same_jump_within_the_tolerance() -> None:
    """At the newest exchange's instant the tolerance is 500 us exactly: 0.6 ms then
    1.1 ms off are 0.5 ms apart, the same jump; a third at 1.1 ms confirms it and, under
    5 ms, the three join the window. A deviation right after is pending again."""
    f, last = flat(5)
    got = [f.add(*ex(last, offset=o)) for o in (600 * US, 1100 * US, 1100 * US)]
    assert got == ["deviation", "deviation", "ok"] and f.resets == 0 and f.n == 8
    assert f.add(*ex(last, offset=20 * MS)) == "deviation" and not f.trusted
    g, last = flat(5)
    got = [g.add(*ex(last, offset=o)) for o in (600 * US, 1100 * US + 2, 1100 * US + 2)]
    assert got == ["deviation"] * 3  # 0.5 ms + 2 ns apart: not the same, start again


def test_a_pending_jump_follows_the_fitted_rate() -> None:
    """A server 1000 ppm fast, exchanges 1 s apart: the rate is fitted, and three
    exchanges 20 ms above the line are one jump although each is 1 ms above the one
    before (the rate times a second; the tolerance is only 0.5 ms plus 20 ppm of slack
    per second since the newest accepted exchange). Then 20 ms and 40 ms are two jumps:
    the second starts the count again. A deviation right after a reset is pending."""
    rate = 1000e-6

    def at(k: int, jump: int = 0) -> tuple[int, int, int, int]:
        t1 = T0 + k * S
        return ex(t1, offset=round(rate * (midpoint(t1) - T0)) + jump)

    f = SkewFilter()
    assert [f.add(*at(k)) for k in range(6)] == ["ok"] * 6
    assert f.rate_fitted and f.rate_ppm == pytest.approx(1000.0, abs=0.01)
    assert [f.add(*at(k, 20 * MS)) for k in range(6, 9)] == \
        ["deviation", "deviation", "reset"]
    assert f.offset_at(midpoint(T0 + 8 * S)) == pytest.approx(
        rate * (midpoint(T0 + 8 * S) - T0) + 20 * MS, abs=2)
    assert f.add(*at(9, 60 * MS)) == "deviation"  # pending right after the reset
    g = SkewFilter()
    for k in range(6):
        g.add(*at(k))
    got = [g.add(*at(6, 20 * MS))] + [g.add(*at(k, 40 * MS)) for k in range(7, 10)]
    assert got == ["deviation", "deviation", "deviation", "reset"] and g.resets == 1
    # a second jump: the resets add up
    assert [g.add(*at(k, 80 * MS)) for k in range(10, 13)][-1] == "reset"
    assert g.resets == 2 and g.counts["reset"] == 2 and g.counts["deviation"] == 5


# -- the fit -----------------------------------------------------------------------------

def test_the_rate_needs_a_window_of_1_s_and_three_exchanges() -> None:
    rate = 50e-6

    def feed(times: list[int]) -> SkewFilter:
        f = SkewFilter()
        for t1 in times:
            f.add(*ex(t1, offset=round(rate * (midpoint(t1) - T0))))
        return f

    f = feed([T0, T0 + S // 2, T0 + S])  # spans 1 s exactly
    assert f.rate_fitted and f.rate_ppm == pytest.approx(50.0, abs=0.1)
    # 0.9 s: clean enough (standard error 3e-5) but too short; no rate, 0
    f = feed([T0, T0 + 450 * MS, T0 + 900 * MS])
    assert not f.rate_fitted and f.rate_ppm == 0.0
    f = feed([T0, T0 + 3 * S])  # two exchanges: no standard error, no rate
    assert not f.rate_fitted and f.rate_ppm == 0.0


def test_exchanges_at_one_instant_give_no_rate() -> None:
    f = SkewFilter(min_span_ns=0)
    for _ in range(4):
        assert f.add(*ex(T0)) == "ok"
    assert not f.rate_fitted and f.rate_ppm == 0.0 and f.offset_at(T0) == 0.0


@pytest.mark.parametrize(("above", "fitted"), [(False, True), (True, False)])
def test_a_rate_is_used_at_a_standard_error_of_50_ppm_exactly(monkeypatch, above: bool,
                                                              fitted: bool) -> None:
    limit = clock_filter.MAX_RATE_UNCERTAINTY
    err = math.nextafter(limit, 1.0) if above else limit
    monkeypatch.setattr(SkewFilter, "_rate_uncertainty", staticmethod(lambda *a: err))
    f, _ = flat(3)
    assert f.rate_fitted is fitted


def test_the_fit_is_the_weighted_least_squares_line() -> None:
    """Round trips 100-250 us, offsets on a 80 ppm line plus up to +-60 us of scatter,
    exchanges 0.5 s apart, a window of 8: after each one the line (a, b) is numpy's
    weighted fit of the window once it spans 1 s and the slope's standard error (from
    numpy's covariance) is at most 50 ppm, else the weighted mean with the last rate;
    the weights handed to the slope's standard error are 1 / (q + 20 us)^2, and sigma
    is 1.4826 times the (upper) median absolute residual."""
    rate = 80e-6
    excess = [0, 30, 150, 10, 80, 0, 120, 40, 60, 20, 0, 90, 150, 30, 0, 70, 10, 0]
    scatter = [0, 40, -60, 25, -10, 55, -35, 0, 15, -50, 60, -20, 5, -45, 10, -5, 30, 0]
    seen: list[list[float]] = []
    plain = SkewFilter._rate_uncertainty

    def spy(ws, xs, ys, b, mx, my):
        seen.append(list(ws))
        return plain(ws, xs, ys, b, mx, my)

    f = SkewFilter(window=8)
    f._rate_uncertainty = spy  # type: ignore[method-assign]
    window: list[tuple[int, float, int]] = []
    b_ref, fitted = 0.0, 0
    for k, (q, e) in enumerate(zip(excess, scatter, strict=True)):
        rtt = 100 * US + q * US
        t1 = T0 + k * S // 2
        tm = midpoint(t1, rtt)
        assert f.add(*ex(t1, offset=round(rate * (tm - T0)) + e * US, rtt=rtt)) == "ok"
        window = (window + [(tm, float(round(rate * (tm - T0)) + e * US), rtt)])[-8:]
        x = np.array([s[0] - tm for s in window], dtype=float)
        y = np.array([s[1] for s in window])
        lo = min(s[2] for s in window)
        w = np.array([1.0 / (s[2] - lo + 20 * US) ** 2 for s in window])
        if len(window) >= 3 and window[-1][0] - window[0][0] >= S:
            assert seen[-1] == pytest.approx(list(w), rel=1e-12)
            a_fit, b_fit = reference_fit(window)
            (_, _), cov = np.polyfit(x, y, 1, w=np.sqrt(w), cov="unscaled")
            chi2 = float(np.sum(w * (y - (a_fit + b_fit * x)) ** 2)) / (len(window) - 2)
            if math.sqrt(max(1.0, chi2) * cov[0, 0]) <= 50e-6:
                a_ref, b_ref = a_fit, b_fit
                fitted += 1
            else:  # too scattered: the last rate kept
                a_ref = float(np.sum(w * (y - b_ref * x)) / np.sum(w))
        else:
            a_ref = float(np.sum(w * (y - b_ref * x)) / np.sum(w))
        assert f.b == pytest.approx(b_ref, rel=1e-6, abs=1e-15)
        assert f.a == pytest.approx(a_ref, abs=0.05)  # ns
        res = np.sort(np.abs(y - (a_ref + b_ref * x)))
        sigma = 1.4826 * res[len(res) // 2] if len(res) > 2 else 0.0
        assert f.sigma == pytest.approx(sigma, abs=0.1)
    # 60 us of scatter over the 3.5 s window: within 20 ppm of the truth
    assert f.rate_fitted and fitted >= 5 and f.rate_ppm == pytest.approx(80.0, abs=20.0)


def test_six_sigma_of_a_scattered_window() -> None:
    """Offsets alternating +-150 us about a 200 ppm line: sigma (reference fit) is about
    220 us, so 6 sigma (about 1.3 ms) is the tolerance; at the newest exchange's instant
    6.5 sigma off is a deviation and 5.5 sigma is not."""
    rate = 200e-6
    window = []
    f = SkewFilter()
    for k in range(10):
        t1 = T0 + k * S
        tm = midpoint(t1)
        theta = round(rate * (tm - T0)) + (150 * US if k % 2 else -150 * US)
        assert f.add(*ex(t1, offset=theta)) == "ok"
        window.append((tm, float(theta), 100 * US))
    a, b = reference_fit(window)
    x = np.array([s[0] - window[-1][0] for s in window], dtype=float)
    res = np.sort(np.abs(np.array([s[1] for s in window]) - (a + b * x)))
    sigma = 1.4826 * res[5]
    assert 6 * sigma > 1 * MS and f.rate_fitted
    last = T0 + 9 * S
    for k, verdict in ((6.5, "deviation"), (5.5, "ok")):
        g = SkewFilter()
        for s in window:
            g.add(*ex(s[0] - (100 * US + SERVER_NS) // 2, offset=int(s[1])))
        assert g.add(*ex(last, offset=round(a + k * sigma))) == verdict, k


def test_the_spread_of_fewer_than_three_exchanges_is_zero() -> None:
    """Two exchanges 2 ms apart in offset (the second within the unfitted tolerance of
    0.5 ms + 2000 ppm x 1 s): the line is their mean and sigma stays 0, so 0.6 ms off it
    at the newest instant is a deviation (0.5 ms tolerance)."""
    f = SkewFilter()
    f.add(*ex(T0))
    assert f.sigma == 0.0
    assert f.add(*ex(T0 + S, offset=2 * MS)) == "ok"
    assert f.sigma == 0.0 and f.offset_at(midpoint(T0 + S)) == pytest.approx(1 * MS)
    assert f.add(*ex(T0 + S, offset=1600 * US)) == "deviation"


def test_offset_only_takes_the_newest_quickest_exchange() -> None:
    f = SkewFilter(fit_rate=False)
    f.add(*ex(T0, offset=100 * US))
    f.add(*ex(T0 + S, offset=50 * US))  # the same round trip, newer
    f.add(*ex(T0 + 2 * S, offset=0, rtt=150 * US))  # slower
    assert f.a == 50 * US and f.b == 0.0 and f.sigma == 0.0


def test_rate_standard_error_against_numpy() -> None:
    """The slope's standard error: sqrt(max(1, chi2 / (n - 2)) / Sxx), as numpy's unscaled
    covariance of the same weighted fit times the reduced chi-square when it exceeds 1."""
    xs = [-3e9, -2e9, -1.2e9, 0.0]
    ws = [1 / (20e3) ** 2, 1 / (50e3) ** 2, 1 / (20e3) ** 2, 1 / (30e3) ** 2]

    def numpy_error(ys: list[float]) -> float:
        (b, _), cov = np.polyfit(xs, ys, 1, w=np.sqrt(ws), cov="unscaled")
        chi2 = float(np.sum(np.array(ws) * (np.array(ys) - np.polyval((b, _), xs)) ** 2))
        return math.sqrt(max(1.0, chi2 / (len(xs) - 2)) * cov[0, 0])

    for ys in ([0.0, 10.0, 22.0, 30.0],  # chi2 / (n - 2) well below 1
               [0.0, 90e3, -40e3, 60e3]):  # far above
        w = np.array(ws)
        mx = float(np.sum(w * xs) / w.sum())
        my = float(np.sum(w * ys) / w.sum())
        b = float(np.polyfit(xs, ys, 1, w=np.sqrt(ws))[0])
        got = SkewFilter._rate_uncertainty(ws, xs, ys, b, mx, my)
        assert got == pytest.approx(numpy_error(ys), rel=1e-9)
    assert SkewFilter._rate_uncertainty(ws[:2], xs[:2], [0.0, 1.0], 0.0, -2.5e9, 0.5) == \
        math.inf
    assert SkewFilter._rate_uncertainty(ws[:3], [5.0] * 3, [0.0] * 3, 0.0, 5.0, 0.0) == \
        math.inf


# -- the estimate before and after a reset, delays, the summary -------------------------

def test_no_estimate_is_a_zero_offset() -> None:
    f = SkewFilter()
    assert f.offset_at(T0) == 0.0 and f.delay_ns(T0 + 5 * MS, T0) == 5 * MS
    g, last = flat(4)
    g.b = 100e-6  # a rate survives a reset, the offset does not
    g.reset()
    assert g.offset_at(g.t_ref) == 0.0 and g.rate_ppm == pytest.approx(100.0)
    assert not g.trusted and g.n == 0


def test_delay_of_a_message_from_a_drifting_server() -> None:
    """The server's clock reads t + a + b (t - t_ref) at our time t (a = 250 ms,
    b = 100 ppm): a message it stamps at our true time T0 + 10 s and that we receive
    0.5 s later was 0.5 s on the way (second order in b: 5 ns)."""
    f = SkewFilter()
    f.a, f.b, f.t_ref = 250 * MS, 100e-6, T0
    t_send_true = T0 + 10 * S
    t_send = t_send_true + 250 * MS + round(100e-6 * (t_send_true - T0))
    assert f.delay_ns(t_send_true + 500 * MS, t_send) == pytest.approx(500 * MS, abs=10)
    f.b = -100e-6
    t_send = t_send_true + 250 * MS - round(100e-6 * (t_send_true - T0))
    assert f.delay_ns(t_send_true + 500 * MS, t_send) == pytest.approx(500 * MS, abs=10)


def test_summary_for_the_logs() -> None:
    f, last = flat(4)
    f.add(*ex(last, offset=2 * MS))  # deviation (over a tick: untrusted)
    f.add(T0, T0, T0 - 1, T0)  # inconsistent
    assert f.summary() == {"n": 4, "trusted": 0, "rate_ppm": 0.0, "uncertainty_ns": 50 * US,
                           "resets": 0, "n_ok": 4, "n_inconsistent": 1, "n_rtt": 0,
                           "n_deviation": 1, "n_reset": 0}


# -- the host's own clock steps ---------------------------------------------------------

def test_step_watch_threshold_1_ms_and_count() -> None:
    w = StepWatch()
    base = 1_700_000_000 * S  # wall - mono: a large constant, no step
    assert [w.look(base + k * MS, k * MS) for k in range(3)] == [0, 0, 0]
    assert w.look(base + 3 * MS + 1 * MS, 3 * MS) == 0  # exactly 1 ms: not a step
    assert w.look(base + 4 * MS + 2 * MS + 1, 4 * MS) == 1 * MS + 1
    assert w.steps == 1
    assert w.look(base - 5 * S, 5 * MS) != 0 and w.steps == 2


# -- the schedule ------------------------------------------------------------------------

def test_schedule_defaults_and_a_reset_verdict() -> None:
    sched = SyncSchedule(interval_ns=1 * S)
    assert sched.probe_gap_ns == 3_300_000  # docs/clocks.md: probes 3.3 ms apart
    f, _ = flat(6)
    assert f.trusted and f.rate_fitted
    assert sched.probes_for(f, 10) == 1  # one probe unless asked for more
    assert SyncSchedule(1 * S, probes=0).probes_for(f, 10) == 1
    assert sched.due_in_ns(f, 10, "reset") == 1 * S  # a reset is an answer, not a refusal
    assert sched.due_in_ns(f, 10, "deviation") == 10 * MS
