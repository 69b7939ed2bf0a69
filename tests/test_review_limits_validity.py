"""The review's actuator-limit metrics and run validity on hand-built runs.

``common.review.limits``: the limits are paper-sim's (tau_max = (20, 10) N m,
qd_max = (3, 3) rad/s, the scenario file); the ticks that saturate or speed are chosen
so they can be counted by eye. ``common.review.validity``: each reason's threshold is
tried just below and just above, and its message must name the figure and the bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from common.review import limits, validity
from common.review.run_scenario import SCENARIO_TOML_KEY, scenario_toml
from common.scenario import load_scenario
from tests.synthetic_run import run, side

PAPER = {"scenario": "paper-sim"}
T = np.arange(6) * 0.1


def test_limits_count_saturated_and_speeding_ticks() -> None:
    # joint limits (20, 10) N m and (3, 3) rad/s
    tau = [[20.0, 0.0],     # at the limit: not saturated
           [20.5, 0.0],     # saturated (joint 1)
           [0.0, -10.5],    # saturated (joint 2)
           [5.0, 0.0],      # qd 3.5 > 3 and the torque speeds it up: speed limited
           [-5.0, 0.0],     # qd 3.5 but the torque slows it: not limited
           [0.0, 0.0]]      # qd -3.5 and 3.5 with no torque: not limited
    qd = [[0, 0], [0, 0], [0, 0], [3.5, 0], [3.5, 0], [-3.5, 3.5]]
    master = side(T, metadata=PAPER, tau_cmd=tau, qd=qd)
    # the slave at exactly qd_max, pushed further: not above the limit, not limited
    slave = side(T, tau_cmd=[[0, 0]] * 4 + [[1.0, 0.0], [0.0, -1.0]],
                 qd=[[0, 0]] * 4 + [[3.0, 0.0], [0.0, -3.0]])
    got = limits.limits_metrics(run(master, slave), (0.0, 1.0))["limits"]
    assert got["master"] == {"tau_cmd_abs_max": [20.5, 10.5], "qd_abs_max": [3.5, 3.5],
                             "tau_saturated_ticks": 2, "speed_limited_ticks": 1}
    assert got["slave"]["tau_saturated_ticks"] == 0
    assert got["slave"]["speed_limited_ticks"] == 0
    assert got["slave"]["qd_abs_max"] == [3.0, 3.0]
    assert got["active"] is True


def test_limits_speeding_backwards_and_the_clipped_torque() -> None:
    # qd -3.5 < -3: a negative torque speeds it up (limited), even one beyond tau_max
    tau = [[-30.0, 0.0], [0.0, -1.0], [0, 0], [0, 0], [0, 0], [0, 0]]
    qd = [[-3.5, 0.0], [0.0, -3.5], [0, 0], [0, 0], [0, 0], [0, 0]]
    got = limits.limits_metrics(run(side(T, metadata=PAPER, tau_cmd=tau, qd=qd), side(T)),
                                (0.0, 1.0))["limits"]
    assert got["master"]["speed_limited_ticks"] == 2
    assert got["master"]["tau_saturated_ticks"] == 1


def test_limits_only_in_the_window_and_inactive_when_nothing_acts() -> None:
    tau = [[25.0, 0.0]] + [[1.0, 1.0]] * 5  # saturated only at t = 0
    master = side(T, metadata=PAPER, tau_cmd=tau)
    got = limits.limits_metrics(run(master, side(T)), (0.1 - 5e-10, 0.5))["limits"]
    assert got["master"]["tau_saturated_ticks"] == 0
    assert got["master"]["tau_cmd_abs_max"] == [1.0, 1.0]
    assert got["active"] is False
    edge = limits.limits_metrics(run(master, side(T)), (0.0 + 5e-10, 0.5))["limits"]
    assert edge["master"]["tau_saturated_ticks"] == 1  # t = 0 within a nanosecond
    assert edge["active"] is True
    last = side(T, metadata=PAPER, tau_cmd=[[0.0, 0.0]] * 5 + [[25.0, 0.0]])
    edge = limits.limits_metrics(run(last, side(T)), (0.0, 0.5 - 5e-10))["limits"]
    assert edge["master"]["tau_saturated_ticks"] == 1  # t = 0.5 within a nanosecond
    before = limits.limits_metrics(run(last, side(T)), (0.0, 0.3))["limits"]
    assert before["master"]["tau_saturated_ticks"] == 0  # t = 0.5 is after the window


def test_limits_speed_alone_makes_them_active() -> None:
    master = side(T, metadata=PAPER, tau_cmd=[[1.0, 0.0]] * 6, qd=[[3.5, 0.0]] * 6)
    got = limits.limits_metrics(run(master, side(T)), (0.0, 1.0))["limits"]
    assert got["master"]["speed_limited_ticks"] == 6 and got["active"] is True


def test_limits_of_an_empty_window_and_an_unknown_scenario() -> None:
    got = limits.limits_metrics(run(side(T, metadata=PAPER), side(T)), (5.0, 6.0))
    assert got == {"limits": {"master": {}, "slave": {}, "active": False}}
    assert limits.limits_metrics(run(side(T), side(T)), (0.0, 1.0)) == {}


# -- validity ------------------------------------------------------------------------


def realtime_run(tmp_path: Path | None = None, master_meta=None, slave_meta=None):
    meta = {"mode": "realtime", **PAPER, **(master_meta or {})}
    return run(side(T, metadata=meta), side(T, metadata=slave_meta or {}),
               tmp_path or "no-such-run-folder")


def test_a_lockstep_run_is_valid_unless_its_clocks_disagree() -> None:
    lockstep = run(side(T, metadata={"mode": "lockstep", **PAPER}), side(T))
    # a lock-step run ignores the real-time reasons (missed ticks) ...
    metrics = {"loop": {"master": {"missed_frac": 0.5}}}
    assert validity.validity(lockstep, metrics) == {"valid": True, "invalid_reasons": []}
    # ... but not measured delays that are wrong for seconds
    bad = {"delay_meas_err": {"m2s": {"over_tick_s": 5.0}}}
    got = validity.validity(lockstep, bad)
    assert got["valid"] is False and "delay m2s" in got["invalid_reasons"][0]
    # the message names the run's own tick (metadata dt), not the default 1 ms
    two_ms = run(side(T, metadata={"mode": "lockstep", "dt": "0.002"}), side(T))
    assert "more than one tick (2 ms) wrong" in validity.validity(two_ms, bad)[
        "invalid_reasons"][0]


def test_missed_ticks_above_half_a_percent() -> None:
    rt = realtime_run()
    ok = {"loop": {"master": {"missed_frac": 0.005}, "slave": {}}}
    assert validity.validity(rt, ok) == {"valid": True, "invalid_reasons": []}
    bad = {"loop": {"slave": {"missed_frac": 0.0123}}}
    got = validity.validity(rt, bad)
    assert got == {"valid": False,
                   "invalid_reasons": ["slave missed 1.23% of its ticks (> 0.5%)"]}


def test_delay_p99_more_than_5_ms_above_the_model() -> None:
    # paper-sim's delay model: a constant 500 ms each way, so its p99 is 0.5 s
    rt = realtime_run()
    assert validity.model_delay_p99_s(rt, "m2s") == pytest.approx(0.5)
    ok = {"delay_m2s": {"p99": 0.5049}, "delay_s2m": {"p99": float("nan")}}
    assert validity.validity(rt, ok)["valid"] is True
    at = {"delay_m2s": {"p99": 0.5 + validity.MAX_DELAY_EXCESS_S}}  # exactly 5 ms above
    assert validity.validity(rt, at)["valid"] is True
    got = validity.validity(rt, {"delay_s2m": {"p99": 0.5123}})
    assert got["invalid_reasons"] == [
        "delay s2m p99 512.3 ms is more than 5 ms above the model's 500.0 ms"]


def test_model_delay_of_an_unknown_scenario_is_none() -> None:
    rt = run(side(T, metadata={"mode": "realtime"}), side(T))
    assert validity.model_delay_p99_s(rt, "m2s") is None
    assert validity.validity(rt, {"delay_m2s": {"p99": 9.0}})["valid"] is True


def test_model_delay_p99_of_a_jittered_link() -> None:
    # normal jitter of sigma 10 ms about 100 ms, sampled once per tick: the p99 of a
    # normal law is the mean + 2.326 sigma (123.3 ms); 2000 samples estimate it to ~1 ms
    sc = load_scenario("paper-sim")
    raw = dict(sc.raw)
    raw["link"] = {"m2s": {"delay_ms": 100.0, "jitter": {"sigma_ms": 10.0},
                           "in_order": False},
                   "s2m": {"delay_ms": 300.0}}
    meta = {"mode": "realtime", SCENARIO_TOML_KEY: scenario_toml(raw)}
    t = np.arange(2000) * 1e-3
    rt = run(side(t, metadata=meta), side(t))
    p99 = validity.model_delay_p99_s(rt, "m2s")
    assert p99 == pytest.approx(0.1233, abs=0.004)
    assert validity.model_delay_p99_s(rt, "s2m") == pytest.approx(0.3)


class CountingModel:
    """A stand-in delay model: the delay of a message sent at t is t (so the samples
    show when they were taken), plus a second copy's delay that must not count."""

    def __init__(self, seed, copies=(1000.0,)) -> None:
        self.seed = seed
        self.copies = list(copies) if copies is not None else None

    def decide(self, t: float) -> list[float]:
        return [t, *self.copies] if self.copies is not None else []


def _fake_link(monkeypatch: pytest.MonkeyPatch, copies=(1000.0,)) -> list[CountingModel]:
    built: list[CountingModel] = []
    sc = load_scenario("paper-sim")  # loaded with the real models (it builds its links)
    monkeypatch.setattr(validity, "run_scenario", lambda metadata: sc)

    def build_link(config, seed):
        built.append(CountingModel(seed, copies))
        return built[-1]

    monkeypatch.setattr("netem.build_link", build_link)
    return built


def test_model_delay_samples_once_per_tick_for_at_most_200_s(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from netem import link_seeds

    relay_seed = link_seeds(load_scenario("paper-sim").seed)["s2m"]  # the relay's
    built = _fake_link(monkeypatch)
    # a run of 200 001 ticks of 1 ms: the model is sampled at 0, 1 ms, ... 199.999 s
    t = np.arange(200_001) * 1e-3
    rt = run(side(t, metadata={"mode": "realtime", **PAPER}), side(t))
    p99 = validity.model_delay_p99_s(rt, "s2m")
    assert p99 == pytest.approx(np.percentile(np.arange(200_000) * 1e-3, 99), abs=1e-12)
    assert built[0].seed == relay_seed
    # a run without ticks: one sample, at t = 0
    empty = run(side(np.zeros(0), metadata={"mode": "realtime", **PAPER}), side(np.zeros(0)))
    assert validity.model_delay_p99_s(empty, "m2s") == 0.0


def test_model_delay_of_a_link_that_drops_everything(monkeypatch: pytest.MonkeyPatch) -> None:
    _fake_link(monkeypatch, copies=None)
    assert validity.model_delay_p99_s(realtime_run(), "m2s") is None


def test_peer_lost_and_clock_uncertainty_name_the_side() -> None:
    rt = realtime_run(master_meta={"counters": json.dumps({"peer_lost_events": 3})},
                      slave_meta={"clock": json.dumps({"uncertainty_ns": 1_005_001})})
    got = validity.validity(rt, {})
    assert got["invalid_reasons"] == ["the master lost its peer 3 time(s)",
                                      "clock-sync uncertainty 1.01 ms (> 1 ms)"]
    fine = realtime_run(master_meta={"counters": json.dumps({"peer_lost_events": 0}),
                                     "clock": json.dumps({"uncertainty_ns": 1_000_000})},
                        slave_meta={"counters": "not json", "clock": json.dumps(
                            {"uncertainty_ns": "large"})})
    assert validity.validity(fine, {}) == {"valid": True, "invalid_reasons": []}


def test_slave_peer_lost_is_named() -> None:
    rt = realtime_run(slave_meta={"counters": json.dumps({"peer_lost_events": 1})})
    assert validity.validity(rt, {})["invalid_reasons"] == [
        "the slave lost its peer 1 time(s)"]


def test_another_run_on_the_machine(tmp_path: Path) -> None:
    (tmp_path / validity.UP_RECORD).write_text(json.dumps({"other_runs": [41, 42]}))
    got = validity.validity(realtime_run(tmp_path), {})
    assert got == {"valid": False, "invalid_reasons": [
        "another run was going on on the machine (pids 41, 42)"]}
    (tmp_path / validity.UP_RECORD).write_text(json.dumps({"other_runs": []}))
    assert validity.validity(realtime_run(tmp_path), {})["valid"] is True
    (tmp_path / validity.UP_RECORD).write_text("{broken")
    assert validity.validity(realtime_run(tmp_path), {})["valid"] is True


def test_thresholds_are_the_documented_ones() -> None:
    assert validity.MAX_MISSED_FRAC == 0.005
    assert validity.MAX_DELAY_EXCESS_S == 0.005
    assert validity.MAX_CLOCK_UNCERTAINTY_NS == 1_000_000
    assert validity.UP_RECORD == "up.json"
