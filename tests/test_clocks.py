"""Clocks that disagree (issue 27): emulated clocks, the offset-and-rate filter against
synthetic exchanges with known offset, rate and jitter, the sync protocol's rejections,
and lock-step runs with drifting, offset and stepping clocks."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from conftest import run_lockstep_many

from common.cli import main
from common.control.clock_filter import SkewFilter, StepWatch
from common.lockstep import run_lockstep
from common.net.clock_sync import ReplyChecker, decode_request, encode_reply
from common.net.msg_auth import MessageSigner
from common.review.report import compute_metrics, error_signals
from common.review.run_data import load_run
from common.scenario import load_scenario
from common.world.clocks import ClockConfig, EmulatedClock

US, MS, S = 1_000, 1_000_000, 1_000_000_000
T0 = 1_700_000_000 * S


def exchanges(offset_ns: float, rate: float, n: int, interval_ns: int = S,
              fwd_ns: int = 100 * US, back_ns: int = 100 * US, jitter_ns: int = 0,
              seed: int = 1):
    """Synthetic four-time-stamp exchanges: the server's clock reads
    ``t + offset + rate (t - T0)`` at client time t (the client's clock taken as the
    truth), the path ``fwd_ns`` / ``back_ns`` plus uniform jitter in [0, jitter_ns]."""
    rng = random.Random(seed)

    def server(t: int) -> int:
        return t + int(round(offset_ns + rate * (t - T0)))  # exact integers near T0

    t = T0
    for _ in range(n):
        t += interval_ns
        t2_true = t + fwd_ns + int(rng.random() * jitter_ns)
        t3_true = t2_true + 10 * US
        t4 = t3_true + back_ns + int(rng.random() * jitter_ns)
        yield t, server(t2_true), server(t3_true), t4


def true_offset(offset_ns: float, rate: float, t: int) -> float:
    return offset_ns + rate * (t - T0)


# -- the filter --------------------------------------------------------------------------

def test_filter_recovers_offset_and_rate_under_jitter() -> None:
    offset, rate = 250 * MS, 120e-6
    f = SkewFilter(window=16)
    for ex in exchanges(offset, rate, 40, jitter_ns=40 * US):
        assert f.add(*ex) == "ok"
    # the least-squares slope over 16 s of exchanges whose offsets scatter by at most
    # half the jitter (20 us): error well under (20 us / 8 s) = 2.5 ppm
    assert abs(f.rate_ppm - 120.0) < 2.5
    t = T0 + 41 * S  # a second past the last exchange: the estimate extrapolates
    assert abs(f.offset_at(t) - true_offset(offset, rate, t)) < 25 * US


def test_asymmetric_path_biases_by_half_the_asymmetry() -> None:
    f = SkewFilter()
    for ex in exchanges(-3 * MS, 0.0, 10, fwd_ns=300 * US, back_ns=100 * US):
        f.add(*ex)
    t = T0 + 5 * S
    # NTP's offset is off by (d_fwd - d_back) / 2 = +100 us, and half the round trip on
    # the wire (400 us) bounds it
    assert f.offset_at(t) - true_offset(-3 * MS, 0.0, t) == pytest.approx(100 * US, abs=2)
    assert f.uncertainty_ns == 200 * US


def test_high_round_trip_rejected_without_moving_the_estimate() -> None:
    f = SkewFilter()
    for ex in exchanges(5 * MS, 50e-6, 8):
        f.add(*ex)
    before = (f.a, f.b, f.t_ref)
    t1, t2, t3, t4 = next(exchanges(5 * MS, 50e-6, 9, interval_ns=9 * S))
    # 40 ms of queueing on the way out: its offset would be 20 ms off
    assert f.add(t1, t2 + 40 * MS, t3 + 40 * MS, t4 + 40 * MS) == "rtt"
    assert (f.a, f.b, f.t_ref) == before and f.counts["rtt"] == 1 and f.trusted


def test_a_round_trip_that_stays_high_becomes_the_new_normal() -> None:
    """The window's smallest round trip does not freeze the filter: after
    ``rtt_streak_limit`` exchanges in a row refused for a round trip 400 us longer (a
    loaded host, another route), they are accepted, the old minimum ages out and the
    estimate follows the clock (frozen, it would drift 40 us a second)."""
    offset, rate = 2 * MS, 40e-6
    f = SkewFilter(window=8, rtt_streak_limit=4)
    for ex in exchanges(offset, rate, 20, fwd_ns=50 * US, back_ns=50 * US):
        assert f.add(*ex) == "ok"
    later = list(exchanges(offset, rate, 60, fwd_ns=250 * US, back_ns=250 * US))[20:]
    verdicts = [f.add(*ex) for ex in later]
    assert verdicts[:4] == ["rtt"] * 3 + ["ok"]  # a transient is still refused
    assert verdicts[-10:] == ["ok"] * 10 and f.min_rtt_ns >= 500 * US
    t = later[-1][0]
    assert abs(f.offset_at(t) - true_offset(offset, rate, t)) < 20 * US


def test_a_rate_is_fitted_only_from_a_window_clean_enough() -> None:
    """Exchanges 200 ms apart over 1.4 s whose offsets scatter by up to 2 ms (a loaded
    machine: queueing on one side or the other, round trips all alike): a line through
    them (an independent numpy fit) has a slope hundreds of ppm off, so the filter keeps
    its rate (none yet: 0) and says it has none; the same exchanges without the scatter
    give the rate (50 ppm) to a fraction of a ppm."""
    offset, rate = 1 * MS, 50e-6
    clean = list(exchanges(offset, rate, 8, interval_ns=200 * MS))
    rng = random.Random(5)
    noisy = []
    for a, b, c, d in clean:  # one way or the other 0..4 ms longer, the round trip 4 ms
        q = int(rng.random() * 4 * MS)
        noisy.append((a, b + q, c + q, d + 4 * MS))
    f = SkewFilter(rtt_margin_ns=10 * MS)
    for ex in noisy:
        f.add(*ex)
    t = np.array([(a + d) / 2 - T0 for a, _, _, d in noisy], dtype=float)
    theta = np.array([((b - a) + (c - d)) / 2 for a, b, c, d in noisy], dtype=float)
    assert abs(np.polyfit(t, theta, 1)[0] * 1e6 - 50.0) > 100.0
    assert not f.rate_fitted and f.rate_ppm == 0.0 and f.n == 8
    g = SkewFilter()
    for ex in clean:
        g.add(*ex)
    assert g.rate_fitted and abs(g.rate_ppm - 50.0) < 0.5
    # a loaded start (as measured in real time): four quick exchanges 10 ms apart, then
    # slow ones (15 ms round trips, offsets 3 ms high) taken as the new normal after a
    # streak: the one quick cluster and one slow exchange 2 s later would give a slope of
    # 1500 ppm; not a rate until the window is long and clean enough
    h = SkewFilter()
    for ex in list(exchanges(offset, 0.0, 4, interval_ns=10 * MS, fwd_ns=500 * US,
                             back_ns=500 * US)):
        h.add(*ex)
    for i in range(4):
        a1, b1, c1, d1 = next(exchanges(offset, 0.0, 1, interval_ns=(i + 1) * 500 * MS,
                                        fwd_ns=10_500 * US, back_ns=4_500 * US))
        h.add(a1, b1, c1, d1)
    assert h.n == 5 and not h.rate_fitted and h.rate_ppm == 0.0


def test_inconsistent_stamps_rejected() -> None:
    f = SkewFilter()
    assert f.add(100, 50, 40, 200) == "inconsistent"  # t3 < t2
    assert f.add(100, 50, 60, 90) == "inconsistent"   # t4 < t1
    assert f.n == 0 and not f.trusted


def test_isolated_deviation_is_not_a_jump_and_a_jump_resets() -> None:
    f = SkewFilter(jump_confirm=3)
    exs = list(exchanges(1 * MS, 0.0, 20))
    for ex in exs[:10]:
        f.add(*ex)
    t1, t2, t3, t4 = exs[10]
    assert f.add(t1, t2 + 5 * MS, t3 + 5 * MS, t4) == "deviation"
    assert not f.trusted  # not trusted until explained
    assert f.add(*exs[11]) == "ok" and f.trusted and f.resets == 0
    # 0.7 ms off the line (beyond the 0.5 ms deviation bound, within hold_ns = one tick):
    # refused and to be confirmed, but the line stays in use meanwhile
    t1, t2, t3, t4 = exs[12]
    assert f.add(t1, t2 + 700 * US, t3 + 700 * US, t4) == "deviation" and f.trusted
    assert f.add(*exs[13]) == "ok" and f.resets == 0
    # the server's clock jumps by one second: two deviations, then a reset to the new line
    verdicts = [f.add(a, b + S, c + S, d) for a, b, c, d in exs[14:18]]
    assert verdicts == ["deviation", "deviation", "reset", "ok"]
    assert f.resets == 1 and f.trusted
    assert f.offset_at(exs[17][3]) == pytest.approx(1 * MS + S, abs=1 * US)


def test_a_few_ms_shared_by_three_exchanges_is_not_a_jump() -> None:
    """Three exchanges in a row 1.5 ms off the line (a loaded host's waits on one side
    look like this; measured in real time: a reset to them put the estimate over a tick
    off for 4 s): held while pending (over a tick), then they join the window at their
    weights, no reset: the line is the least-squares line through all 13 (an independent
    numpy fit; a reset would have moved it by the whole 1.5 ms)."""
    f = SkewFilter(jump_confirm=3)
    exs = list(exchanges(1 * MS, 0.0, 14))
    for ex in exs[:10]:
        f.add(*ex)
    off = [f.add(a, b + 1500 * US, c + 1500 * US, d) for a, b, c, d in exs[10:13]]
    assert off == ["deviation", "deviation", "ok"] and f.resets == 0 and f.trusted
    t = np.array([(a + d) / 2 - T0 for a, _, _, d in exs[:13]], dtype=float)
    theta = np.array([1 * MS] * 10 + [1 * MS + 1500 * US] * 3, dtype=float)
    t_next = exs[13][0] - T0
    assert f.offset_at(exs[13][0]) == pytest.approx(
        float(np.polyval(np.polyfit(t, theta, 1), t_next)), abs=1 * US)


def test_offset_only_mode_ignores_the_rate() -> None:
    f = SkewFilter(fit_rate=False)
    for ex in exchanges(0.0, 100e-6, 5):
        f.add(*ex)
    assert f.rate_ppm == 0.0
    # the error then grows with the rate: 100 ppm x 10 s past the last exchange = 1 ms
    t = T0 + 15 * S
    assert true_offset(0.0, 100e-6, t) - f.offset_at(t) == pytest.approx(1 * MS, rel=0.01)


def test_step_watch_sees_a_step_not_a_drift() -> None:
    clock = EmulatedClock(ClockConfig(drift_ppm=1000.0, step_ms=-1000.0, step_at_s=2.0))
    watch = StepWatch()
    seen = [(k, watch.look(clock.wall_ns(k * MS), clock.mono_ns(k * MS))) for k in range(4000)]
    assert [(k, j) for k, j in seen if j] == [(2000, -S)]


# -- the clock model ---------------------------------------------------------------------

def test_clock_model_offset_drift_and_inverse() -> None:
    c = EmulatedClock(ClockConfig(offset_ms=250.0, drift_ppm=80.0))
    t = 600 * S
    assert c.wall_ns(t) - t == 250 * MS + 48 * MS  # 80 ppm of 10 minutes is 48 ms
    assert c.mono_ns(t) - t == 48 * MS
    w = EmulatedClock(ClockConfig(drift_ppm=-40.0, wander_ppm_per_s=0.5), seed=3)
    for t in (0, 123_456_789, 77 * S + 5):
        assert w.true_of_wall(w.wall_ns(t)) == pytest.approx(t, abs=1)
    # the wander is a random walk of the rate: after 400 s its spread is ~0.5 sqrt(400)
    rates = [EmulatedClock(ClockConfig(wander_ppm_per_s=0.5), seed=s).rate_ppm(400 * S)
             for s in range(200)]
    assert np.std(rates) == pytest.approx(10.0, rel=0.25)


# -- the sync protocol -------------------------------------------------------------------

def test_forged_replayed_malformed_replies_rejected_and_counted() -> None:
    key = MessageSigner(b"k" * 32)
    forger = MessageSigner(b"x" * 32)
    client = ReplyChecker(signer=key)
    f = SkewFilter()
    exs = list(exchanges(7 * MS, 0.0, 6))

    def answer(req_bytes: bytes, t2: int, t3: int, signer: MessageSigner) -> bytes:
        req = decode_request(req_bytes, key)
        assert req is not None
        return encode_reply(req, t2, t3, signer=signer)

    for t1, t2, t3, t4 in exs[:4]:
        got = client.check(answer(client.request(t1), t2, t3, key))
        assert got is not None
        f.add(got[0], got[1], got[2], t4)
    estimate = (f.a, f.b, f.n)
    t1, t2, t3, t4 = exs[4]
    req = client.request(t1)
    genuine = answer(req, t2, t3, key)
    old = answer(req, t2 + S, t3 + S, key)  # what a replay of an earlier answer would say
    forged = answer(req, t2 + S, t3 + S, forger)
    assert client.check(forged) is None  # wrong key
    assert client.check(b"\x93\x01\x02") is None  # not even signed
    unsigned = ReplyChecker()
    unsigned.request(t1)
    assert unsigned.check(b"\xc1") is None and unsigned.check(b"\x92\x01\x02") is None
    assert client.check(genuine) is not None
    assert client.check(genuine) is None and client.check(old) is None  # replays
    assert client.counts == {"auth": 2, "malformed": 0, "replay": 2}
    assert unsigned.counts["malformed"] == 2
    assert (f.a, f.b, f.n) == estimate  # nothing rejected reached the filter


# -- scenarios and the command line ------------------------------------------------------

@pytest.mark.parametrize("override, named", [
    ("clock.master.drift_ppm=2000", "[clock.master] drift_ppm must be a number in "
                                    "[-1000, 1000] ppm"),
    ("clock.sync.interval_ms=-5", "[clock.sync] interval_ms must be a number in (0, 60000]"),
    ("clock.slave.wander_ppm_per_s=-1", "[clock.slave] wander_ppm_per_s"),
    ("clock.slave.bogus=1", "unknown key(s) ['bogus']"),
])
def test_bad_clock_values_one_line_exit_2(override: str, named: str, tmp_path: Path,
                                          monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "--set", override]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines()
           if not ln.startswith("pybullet build time")]
    assert len(err) == 1 and named in err[0], err
    assert list(tmp_path.iterdir()) == []


# -- lock-step runs ----------------------------------------------------------------------

DURATION = ["duration_s=10.0"]
DRIFT = ["clock.master.offset_ms=250.0", "clock.master.drift_ppm=800.0",
         "clock.slave.drift_ppm=-400.0"]


@pytest.fixture(scope="module")
def clock_runs(tmp_path_factory):
    overrides = dict((
        ("perfect", []), ("sync", DRIFT), ("nosync", DRIFT + ["clock.sync.enabled=false"]),
        ("step", ["clock.master.drift_ppm=80.0", "clock.master.step_ms=1000.0",
                  "clock.master.step_at_s=6.0"]),
        ("step_back", ["clock.master.drift_ppm=80.0", "clock.master.step_ms=-1000.0",
                       "clock.master.step_at_s=6.0"]),
        ("wander", ["clock.master.drift_ppm=50.0", "clock.master.wander_ppm_per_s=2.0",
                    "clock.slave.wander_ppm_per_s=2.0"])))
    out = {name: tmp_path_factory.mktemp(name) for name in overrides}
    run_lockstep_many({name: (load_scenario("paper-sim", DURATION + ov), "proposed", out[name])
                       for name, ov in overrides.items()})
    runs = {name: load_run(path) for name, path in out.items()}
    return {name: (run, compute_metrics(run)) for name, run in runs.items()}


DRIFT_M, DRIFT_S = 800e-6, -400e-6  # DRIFT's rates


def true_tick_s(k: np.ndarray, drift: float) -> np.ndarray:
    """When a loop whose clock runs ``drift`` fast (no wander) runs its tick k, in true
    seconds: its monotonic clock reads ``t (1 + drift)`` at true time t and k dt then."""
    return k * 1e-3 / (1.0 + drift)


def test_each_loop_ticks_by_its_own_clock_and_the_counters_drift_apart(clock_runs) -> None:
    """The lock-step engine's loops keep time by their own clocks (docs/clocks.md): each
    side's tick k is logged at its true time, and at any true time the master's counter
    is ahead of the slave's by the clocks' rate difference (1200 ppm: 1.2 ticks a
    second), whatever the stamps say."""
    run, _ = clock_runs["sync"]
    tm, ts = run.master.t, run.slave_raw.t
    assert len(tm) == len(ts) == 10_000  # each loop runs the scenario's ticks
    k = np.arange(10_000)
    assert np.max(np.abs(tm - true_tick_s(k, DRIFT_M))) < 2e-9  # ns stamps
    assert np.max(np.abs(ts - true_tick_s(k, DRIFT_S))) < 2e-9
    for t in (2.0, 5.0, tm[-1]):
        ahead = int(np.sum(tm <= t)) - int(np.sum(ts <= t))
        assert ahead == pytest.approx(t * (DRIFT_M - DRIFT_S) / 1e-3, abs=1.0), t
    assert int(np.sum(tm <= tm[-1])) - int(np.sum(ts <= tm[-1])) == 12


def test_with_sync_every_delay_is_measured_within_a_tick(clock_runs) -> None:
    run, m = clock_runs["sync"]
    for d in ("m2s", "s2m"):
        assert m["delay_meas_err"][d]["p99"] < 1e-3  # below one tick
    # every message whose release (0.5 s after its true send time) comes by the
    # receiver's last tick is used, none held: the master's tick k is sent at
    # k dt / (1 + 800 ppm), the slave's last tick is at 9999 dt / (1 - 400 ppm)
    k = np.arange(10_000)
    end_m, end_s = true_tick_s(k[-1], DRIFT_M), true_tick_s(k[-1], DRIFT_S)
    assert m["delay_meas_err"]["m2s"]["n"] == int(np.sum(true_tick_s(k, DRIFT_M) + 0.5
                                                         <= end_s))  # 9511
    assert m["delay_meas_err"]["s2m"]["n"] == int(np.sum(true_tick_s(k, DRIFT_S) + 0.5
                                                         <= end_m))  # 9488
    # the rate estimated is the relative drift (slave minus master: -1200 ppm)
    assert m["clock"]["master"]["rate_est_ppm"] == pytest.approx(-1200.0, abs=5.0)
    assert m["clock"]["slave"]["rate_est_ppm"] == pytest.approx(1200.0, abs=5.0)
    assert m["run"]["valid"]


def test_with_sync_the_prediction_is_off_by_a_sub_tick_age_only(clock_runs) -> None:
    """Point 6 of docs/clocks.md: with the two loops' ticks at different true instants a
    sample's true age is not a whole number of ticks, and the proposed predictor
    (17)(18) is exact for an integer age only: after the operator stops (5 s, plus one
    delay) the prediction error is no longer zero to rounding, as with perfect clocks,
    but that of a timing error below a tick while the arms moved: at most one tick's
    change of r_md."""
    run, _ = clock_runs["sync"]
    perfect, _ = clock_runs["perfect"]
    after = np.arange(len(run.t)) >= 5500  # by the master's own tick: its operator's time
    e_perfect = error_signals(perfect)["pred_err_md"][perfect.t > 5.5]
    assert np.max(e_perfect) < 1e-12  # the paper's "zero after 5.5 s"
    one_tick = np.max(np.linalg.norm(np.diff(perfect.master.series["r"], axis=0), axis=1))
    e_sync = error_signals(run)["pred_err_md"][after]
    assert np.max(e_sync) <= one_tick  # measured: 0.51 of it at 1200 ppm


def test_clocks_at_one_rate_keep_the_predictor_exact() -> None:
    """Both clocks 800 ppm fast (and offset): the loops tick at the same true instants,
    every age is a whole number of ticks, and the prediction error after the operator
    stops is zero to rounding again, as with perfect clocks; and a clocked run is
    deterministic (the same numbers twice)."""
    sc = load_scenario("paper-sim", ["duration_s=6.0", "clock.master.offset_ms=250.0",
                                     "clock.master.drift_ppm=800.0",
                                     "clock.slave.drift_ppm=800.0"])
    runs = []
    for _ in range(2):
        recs: list = []
        run_lockstep(sc, "proposed", None,
                     on_tick=lambda m, s, recs=recs: recs.append((m.r, s.rhat, m.rhat)))
        runs.append(recs)
    assert runs[0] == runs[1]
    err = [max(abs(a - b) for a, b in zip(r, rh, strict=True)) for r, rh, _ in runs[0][5501:]]
    assert max(err) < 1e-12


def test_without_sync_the_error_grows_as_the_drift_predicts(clock_runs) -> None:
    run, m = clock_runs["nosync"]
    msg = {}
    from common.review.clocks import clock_messages
    msg = clock_messages(run)["slave"]  # the slave measures m2s
    t, err = np.asarray(msg["err_t"]), np.asarray(msg["err_ns"]) * 1e-9
    slope = np.polyfit(t, err, 1)[0]
    # the master's stamps run 800 ppm fast, the slave's clock 400 ppm slow: the m2s delay
    # measured from an offset estimated at t = 0 shrinks by 1200 us every second
    assert slope == pytest.approx(-1200e-6, rel=0.02)
    assert m["delay_meas_err"]["m2s"]["max"] == pytest.approx(1200e-6 * 10.0, rel=0.05)
    assert not m["run"]["valid"]
    assert any("m2s measured more than one tick" in r for r in m["run"]["invalid_reasons"])
    assert np.max(error_signals(run)["pred_err_md"][run.t > 5.5]) > 1e-4  # exactness lost


@pytest.mark.parametrize("name", ["step", "step_back"])
def test_a_clock_step_is_detected_safe_then_recovers(clock_runs, name: str) -> None:
    """The master's wall clock jumps by +-1 s at 6 s (0.5 s delay each way)."""
    run, m = clock_runs[name]
    # seen at the master's first tick at or after 6 s of true time (its loop runs 80 ppm
    # fast: tick 6001, at 6.001 s / 1.00008)
    assert m["clock"]["master"]["steps_s"] == [pytest.approx(6.001 / 1.00008, abs=2e-9)]
    # the slave drops the master's messages stamped before the step (their clock is gone)
    # and goes to safe mode on the silence; it resumes at the first message after the step
    intervals = m["safe_mode"]["slave"]["intervals"]
    assert len(intervals) == 1
    start, end = intervals[0]
    assert 6.0 < start <= 6.0 + 0.06 and 6.5 <= end <= 6.51
    assert m["safe_mode"]["master"]["intervals"] == []
    assert m["clock"]["slave"]["held"] >= 490  # the half second in flight
    # every delay measured after the step is right again
    assert m["delay_meas_err"]["m2s"]["max"] < 1e-3 and m["run"]["valid"]


# -- the real-time clock service, over an in-process stand-in for the Zenoh session ------

class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Query:
    def __init__(self, data: bytes, on_reply) -> None:
        self.payload = _Payload(data)
        self._on_reply = on_reply

    def reply(self, key: str, data: bytes) -> None:
        sample = type("Sample", (), {"payload": _Payload(data)})()
        self._on_reply(type("Reply", (), {"ok": sample})())

    def drop(self) -> None:
        self.dropped = True


class _Session:
    """Queries answered by the queryable declared on the key (both services share one of
    these, as both ends of the direct link), 0.1 ms each way of a scripted true time
    (:attr:`true_ns`, what both services' clocks read): the stamps do not depend on how
    the test's threads are scheduled (real ones made an exchange on a loaded machine
    wait longer than the round-trip gate now and then: the verdict was ``rtt``)."""

    def __init__(self, true_ns: int = T0) -> None:
        self.queryables: dict[str, object] = {}
        self.tamper = None  # replaces a reply's bytes, to play an attacker
        self.true_ns = [true_ns]
        self.way_ns = 100 * US

    def declare_queryable(self, key: str, callback):
        self.queryables[key] = callback
        return type("Q", (), {"undeclare": lambda self: None})()

    def get(self, key: str, payload: bytes, timeout: float) -> list:
        replies: list = []

        def reply(r) -> None:
            if self.tamper is not None:
                r.ok.payload = _Payload(self.tamper(r.ok.payload.to_bytes()))
            replies.append(r)
        self.true_ns[0] += self.way_ns
        self.queryables[key](_Query(payload, reply))
        self.true_ns[0] += self.way_ns
        return replies


def _services(step_ms: float = 0.0):
    from common.realtime.clock_service import ClockService

    sc = load_scenario("paper-sim", ["clock.master.offset_ms=250.0",
                                     "clock.master.drift_ppm=80.0",
                                     f"clock.master.step_ms={step_ms}",
                                     "clock.master.step_at_s=1.0"])
    session = _Session()
    svc = {role: ClockService(role, sc, MessageSigner(b"k" * 32), origin_ns=0)
           for role in ("master", "slave")}
    for s in svc.values():
        s.now = lambda s=s: s.local(session.true_ns[0])  # the scripted true time
        s._session = session
        s._queryable = session.declare_queryable(f"teleop/clock/sync/{s.role}",
                                                 s._on_query)
    return svc, session


def _true_offset(svc, role: str, true_ns: int) -> int:
    s = svc[role]
    return s.peer.wall_ns(true_ns) - s.own.wall_ns(true_ns)


def test_clock_service_estimates_the_emulated_offset() -> None:
    svc, session = _services()
    for _ in range(5):
        for s in svc.values():
            assert s.exchange() == "ok"
            session.true_ns[0] += 10 * MS
    now = session.true_ns[0]
    for role, s in svc.items():
        assert s.snapshot[3]  # trusted
        est = s.rx_offset_ns(s.local(now), 0)
        # a symmetric path, no rate fitted yet (the window spans 80 ms, not 1 s): an
        # offset only, off by the 120 ppm between the clocks times at most the 50 ms
        # from the window's exchanges to now
        assert abs(est - _true_offset(svc, role, now)) < 120e-6 * 50 * MS + 1 * US, role
    assert svc["slave"].rx_offset_ns(0, 0) is not None


def test_clock_service_step_is_announced_and_forged_replies_change_nothing() -> None:
    svc, session = _services(step_ms=1000.0)
    t0 = session.true_ns[0]
    for s in svc.values():
        s.start_at(t0 - 2 * S)  # the step (1 s after the start) is already in the past
    for _ in range(4):
        for s in svc.values():
            s.exchange()
    # the master looks at its clock at tick 900 (before the step: nothing), then at 1001
    m, sl = svc["master"], svc["slave"]
    assert m.look_for_step(t0 - 2 * S + 900 * MS, 900) == 0
    assert m.look_for_step(t0 - 2 * S + 1001 * MS, 1001) == S
    assert not m.snapshot[3] and m.epoch == 1  # reset: untrusted until it re-syncs
    # the slave's next exchange carries the announcement: reset, the master's messages of
    # ticks before 1001 to be dropped, the receive filter's timeline to move by 1 s
    sl.exchange()
    assert sl.drop_below_k == 1001 and sl.peer_step == (1001, S) and sl.filter.resets == 0
    for _ in range(3):
        sl.exchange()
        m.exchange()
    assert sl.snapshot[3] and m.snapshot[3]
    before = sl.snapshot
    # an attacker without the key answers the slave's next query: counted, dropped
    session.tamper = lambda data: data[:-32] + bytes(32)
    assert sl.exchange(timeout_s=0.05) is None
    session.tamper = lambda data: b"\xc1garbage"
    assert sl.exchange(timeout_s=0.05) is None
    session.tamper = None
    assert sl.snapshot == before
    assert sl.checker.counts["auth"] == 2


def test_an_old_clock_step_announced_again_changes_nothing() -> None:
    """A late or replayed announcement of an older step (a smaller epoch), or an
    implausible one, neither resets the filter nor moves the drop threshold again."""
    svc, _session = _services()
    sl = svc["slave"]
    sl._peer_stepped(2, 1001, S)
    assert sl.peer_epoch == 2 and sl.take_peer_step() == (1001, S)
    resets, drop = sl.filter.resets, sl.drop_below_k
    sl._peer_stepped(1, 500, -S)  # the replay of an older step
    sl._peer_stepped(2, 1001, S)  # the same step again
    sl._peer_stepped(3, 2**62, S)  # a tick no run reaches
    assert (sl.peer_epoch, sl.drop_below_k, sl.filter.resets) == (2, drop, resets)
    assert sl.take_peer_step() is None and sl.bad_requests == 1


def test_a_wandering_rate_is_tracked(clock_runs) -> None:
    """Both rates random-walk by 2 ppm per sqrt(s) (20x a warm quartz): the estimate
    follows the rate within its 16 s window, and every measured delay stays well within a
    tick."""
    _, m = clock_runs["wander"]
    for role in ("master", "slave"):
        c = m["clock"][role]
        assert c["rate_est_ppm"] == pytest.approx(c["rate_true_ppm"], abs=15.0), c
        assert c["offset_err_max_s"] < 200e-6
    for d in ("m2s", "s2m"):
        assert m["delay_meas_err"][d]["max"] < 0.5e-3 and m["run"]["valid"]


def test_sync_schedule_one_policy_for_both_engines() -> None:
    """The schedule of docs/clocks.md: 10 ms apart while starting up, untrusted, refused
    or unanswered; 200 ms until a rate is fitted; then the interval; with the sync off
    nothing after the start-up; the quickest of 4 probes once trusted."""
    from common.control.clock_filter import SyncSchedule

    sched = SyncSchedule(interval_ns=1 * S, probes=4)
    f = SkewFilter()
    assert sched.due_in_ns(f, 0) == 10 * MS and sched.probes_for(f, 0) == 1
    exs = list(exchanges(1 * MS, 50e-6, 20, interval_ns=100 * MS))
    for ex in exs[:4]:
        f.add(*ex)
    assert f.trusted and not f.rate_fitted
    assert sched.due_in_ns(f, 3) == 10 * MS  # the fourth start-up exchange
    assert sched.due_in_ns(f, 4) == 200 * MS and sched.probes_for(f, 4) == 4
    assert sched.due_in_ns(f, 4, None) == 10 * MS  # no reply: again soon
    assert sched.due_in_ns(f, 4, "rtt") == 10 * MS  # refused: the next one decides
    for ex in exs[4:]:
        f.add(*ex)
    assert f.rate_fitted and sched.due_in_ns(f, 20) == 1 * S
    assert SyncSchedule(1 * S, sync_on=False).due_in_ns(f, 20) is None
    f.reset()  # a step: untrusted, one probe at a time, 10 ms apart
    assert sched.due_in_ns(f, 20) == 10 * MS and sched.probes_for(f, 20) == 1


def test_clock_service_feeds_the_quickest_probe_and_ends_at_once_without_a_server() -> None:
    """A regular exchange sends 4 probes; the one whose request waited least (0.1 ms
    against 1-3 ms: a queue, a busy interpreter) is the one the filter gets, and its
    offset is the true one exactly (a symmetric 0.1 ms path), where the others' are
    off by half their wait. With no server reachable the exchange ends at once."""
    svc, session = _services()
    m, sl = svc["master"], svc["slave"]
    true_ns = session.true_ns
    waits = iter([3 * MS, 100 * US, 2 * MS, 1 * MS])
    plain_get = session.get

    def get(key: str, payload: bytes, timeout: float) -> list:
        true_ns[0] += next(waits) - session.way_ns  # the request's way: its wait
        return plain_get(key, payload, timeout)  # + 0.1 ms each way

    session.get = get
    assert m.exchange(probes=4) == "ok"
    # 0.2 ms of true time on the master's clock, which runs 80 ppm fast
    assert m.filter.last_rtt == pytest.approx(200 * US * (1 + 80e-6), abs=1)
    # its offset against the emulated truth at its midpoint (the slowest probe's would be
    # (3 - 0.1) / 2 ms off)
    assert len(m.ex["ex_err_ns"]) == 1 and abs(m.ex["ex_err_ns"][0]) <= 2
    session.get = lambda key, payload, timeout: []  # nobody serves the key yet
    assert sl.exchange(timeout_s=5.0) is None and sl.filter.n == 0
