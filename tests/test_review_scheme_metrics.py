"""The review's scheme metrics (``common.review.schemes``) on hand-built runs of 4 ticks.

Internal figures: the schemes' own diagnostics (``/<role>/scheme``) summed by hand.
Applied figures: the work of the torque the actuator delivered (paper-sim's limits,
tau_max = (20, 10) N m, qd_max = (3, 3) rad/s) over tick k, tau(k) (qd(k) + qd(k+1)) dt / 2
(the kinetic-energy change of a semi-implicit Euler step with the torque held), worked
out tick by tick in the comments.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from common.review import schemes
from tests.synthetic_run import run, side

DT = 0.1
T = np.arange(4) * DT
# both arms: joint 1 torque 1, 2, NaN (gives 0), 0 at speeds 1, 1, 3, 3 (3 = qd_max: not
# speeding); joint 2 torque -1 at speed 1
TAU = [[1.0, -1.0], [2.0, -1.0], [np.nan, -1.0], [0.0, 0.0]]
QD = [[1.0, 1.0], [1.0, 1.0], [3.0, 1.0], [3.0, 1.0]]
# the master off the slave by (0.1 k, 0.1 k) on tick k; the slave at rest at (1, 1)
Q_SLAVE = [[1.0, 1.0]] * 4
Q_MASTER = [[1.0 + 0.1 * k, 1.0 + 0.1 * k] for k in range(4)]
DAMPING = [0.5, 0.2]
# flow per tick: joint 1 (1+1)/2 0.1 = 0.1, (1+3)/2 0.1 = 0.2, 0.3; joint 2 0.1 each.
# work tau dq, cumulative from t = 0: joint 1 0, 0.1, 0.5, 0.5; joint 2 0, -0.1, -0.2, -0.3
# with B qd added (two-port): joint 1 (1.5, 2.5, 1.5) dq: 0, 0.15, 0.65, 1.1;
# joint 2 (-0.8) 0.1 per tick: 0, -0.08, -0.16, -0.24. Two arms: twice each.


def scheme_msgs(rows: list[dict]) -> list[tuple[int, dict]]:
    return [(i, {"t": float(T[i]), **r}) for i, r in enumerate(rows)]


def build(kind: str, config: dict | None = None, master_diag=None, slave_diag=None,
          scenario: str | None = "paper-sim"):
    meta = {"scheme": kind, "scheme_config": json.dumps(config or {"damping": DAMPING})}
    if scenario:
        meta["scenario"] = scenario
    m_topics = {"/master/scheme": scheme_msgs(master_diag)} if master_diag else {}
    s_topics = {"/slave/scheme": scheme_msgs(slave_diag)} if slave_diag else {}
    master = side(T, metadata=meta, extra_topics=m_topics, tau_cmd=TAU, qd=QD, q=Q_MASTER)
    slave = side(T, extra_topics=s_topics, tau_cmd=TAU, qd=QD, q=Q_SLAVE)
    return run(master, slave)


def test_features_of_each_scheme() -> None:
    assert schemes.run_features(build("wave")) == frozenset({"wave_energy"})
    assert schemes.run_features(build("tdpa")) == frozenset({"tdpa_energy"})
    assert schemes.run_features(build("pd")) == frozenset({"pd_energy"})
    assert "generator" in schemes.run_features(build("paper"))
    assert schemes.run_features(build("no-such-scheme")) == frozenset()


def test_the_tick_of_a_run() -> None:
    assert schemes._dt(build("wave")) == pytest.approx(DT)
    one = run(side(np.array([0.0])), side(np.array([0.0])))
    assert schemes._dt(one) == 0.001
    two = run(side(np.array([0.0, 0.25])), side(np.array([0.0, 0.25])))
    assert schemes._dt(two) == 0.25


def test_applied_torque_clips_zeroes_nan_and_cuts_speeding() -> None:
    tau_max, qd_max = np.array([20.0, 10.0]), np.array([3.0, 3.0])
    tau = np.array([[np.nan, 12.0], [-25.0, 0.5], [5.0, -0.5], [0.5, 0.0], [-1.0, -0.5]])
    qd = np.array([[0.0, 0.0], [0.0, 3.5], [3.0, -3.5], [-3.5, 3.5], [-3.0, 3.5]])
    got = schemes.applied_torque(tau, qd, tau_max, qd_max)
    assert got.tolist() == [[0.0, 10.0],     # NaN -> 0; 12 clipped to 10
                            [-20.0, 0.0],    # -25 clipped; 0.5 would speed up qd 3.5 > 3
                            [5.0, 0.0],      # qd 3 is not above the limit; -0.5 at -3.5 cut
                            [0.5, 0.0],      # 0.5 slows -3.5; 0 at 3.5 stays 0
                            [-1.0, -0.5]]    # qd -3 is not beyond -3; -0.5 slows 3.5


def test_applied_work_tick_by_tick() -> None:
    series = {"tau_cmd": np.array(TAU), "qd": np.array(QD), "q": np.zeros((4, 2))}
    ch, tot = schemes._applied_work(series, T, T, np.array([20.0, 10.0]),
                                    np.array([3.0, 3.0]), np.array(DAMPING))
    assert tot[:, 0] == pytest.approx([0.0, 0.1, 0.5, 0.5])
    assert tot[:, 1] == pytest.approx([0.0, -0.1, -0.2, -0.3])
    assert ch[:, 0] == pytest.approx([0.0, 0.15, 0.65, 1.1])
    assert ch[:, 1] == pytest.approx([0.0, -0.08, -0.16, -0.24])
    # on another time base: interpolated (the work of tick k counts from t(k + 1))
    ch, tot = schemes._applied_work(series, T, np.array([0.05, 0.25]),
                                    np.array([20.0, 10.0]), np.array([3.0, 3.0]),
                                    np.array(DAMPING))
    assert tot[:, 0] == pytest.approx([0.05, 0.5])
    assert ch[:, 1] == pytest.approx([-0.04, -0.2])


def test_applied_work_takes_out_gravity() -> None:
    # g(q) = (q1 + 1, 0): joint 1's torque counted is tau - 1 - q1 (q1 = 0, 0, 0, 0)
    series = {"tau_cmd": np.array(TAU), "qd": np.array(QD), "q": np.zeros((4, 2))}

    def gravity(q: np.ndarray) -> np.ndarray:
        return np.array([q[0] + 1.0, 0.0])

    _, tot = schemes._applied_work(series, T, T, np.array([20.0, 10.0]),
                                   np.array([3.0, 3.0]), np.zeros(2), gravity)
    # (1-1) 0.1, (2-1) 0.2, (0-1) 0.3: cumulative 0, 0, 0.2, -0.1
    assert tot[:, 0] == pytest.approx([0.0, 0.0, 0.2, -0.1])
    assert tot[:, 1] == pytest.approx([0.0, -0.1, -0.2, -0.3])


def test_applied_energy_series_of_both_arms() -> None:
    got = schemes.applied_energy_series(build("tdpa"))
    assert set(got) == {"two-port", "total"}
    assert got["two-port"][:, 0] == pytest.approx([0.0, -0.3, -1.3, -2.2])
    assert got["two-port"][:, 1] == pytest.approx([0.0, 0.16, 0.32, 0.48])
    assert got["total"][:, 0] == pytest.approx([0.0, -0.2, -1.0, -1.0])
    assert got["total"][:, 1] == pytest.approx([0.0, 0.2, 0.4, 0.6])


def test_applied_energy_series_needs_an_energy_scheme_its_limits_and_damping() -> None:
    assert schemes.applied_energy_series(build("paper")) == {}
    assert schemes.applied_energy_series(build("wave", scenario=None)) == {}
    assert schemes.applied_energy_series(build("wave", {"damping": [0.5]})) == {}
    # no damping in the config: B = 0, the two-port is the total
    got = schemes.applied_energy_series(build("wave", {"kind": "wave"}))
    assert got["two-port"] == pytest.approx(got["total"])


def test_applied_energy_takes_out_the_arm_models_gravity(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # an arm from a URDF: the scenario's model gives g(q) = (1, 0) (a stand-in model);
    # joint 1's torque counted on each arm is tau - 1: work (0) 0.1, (1) 0.2, (-1) 0.3
    from types import SimpleNamespace

    model = SimpleNamespace(gravity=lambda q: np.array([1.0, 0.0]))
    sc = SimpleNamespace(limits=SimpleNamespace(tau_max=(20.0, 10.0), qd_max=(3.0, 3.0)),
                         arm_model=model)
    monkeypatch.setattr(schemes, "run_scenario", lambda metadata: sc)
    got = schemes.applied_energy_series(build("wave"))
    assert got["total"][:, 0] == pytest.approx([0.0, 0.0, -0.4, 0.2])  # both arms
    assert got["total"][:, 1] == pytest.approx([0.0, 0.2, 0.4, 0.6])  # g_2 = 0


def test_pd_applied_margin() -> None:
    # V = Kp (q_m - q_s)^2 / 2 with Kp = (10, 0): 0, 0.05, 0.2, 0.45; applied work of
    # both arms, both joints: 2 (0.1 - 0.1, 0.5 - 0.2, 0.5 - 0.3) = 0, 0, 0.6, 0.4
    got = schemes.applied_energy_series(build("pd", {"damping": DAMPING, "kp": [10.0, 0.0]}))
    assert got["pd margin"] == pytest.approx([0.0, -0.05, -0.8, -0.85])
    got = schemes.applied_energy_series(build("pd", {"damping": DAMPING}))  # Kp = 0
    assert got["pd margin"] == pytest.approx([0.0, 0.0, -0.6, -0.4])


def test_wave_channel_energy_from_the_port_powers() -> None:
    # E = sum (P_m + P_s) dt: master 1, -1, 2, NaN (0); slave 0, 1, 0, 0
    # cumulative: master 0.1, 0, 0.2, 0.2; slave 0, 0.1, 0.1, 0.1; E 0.1, 0.1, 0.3, 0.3
    master = [{"power_in": 1.0, "clipped": 1}, {"power_in": -1.0, "clipped": 0},
              {"power_in": 2.0, "clipped": 2}, {"power_in": None, "clipped": np.nan}]
    slave = [{"power_in": 0.0, "clipped": 0}, {"power_in": 1.0, "clipped": 3},
             {"power_in": 0.0}, {"power_in": 0.0}]
    r = build("wave", master_diag=master, slave_diag=slave)
    assert schemes.energy_series(r)["wave channel energy E(t)"] == pytest.approx(
        [0.1, 0.1, 0.3, 0.3])
    got = schemes.scheme_metrics(r, (0.0, 1.0))
    assert got["scheme"] == "wave"
    assert got["wave_channel_energy_min"] == pytest.approx(0.1)
    assert got["wave_channel_energy_final"] == pytest.approx(0.3)
    assert got["wave_clipped_ticks"] == 6
    # applied, one two-port over both joints: 2 (-(1.1) + 0.24) at the end
    assert got["wave_applied_energy_min"] == pytest.approx(-2 * 0.86)
    assert got["wave_applied_total_energy_min"] == pytest.approx(-2 * 0.3)
    assert "tdpa_observer_energy_min" not in got and "pd_passivity_margin_min" not in got
    windowed = schemes.scheme_metrics(r, (0.1 - 5e-10, 0.2 + 5e-10))
    assert windowed["wave_channel_energy_min"] == pytest.approx(0.1)
    assert windowed["wave_channel_energy_final"] == pytest.approx(0.3)


def test_wave_channel_energy_needs_both_ports() -> None:
    r = build("wave", master_diag=[{"power_in": 1.0}] * 4)
    assert "wave channel energy E(t)" not in schemes.energy_series(r)
    r = build("wave", slave_diag=[{"power_in": 1.0}] * 4)
    assert "wave channel energy E(t)" not in schemes.energy_series(r)


def test_tdpa_observers_dissipation_and_pc_activity() -> None:
    # dissipated (cumulative): master 0, 0.2, 0.5, 0.6; slave 0.02, 0.07, 0.12, 0.17
    master = [{"observer_energy_0": w0, "observer_energy_1": 1.0, "dissipated": d,
               "pc_active": a}
              for w0, d, a in ((0.5, 0.0, 0), (0.2, 0.2, 1), (0.4, 0.5, 1), (0.9, 0.6, 0))]
    slave = [{"observer_energy_0": 1.0, "observer_energy_1": w1,
              "dissipated": 0.02 + 0.05 * k, "pc_active": 0}
             for k, w1 in enumerate((0.3, 0.25, 0.6, 0.7))]
    r = build("tdpa", master_diag=master, slave_diag=slave)
    series = schemes.energy_series(r)
    assert series["TDPA observer W, master joint 1"] == pytest.approx([0.5, 0.2, 0.4, 0.9])
    assert series["TDPA observer W, slave joint 2"] == pytest.approx([0.3, 0.25, 0.6, 0.7])
    got = schemes.scheme_metrics(r, (0.0, 0.3))
    assert got["tdpa_observer_energy_min"] == pytest.approx(0.2)
    # dissipated: value at the window's end less the value at its start (0 before it)
    assert got["tdpa_dissipated"] == pytest.approx(0.6 + (0.17 - 0.02))
    assert got["tdpa_pc_active_frac"] == pytest.approx(2 / 8)
    late = schemes.scheme_metrics(r, (0.2, 0.3))
    assert late["tdpa_observer_energy_min"] == pytest.approx(0.4)
    assert late["tdpa_dissipated"] == pytest.approx((0.6 - 0.5) + (0.17 - 0.12))
    assert late["tdpa_pc_active_frac"] == pytest.approx(1 / 4)
    edge = schemes.scheme_metrics(r, (0.1 + 5e-10, 0.3))
    assert edge["tdpa_pc_active_frac"] == pytest.approx(2 / 6)  # 0.1 within a nanosecond
    early = schemes.scheme_metrics(r, (0.0, 0.2))
    assert early["tdpa_pc_active_frac"] == pytest.approx(2 / 6)  # 0.3 is after it
    before = schemes.scheme_metrics(r, (-0.1, 0.3))
    assert before["tdpa_dissipated"] == pytest.approx(0.6 + 0.17)  # none before the log
    # applied: the smallest over joints and ticks of both arms' two-port (joint 1 at end)
    assert got["tdpa_applied_energy_min"] == pytest.approx(-2.2)
    assert got["tdpa_applied_total_energy_min"] == pytest.approx(-1.0)


def test_pc_activity_of_one_tick_on_one_side() -> None:
    master = [{"observer_energy_0": 0.5, "observer_energy_1": 0.5, "dissipated": 0.0,
               "pc_active": 1}] * 4
    got = schemes.scheme_metrics(build("tdpa", master_diag=master), (0.1, 0.1))
    assert got["tdpa_pc_active_frac"] == 1.0  # one tick logged, the PC active on it


def test_tdpa_without_diagnostics() -> None:
    got = schemes.scheme_metrics(build("tdpa"), (0.0, 1.0))
    assert "tdpa_observer_energy_min" not in got and "tdpa_dissipated" not in got
    assert got["tdpa_applied_energy_min"] == pytest.approx(-2.2)
    only_w = [{"observer_energy_0": 0.5, "observer_energy_1": 0.5}] * 4
    got = schemes.scheme_metrics(build("tdpa", master_diag=only_w), (0.0, 1.0))
    assert got["tdpa_observer_energy_min"] == 0.5 and got["tdpa_pc_active_frac"] == 0.0


def test_pd_passivity_margin_from_the_controllers_power() -> None:
    # E: master 1 W, slave 0.5 W each tick of 0.1 s: 0.15, 0.3, 0.45, 0.6;
    # V(0) - V(t) with Kp = (10, 0) and q_m - q_s = (0.1 k, 0): 0, -0.05, -0.2, -0.45
    config = {"damping": DAMPING, "kp": [10.0, 0.0]}
    r = build("pd", config, master_diag=[{"controller_power": 1.0}] * 4,
              slave_diag=[{"controller_power": 0.5}] * 4)
    margin = schemes.energy_series(r)["PD passivity margin V(0) - V(t) - E(t)"]
    assert margin == pytest.approx([-0.15, -0.35, -0.65, -1.05])
    got = schemes.scheme_metrics(r, (0.0, 0.2))
    assert got["pd_passivity_margin_min"] == pytest.approx(-0.65)
    assert got["pd_applied_margin_min"] == pytest.approx(-0.8)
    assert "wave_applied_energy_min" not in got and "tdpa_applied_energy_min" not in got
    bad_kp = build("pd", {"damping": DAMPING, "kp": [10.0]},
                   master_diag=[{"controller_power": 1.0}] * 4,
                   slave_diag=[{"controller_power": 0.5}] * 4)
    assert schemes.energy_series(bad_kp) == {}
    one_side = build("pd", config, master_diag=[{"controller_power": 1.0}] * 4)
    assert schemes.energy_series(one_side) == {}
    no_kp = build("pd", {"damping": DAMPING}, master_diag=[{"controller_power": 1.0}] * 4,
                  slave_diag=[{"controller_power": 0.5}] * 4)
    assert schemes.energy_series(no_kp)["PD passivity margin V(0) - V(t) - E(t)"] == \
        pytest.approx([-0.15, -0.3, -0.45, -0.6])


def test_arm_limits_and_an_empty_window() -> None:
    got = schemes.scheme_metrics(build("paper"), (0.0, 0.1))
    assert got == {"scheme": "paper", "arm_limits": {
        "master": {"qd_max": 1.0, "tau_cmd_max": 2.0},
        "slave": {"qd_max": 1.0, "tau_cmd_max": 2.0}}}
    assert schemes.scheme_metrics(build("paper"), (5.0, 6.0)) == {}
    r = build("paper")
    r.slave["qd"] = np.array(QD) * -2.0
    assert schemes.scheme_metrics(r, (0.0, 1.0))["arm_limits"]["slave"]["qd_max"] == 6.0


def test_runs_before_schemes_are_paper() -> None:
    r = build("paper")
    del r.master.metadata["scheme"]
    r.master.metadata["scheme_config"] = "not json"
    assert schemes.scheme_metrics(r, (0.0, 1.0))["scheme"] == "paper"


def test_transparency_against_a_reference_run() -> None:
    # the run's slave q is off the reference's by (0.3, 0.4) (norm 0.5) on one tick of
    # four and by (0, 0.1) on another; the master's by 1 everywhere; torques equal
    ref = build("paper")
    r = build("paper")
    r.slave["q"] = ref.slave["q"] + [[0.3, 0.4], [0.0, 0.0], [0.0, 0.1], [0.0, 0.0]]
    r.master.series["q"] = ref.master.series["q"] + [1.0, 0.0]
    got = schemes.transparency(r, ref, (0.0, 1.0))
    assert got["samples"] == 4
    assert got["slave_q_max"] == pytest.approx(0.5)
    assert got["slave_q_rms"] == pytest.approx(math.sqrt((0.25 + 0.01) / 4))
    assert got["master_q_rms"] == pytest.approx(1.0)
    assert got["master_q_max"] == pytest.approx(1.0)
    assert got["tau_op_max"] == 0.0 and got["tau_env_rms"] == 0.0


def test_transparency_interpolates_the_reference_and_keeps_to_its_span() -> None:
    # a reference on half-tick times, shifted: q_s,ref = 10 t; the run's q_s = 0
    t_ref = np.array([0.05, 0.15, 0.25])
    ref = run(side(t_ref, q=np.column_stack([10 * t_ref, 0 * t_ref])),
              side(t_ref, q=np.column_stack([10 * t_ref, 0 * t_ref])))
    r = build("paper")
    r.slave["q"] = np.zeros((4, 2))
    got = schemes.transparency(r, ref, (0.0, 1.0))
    # only the run's ticks 0.1 and 0.2 lie within the reference: distances 1.0 and 2.0
    assert got["samples"] == 2
    assert got["slave_q_max"] == pytest.approx(2.0)
    assert got["slave_q_rms"] == pytest.approx(math.sqrt((1.0 + 4.0) / 2))
    assert schemes.transparency(r, ref, (0.3, 1.0)) == {"samples": 0}
    edge = run(side(t_ref + 0.05 - 5e-10), side(t_ref + 0.05 - 5e-10))
    assert schemes.transparency(r, edge, (0.0, 1.0))["samples"] == 3  # 0.1 .. 0.3
