"""Every metric group takes the ticks within a nanosecond of its window's bounds
(``t >= lo - 1e-9`` and ``t <= hi + 1e-9``), so a window given to the microsecond from
a plot never drops the tick at its edge. Each test puts a tick exactly where the
tolerance reaches (:func:`tests.synthetic_run.bound_at`) and checks that it counts.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.review import contact, limits, network, safeguards, schemes
from tests.synthetic_run import bound_at, run, side

T = np.arange(6) * 0.1  # 0.0 .. 0.5: both ends reached exactly by the tolerance
LO, HI = bound_at(0.0, "lo"), bound_at(0.5, "hi")
EDGES = np.array([True, False, False, False, False, True])  # the ticks at the bounds


def test_table_rows_and_sent_ticks_at_the_bounds() -> None:
    table = {"t": T.copy(), "x": np.arange(6)}
    assert network.in_window(table, (LO, HI))["x"].tolist() == list(range(6))
    assert network._sent(side(T), (LO, HI)) == 6


def test_saturated_ticks_at_the_bounds() -> None:
    tau = np.where(EDGES[:, None], [25.0, 0.0], 0.0)
    master = side(T, metadata={"scenario": "paper-sim"}, tau_cmd=tau)
    got = limits.limits_metrics(run(master, side(T)), (LO, HI))["limits"]
    assert got["master"]["tau_saturated_ticks"] == 2


def test_safe_mode_spans_that_touch_the_bounds() -> None:
    events = [{"t": -0.2, "mode": "safe", "silence_ms": 1.0}, {"t": 0.0, "mode": "normal"},
              {"t": 0.5, "mode": "safe", "silence_ms": 2.0}]
    slave = side(T, extra_topics={"/slave/safety": list(enumerate(events))})
    got = safeguards.safeguard_metrics(run(side(T), slave), (LO, HI))
    assert got["safe_mode"]["slave"]["intervals"] == [[-0.2, 0.0], [0.5, 0.5]]


def test_the_excursion_counts_the_ticks_at_the_span_ends() -> None:
    # in safe mode from 1 ns after tick 1 to 1 ns before tick 4; the arm is off its hold
    # by 1 on tick 1 and by 2 on tick 4, at rest between
    q = np.zeros((6, 2))
    q[1] = [1.0, 0.0]
    q[4] = [0.0, 2.0]
    t1, t4 = float(T[1]), float(T[4])
    events = [{"t": bound_at(t1, "lo"), "mode": "safe", "silence_ms": 1.0, "q": [0.0, 0.0]},
              {"t": bound_at(t4, "hi"), "mode": "normal"}]
    slave = side(T, q=q, extra_topics={"/slave/safety": list(enumerate(events))})
    got = safeguards.safeguard_metrics(run(side(T), slave), (-1.0, 1.0))
    assert got["safe_mode"]["slave"]["slave_excursion_max"] == pytest.approx(2.0)
    events[1]["t"] = 0.35  # ends before tick 4: only tick 1's 1.0
    got = safeguards.safeguard_metrics(run(side(T), slave), (-1.0, 1.0))
    assert got["safe_mode"]["slave"]["slave_excursion_max"] == pytest.approx(1.0)


def test_guard_time_and_lockstep_delays_at_the_bounds() -> None:
    n = np.where(EDGES, 9.0, 0.0)[:, None]
    summary = {"guard_horizon_steps": 1, "delays_ticks": [300, 5, 5, 5, 5, 700]}
    master = side(T, metadata={"dt": "0.1"}, n=n,
                  extra_topics={"/master/safeguards": [(0, summary)]})
    got = safeguards.safeguard_metrics(run(master, side(T)), (LO, HI))
    assert got["guard"]["master"]["active_s"] == pytest.approx(0.2)
    assert got["delay_s2m"]["n"] == 6 and got["delay_s2m"]["max"] == pytest.approx(70.0)
    assert got["delay_s2m"]["mean"] == pytest.approx((300 + 20 + 700) * 0.1 / 6)


def test_contact_statistics_at_the_bounds() -> None:
    tau_env = np.where(EDGES[:, None], [3.0, 4.0], [0.3, 0.4])
    msgs = [(i, {"t": float(t), "in_contact": True, "force": 5.0 if EDGES[i] else 1.0,
                 "penetration": 0.0}) for i, t in enumerate(T)]
    r = run(side(T), side(T, tau_ext=tau_env, extra_topics={contact.CONTACT_TOPIC: msgs}))
    info = contact.contact_metrics(r, (LO, HI))["contact"]
    assert info["first_s"] == 0.0 and info["onsets"] == 1
    assert info["time_s"] == pytest.approx(0.6)
    assert info["tau_env_max"] == pytest.approx(5.0) and info["force_max_n"] == 5.0


def test_scheme_figures_at_the_bounds() -> None:
    qd = np.where(EDGES[:, None], [2.0, 0.0], 0.0)
    diag = [(i, {"t": float(t), "observer_energy_0": -1.0 if EDGES[i] else 1.0,
                 "observer_energy_1": 1.0, "dissipated": 0.0,
                 "pc_active": 1 if EDGES[i] else 0}) for i, t in enumerate(T)]
    meta = {"scheme": "tdpa", "scheme_config": json.dumps({"damping": [0.0, 0.0]})}
    master = side(T, metadata=meta, qd=qd, extra_topics={"/master/scheme": diag})
    # the master fastest on the first tick, the slave on the last
    master.series["qd"][5] = 0.0
    slave = side(T, qd=np.where(EDGES[:, None], [0.0, 3.0], 0.0))
    slave.series["qd"][0] = 0.0
    got = schemes.scheme_metrics(run(master, slave), (LO, HI))
    assert got["arm_limits"]["master"]["qd_max"] == 2.0
    assert got["arm_limits"]["slave"]["qd_max"] == 3.0
    assert got["tdpa_observer_energy_min"] == -1.0
    assert got["tdpa_pc_active_frac"] == pytest.approx(2 / 6)


def test_transparency_counts_ticks_at_the_reference_ends() -> None:
    # the reference starts 1 ns after tick 0 and ends 1 ns before tick 5
    t_ref = np.array([LO, 0.25, HI])
    ref = run(side(t_ref), side(t_ref))
    assert schemes.transparency(run(side(T), side(T)), ref, (-1.0, 1.0))["samples"] == 6
