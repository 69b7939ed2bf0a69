"""The PD scheme's tick and its delay conditions against Lee and Spong / Nuno et al., by hand.

The law per joint (Lee and Spong 2006; Nuno et al. 2008, 2009)
tau = -Kp (q - q_peer(t - T)) - Kv (qd - qd_peer(t - T)) - B qd, the passivity condition
B >= Kp (T_1 + T_2)/2, Nuno et al. 2009's 4 B^2 > (T_1^2 + T_2^2) Kp^2 (Kv = 0), and the
linear analysis' crossing frequency and critical delay, checked against the characteristic
equation m s^2 + (B + Kv) s + Kp -/+ (Kv s + Kp) e^{-sT} = 0 evaluated in the test.
"""

from __future__ import annotations

import cmath
import math

import pytest

from common.control.node import NodeConfig, PeerSample
from common.control.params import ControlParams
from common.control.schemes.pd import PdConfig, PdScheme, pd_conditions, pd_linear_critical_delay

KP = (7.0, 4.0)
KV = (2.0, 0.5)
DAMP = (1.5, 0.25)


def pd(role: str = "master", arm_model: object = None) -> PdScheme:
    cfg = NodeConfig(role=role, params=ControlParams(), predictor="none", q0=(0.1, -0.2),
                     peer_q0=(0.3, 0.4), theta_hat0=(0.08, 0.01, 0.01), arm_model=arm_model)
    return PdScheme(PdConfig(kp=KP, kv=KV, damping=DAMP), cfg)


def test_torque_is_the_delayed_pd_coupling_plus_damping() -> None:
    s = pd()
    q, qd = [0.5, -0.1], [1.0, -2.0]
    pq, pqd = [0.2, 0.3], [0.4, 0.6]
    rec = s.finish_tick(q, qd, [0.0, 0.0],
                        PeerSample(9, [0.0, 0.0], [0.0, 0.0], 4, -1, x={"q": pq, "qd": pqd}))
    tau = [-KP[j] * (q[j] - pq[j]) - KV[j] * (qd[j] - pqd[j]) - DAMP[j] * qd[j]
           for j in range(2)]
    assert rec.tau_cmd == pytest.approx(tau, rel=1e-12)
    assert s.diagnostic_values() == pytest.approx([tau[0] * qd[0] + tau[1] * qd[1]], rel=1e-12)
    assert s.payload == {"q": q, "qd": qd}
    assert rec.q_d == pq and rec.qd_d == pqd
    assert (rec.k, rec.n, rec.sample_k) == (0, 4, 9)
    assert (rec.q, rec.qd, rec.tau_ext) == (q, qd, [0.0, 0.0])
    # without a new sample the last one is held
    rec = s.finish_tick(q, qd, [0.0, 0.0], None)
    assert rec.tau_cmd == pytest.approx(tau, rel=1e-12)
    assert (rec.k, rec.n, rec.sample_k) == (1, -1, -1)


def test_before_any_sample_the_peer_rests_at_its_initial_position() -> None:
    s = pd("slave")
    out = s.begin_tick([0.0, 0.0])
    assert out.x == {"q": [0.1, -0.2], "qd": [0.0, 0.0]}
    rec = s.finish_tick([0.1, -0.2], [0.0, 0.0], [0.0, 0.0], None)
    assert rec.tau_cmd == pytest.approx([KP[0] * 0.2, KP[1] * 0.6], rel=1e-12)


def test_gravity_of_a_loaded_arm_is_added() -> None:
    class Gravity:
        def gravity(self, q: list[float]) -> list[float]:
            return [1.0, 2.0 * q[1]]

    s = pd("master", Gravity())
    rec = s.finish_tick([0.3, 0.4], [0.0, 0.0], [0.0, 0.0], None)
    assert rec.tau_cmd == pytest.approx([1.0, 0.8], rel=1e-12)


def test_interface_defaults_and_bad_options() -> None:
    assert PdScheme.sends == {"master": ("q", "qd"), "slave": ("q", "qd")}
    assert PdScheme.diagnostic_names("master", 2) == ("controller_power",)
    assert "pd_energy" in PdScheme.review_features
    c = PdConfig()
    assert (c.kp, c.kv, c.damping) == ((7.0, 4.0), (2.0, 1.0), (4.0, 2.25))
    with pytest.raises(ValueError, match=r"^kv entries must be finite and >= 0"):
        PdConfig(kv=(-1.0, 0.0))
    with pytest.raises(ValueError, match=r"^damping entries must be finite and >= 0"):
        PdConfig(damping=(-1.0, 0.0))
    with pytest.raises(ValueError, match=r"^kp entries must be finite and > 0"):
        PdConfig(kp=(0.0, 1.0))
    assert PdConfig(kv=(0.0, 0.0), damping=(0.0, 0.0)).kv == (0.0, 0.0)
    cfg = NodeConfig(role="master", params=ControlParams(), predictor="none", q0=(0.0, 0.0),
                     peer_q0=(0.0, 0.0), theta_hat0=(0.08, 0.01, 0.01))
    with pytest.raises(ValueError, match=r"^\[scheme\] kp must have 2 entries"):
        PdScheme(PdConfig(kp=(1.0,), kv=(1.0,), damping=(1.0,)), cfg)


def test_conditions_per_joint_by_hand() -> None:
    t1, t2 = 0.2, 0.6
    cfg = PdConfig(kp=(5.0, 10.0), kv=(1.0, 0.0), damping=(2.0, 3.0))
    out = pd_conditions(cfg, t1, t2)
    j0, j1 = out["joints"]
    # joint 0: B = 2 >= 5 * 0.4 = 2 (on the boundary: passive)
    assert j0["passivity_damping_needed"] == pytest.approx(2.0, rel=1e-12)
    assert j0["passivity_holds"] and j0["holds"]
    assert j0["passivity_max_kp"] == pytest.approx(2 * 2.0 / 0.8, rel=1e-12)
    assert j0["nuno2009_lhs"] == pytest.approx(16.0) and not j0["nuno2009_applies"]
    assert j0["nuno2009_rhs"] == pytest.approx((0.04 + 0.36) * 25.0, rel=1e-12)
    assert j0["nuno2009_holds"]  # 16 > 10
    # joint 1: B = 3 < 10 * 0.4 = 4, Kv = 0: Nuno 36 > 0.4 * 100 = 40 fails too
    assert not j1["passivity_holds"] and j1["nuno2009_applies"]
    assert j1["nuno2009_lhs"] == pytest.approx(36.0) and not j1["nuno2009_holds"]
    assert not j1["holds"]
    assert (j0["joint"], j1["joint"], j1["kp"], j1["kv"], j1["damping"]) == (0, 1, 10.0, 0.0,
                                                                             3.0)
    assert not out["holds"] and not out["passivity_holds"] and not out["nuno2009_holds"]
    assert out["delays_s"] == {"m2s": t1, "s2m": t2}
    assert "linear" not in j0
    # Nuno et al. alone saves a joint with Kv = 0: B = 3.3, 4 B^2 = 43.56 > 40, B < 4
    out = pd_conditions(PdConfig(kp=(10.0,), kv=(0.0,), damping=(3.3,)), t1, t2)
    assert out["holds"] and not out["passivity_holds"] and out["nuno2009_holds"]
    # ... but not with Kv > 0 (the 2009 result is for P + damping)
    out = pd_conditions(PdConfig(kp=(10.0,), kv=(0.1,), damping=(3.3,)), t1, t2)
    assert not out["holds"]
    # zero delay: every damping passes, no largest gain
    out = pd_conditions(PdConfig(kp=(10.0,), kv=(0.0,), damping=(0.0,)), 0.0, 0.0)
    assert out["joints"][0]["passivity_max_kp"] is None and out["passivity_holds"]
    assert not out["nuno2009_holds"]  # 0 > 0 is false: the 2009 condition is strict


def characteristic(m: float, b: float, kp: float, kv: float, s: complex, t: float,
                   sign: float) -> complex:
    return m * s * s + (b + kv) * s + kp + sign * (kv * s + kp) * cmath.exp(-s * t)


def test_critical_delay_is_a_root_of_the_characteristic_equation_on_the_imaginary_axis() -> None:
    m, b, kp, kv = 0.12, 0.5, 40.0, 0.3
    lin = pd_linear_critical_delay(m, b, kp, kv)
    w, tc = lin["omega"], lin["critical_delay_s"]
    assert not lin["delay_independent"]
    # |P(jw)| = |Q(jw)|: m^2 w^4 ... solved here from the magnitudes
    p = complex(kp - m * w * w, (b + kv) * w)
    q = complex(kp, kv * w)
    assert abs(p) == pytest.approx(abs(q), rel=1e-9)
    s = 1j * w
    residual = min(abs(characteristic(m, b, kp, kv, s, tc, sg)) for sg in (1.0, -1.0))
    assert residual < 1e-9 * abs(q)
    # the smallest such delay: no mode has its crossing at a smaller positive delay
    for sg in (1.0, -1.0):
        for k in range(1, 200):
            t = tc * k / 200
            assert abs(characteristic(m, b, kp, kv, s, t, sg)) > 1e-6 * abs(q)


def test_conditions_carry_the_linear_verdict_at_the_mean_delay() -> None:
    cfg = PdConfig(kp=(40.0, 20.0), kv=(0.0, 0.0), damping=(0.5, 0.3))
    inertia = (0.1715, 0.0167)
    tcs = [pd_linear_critical_delay(inertia[j], cfg.damping[j], cfg.kp[j], 0.0)
           ["critical_delay_s"] for j in range(2)]
    # a mean delay between the two joints' critical delays (13 and 17 ms): joint 0 crosses first
    assert tcs[0] < tcs[1]
    t_mean = 0.5 * (tcs[0] + tcs[1])
    out = pd_conditions(cfg, 2 * t_mean - 0.001, 0.001, inertia)  # (T1 + T2)/2 = t_mean
    lin0, lin1 = out["joints"][0]["linear"], out["joints"][1]["linear"]
    assert lin1["inertia"] == inertia[1] and lin1["stable"] and not lin0["stable"]
    assert lin1["critical_delay_s"] == tcs[1] and lin0["omega"] is not None
    just_below = pd_conditions(cfg, 2 * tcs[0] * 0.999, 0.0, inertia)["joints"][0]["linear"]
    assert just_below["stable"]
    # a delay-independent joint is stable at any delay
    out = pd_conditions(PdConfig(kp=(1.0,), kv=(0.0,), damping=(4.0,)), 5.0, 5.0, (0.1,))
    assert out["joints"][0]["linear"]["stable"]
    assert out["joints"][0]["linear"]["critical_delay_s"] is None


def test_delay_independence_is_exactly_b2_plus_2_b_kv_at_least_2_m_kp() -> None:
    m, kp, kv = 0.5, 4.0, 1.0
    # B^2 + 2 B Kv = 2 m Kp = 4  <=>  B = -1 + sqrt(5)
    b_edge = -1.0 + math.sqrt(5.0)
    assert pd_linear_critical_delay(m, b_edge * (1 + 1e-9), kp, kv)["delay_independent"]
    low = pd_linear_critical_delay(m, b_edge * (1 - 1e-3), kp, kv)
    assert not low["delay_independent"]
    w2 = (2 * m * kp - (b_edge * (1 - 1e-3)) ** 2 - 2 * b_edge * (1 - 1e-3) * kv) / m ** 2
    assert low["omega"] == pytest.approx(math.sqrt(w2), rel=1e-12)
    edge = pd_linear_critical_delay(1.0, 2.0, 2.0, 0.0)  # w^2 = 0 exactly: no crossing
    assert edge == {"delay_independent": True, "omega": None, "critical_delay_s": None}


def test_at_the_critical_delay_itself_the_loop_is_not_stable() -> None:
    """A root on the imaginary axis: not asymptotically stable (the verdict is strict)."""
    cfg = PdConfig(kp=(40.0,), kv=(0.0,), damping=(0.5,))
    tc = pd_linear_critical_delay(0.1715, 0.5, 40.0, 0.0)["critical_delay_s"]
    assert (tc + tc) / 2.0 == tc
    assert not pd_conditions(cfg, tc, tc, (0.1715,))["joints"][0]["linear"]["stable"]


def test_fresh_side_reports_zero_and_keeps_its_config() -> None:
    s = pd()
    assert s.diagnostic_values() == [0.0]
    assert s.config is s.c and s.config.kp == KP


@pytest.mark.parametrize("key", ["kp", "kv", "damping"])
def test_gains_are_stored_as_tuples_of_floats(key: str) -> None:
    value = getattr(PdConfig(**{key: [1, 2]}), key)
    assert value == (1.0, 2.0) and type(value) is tuple and type(value[0]) is float


def test_conditions_of_gain_vectors_of_unequal_length_are_an_error() -> None:
    with pytest.raises(ValueError):
        pd_conditions(PdConfig(kp=(1.0, 2.0), kv=(0.0,), damping=(1.0, 1.0)), 0.1, 0.1)
