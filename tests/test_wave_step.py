"""The wave scheme's single tick against Niemeyer and Slotine's equations, written here.

Each test drives one side of :class:`~common.control.schemes.wave.WaveScheme` for a tick
or two on small hand-picked numbers and compares what it outputs (torque, the wave sent,
the energy reported, the slave's commanded motion) with the wave transformation
u = (b xd + F)/sqrt(2b), v = (b xd - F)/sqrt(2b) solved independently in the test (for the
slave a 2x2 linear solve of its PD loop and the transformation). Pure: no arm, no link.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control.node import NodeConfig, PeerSample
from common.control.params import ControlParams
from common.control.schemes.wave import WaveConfig, WaveScheme

DT = ControlParams().dt
B = (2.0, 0.5)
DAMP = (0.3, 0.7)
KP = (5.0, 3.0)
KD = (1.0, 0.5)
BIG_E = [1e6, 1e6]  # energy reported by the peer: enough that nothing is clipped


def cfg(role: str, arm_model: object = None) -> NodeConfig:
    return NodeConfig(role=role, params=ControlParams(), predictor="none", q0=(0.1, -0.2),
                      peer_q0=(0.3, 0.4), theta_hat0=(0.08, 0.01, 0.01), arm_model=arm_model)


def scheme(role: str, **kw: object) -> WaveScheme:
    opts: dict = {"b": B, "kp": KP, "kd": KD, "damping": DAMP, **kw}
    return WaveScheme(WaveConfig(**opts), cfg(role))


def sample(k: int, n: int, **x: list[float]) -> PeerSample:
    return PeerSample(k, [0.0, 0.0], [0.0, 0.0], n, -1, x=x)


def test_master_force_and_outgoing_wave_are_the_transformation() -> None:
    m = scheme("master")
    q, qd = [0.2, -0.1], [0.5, -1.5]
    v_in = [0.4, -0.2]
    rec = m.finish_tick(q, qd, [0.0, 0.0], sample(7, 3, q=[0.0, 0.0], v=v_in, E=BIG_E))
    for j in range(2):
        b = B[j]
        # the master port: velocity qd in, its wave u out; v = (b qd - F)/sqrt(2b) solved for F
        force = b * qd[j] - math.sqrt(2 * b) * v_in[j]
        u = (b * qd[j] + force) / math.sqrt(2 * b)
        assert m.payload["u"][j] == pytest.approx(u, rel=1e-12)
        assert rec.tau_cmd[j] == pytest.approx(-force - DAMP[j] * qd[j], rel=1e-12)
        assert m.payload["E"][j] == pytest.approx(0.5 * u * u * DT, rel=1e-12)
    power = sum((B[j] * qd[j] - math.sqrt(2 * B[j]) * v_in[j]) * qd[j] for j in range(2))
    assert m.diagnostic_values() == pytest.approx([power, 0.0], rel=1e-12)
    assert m.payload["q"] == q
    assert (rec.q, rec.qd, rec.tau_ext) == (q, qd, [0.0, 0.0])
    assert (rec.k, rec.n, rec.sample_k) == (0, 3, 7)
    assert all(math.isnan(x) for x in rec.e + rec.q_d + rec.qd_d)  # no reference at the master
    # the emitted energy accumulates over ticks
    m.finish_tick(q, qd, [0.0, 0.0], sample(8, 3, q=[0.0, 0.0], v=v_in, E=BIG_E))
    u0 = (B[0] * qd[0] + B[0] * qd[0] - math.sqrt(2 * B[0]) * v_in[0]) / math.sqrt(2 * B[0])
    assert m.payload["E"][0] == pytest.approx(2 * 0.5 * u0 * u0 * DT, rel=1e-12)
    assert m.k == 2


def slave_expected(x_sd: float, q: float, qd: float, u: float, j: int) -> tuple[float, ...]:
    """F_s and xd_sd from F = Kp (x_sd - q) + Kd (xd_sd - qd) and u = (b xd_sd + F)/sqrt(2b)."""
    b, kp, kd = B[j], KP[j], KD[j]
    a = np.array([[1.0, -kd], [1.0, b]])
    rhs = np.array([kp * (x_sd - q) - kd * qd, math.sqrt(2 * b) * u])
    force, xd_sd = np.linalg.solve(a, rhs)
    v = (b * xd_sd - force) / math.sqrt(2 * b)
    return float(force), float(xd_sd), float(v)


def test_slave_pd_loop_and_returned_wave_solve_the_two_equations() -> None:
    s = scheme("slave")
    q, qd = [0.15, -0.25], [0.3, 0.8]
    u_in = [0.6, -0.9]
    x_sd0 = [0.1, -0.2]  # q0: the commanded position starts at the arm
    rec = s.finish_tick(q, qd, [0.0, 0.0], sample(4, 2, q=[0.0, 0.0], u=u_in, E=BIG_E))
    power = 0.0
    for j in range(2):
        force, xd_sd, v = slave_expected(x_sd0[j], q[j], qd[j], u_in[j], j)
        assert rec.tau_cmd[j] == pytest.approx(force - DAMP[j] * qd[j], rel=1e-12)
        assert rec.qd_d[j] == pytest.approx(xd_sd, rel=1e-12)
        assert rec.q_d[j] == x_sd0[j]
        assert rec.e[j] == pytest.approx(q[j] - x_sd0[j], rel=1e-12)
        assert s.payload["v"][j] == pytest.approx(v, rel=1e-12)
        assert s.payload["E"][j] == pytest.approx(0.5 * v * v * DT, rel=1e-12)
        assert s.x_sd[j] == pytest.approx(x_sd0[j] + xd_sd * DT, rel=1e-12)
        power -= force * xd_sd
    assert s.diagnostic_values()[0] == pytest.approx(power, rel=1e-12)
    assert (rec.q, rec.qd, rec.n, rec.sample_k) == (q, qd, 2, 4)
    assert s.payload["q"] == q
    e_first = list(s.payload["E"])
    # the second tick tracks the integrated command
    x1 = list(s.x_sd)
    rec2 = s.finish_tick(q, qd, [0.0, 0.0], sample(5, 2, q=[0.0, 0.0], u=u_in, E=BIG_E))
    force, xd_sd, _ = slave_expected(x1[1], q[1], qd[1], u_in[1], 1)
    assert rec2.qd_d[1] == pytest.approx(xd_sd, rel=1e-12)
    assert rec2.q_d == x1
    assert rec2.tau_ext == [0.0, 0.0]
    _, _, v2 = slave_expected(x1[1], q[1], qd[1], u_in[1], 1)
    assert s.payload["E"][1] == pytest.approx(e_first[1] + 0.5 * v2 * v2 * DT, rel=1e-12)


def test_energy_limit_cuts_the_held_wave_to_what_was_received() -> None:
    m = scheme("master")
    q, qd = [0.0, 0.0], [0.0, 0.0]
    v_in = [2.0, -3.0]
    e_recv = [0.5 * 1.0 * DT, 0.5 * 9.0 * DT * 0.25]  # joint 0: 1^2 worth; joint 1: a quarter
    rec = m.finish_tick(q, qd, [0.0, 0.0], sample(1, 1, q=q, v=v_in, E=e_recv))
    # joint 0 may let out 0.5 w^2 dt = e_recv: w = 1 (sign kept); joint 1: w = -1.5
    v_out = [1.0, -1.5]
    for j in range(2):
        assert rec.tau_cmd[j] == pytest.approx(math.sqrt(2 * B[j]) * v_out[j], rel=1e-9)
    assert m.diagnostic_values()[1] == 2.0  # both joints were cut
    assert m.limiter.e_out == pytest.approx(e_recv, rel=1e-12)
    # the same sample again: nothing left to let out
    rec = m.finish_tick(q, qd, [0.0, 0.0], sample(1, 2, q=q, v=v_in, E=e_recv))
    assert rec.tau_cmd == pytest.approx([0.0, 0.0], abs=1e-12)
    # a wave within the energy is passed unchanged and not counted as clipped
    small = [0.01, 0.0]
    m.finish_tick(q, qd, [0.0, 0.0], sample(2, 1, q=q, v=small, E=[1.0, 1.0]))
    assert m.diagnostic_values()[1] == 0.0
    assert m.limiter.e_out[0] == pytest.approx(e_recv[0] + 0.5 * 0.01 ** 2 * DT, rel=1e-12)


def test_cut_within_the_sums_rounding_is_not_counted_as_clipped() -> None:
    m = scheme("master")
    z = [0.0, 0.0]
    e = 1.0
    w = math.sqrt(2 * e / DT) * (1 + 1e-13)  # asks a hair more than received (rounding)
    m.finish_tick(z, z, z, sample(1, 1, q=z, v=[w, 0.0], E=[e, 0.0]))
    assert m.diagnostic_values()[1] == 0.0
    # with nothing received, even a tiny request beyond 1e-18 J is a cut
    m2 = scheme("master")
    w2 = math.sqrt(2 * 2e-18 / DT)
    m2.finish_tick(z, z, z, sample(1, 1, q=z, v=[w2, 0.0], E=[0.0, 0.0]))
    assert m2.diagnostic_values()[1] == 1.0
    m3 = scheme("master")  # ... and one below it is rounding
    w3 = math.sqrt(2 * 0.5e-18 / DT)
    m3.finish_tick(z, z, z, sample(1, 1, q=z, v=[w3, 0.0], E=[0.0, 0.0]))
    assert m3.diagnostic_values()[1] == 0.0


def test_wave_filter_is_a_first_order_low_pass() -> None:
    fc = 0.5  # below 1 Hz: any positive cut-off turns the filter on
    m = scheme("master", filter_hz=fc)
    a = math.exp(-2 * math.pi * fc * DT)
    z = [0.0, 0.0]
    w = [1.0, -2.0]
    expect = [0.0, 0.0]
    for k in range(3):
        rec = m.finish_tick(z, z, z, sample(k, 1, q=z, v=w, E=BIG_E))
        expect = [a * e + (1 - a) * wj for e, wj in zip(expect, w, strict=True)]
        # qd = 0: tau = sqrt(2b) v_filtered
        assert rec.tau_cmd == pytest.approx([math.sqrt(2 * B[j]) * expect[j] for j in range(2)],
                                            rel=1e-12)
    # no sample this tick: nothing received, the filter state is kept
    rec = m.finish_tick(z, z, z, None)
    assert rec.tau_cmd == pytest.approx([0.0, 0.0], abs=1e-15)
    assert m.filtered == pytest.approx(expect, rel=1e-12)
    assert rec.n == -1 and rec.sample_k == -1


def test_drift_correction_adds_the_delayed_position_error_to_the_received_wave() -> None:
    g = 2.0
    s = scheme("slave", drift_gain=g)
    q, qd = [0.1, -0.2], [0.0, 0.0]  # at its commanded position: only the wave drives it
    peer_q = [0.5, -0.6]
    u_in = [0.2, 0.1]
    rec = s.finish_tick(q, qd, [0.0, 0.0], sample(1, 1, q=peer_q, u=u_in, E=BIG_E))
    for j in range(2):
        u = u_in[j] + math.sqrt(B[j] / 2) * g * (peer_q[j] - q[j])
        _, xd_sd, _ = slave_expected(q[j], q[j], qd[j], u, j)
        assert rec.qd_d[j] == pytest.approx(xd_sd, rel=1e-12)
    # before any sample the correction uses the peer's initial position
    s2 = scheme("slave", drift_gain=g)
    rec = s2.finish_tick(q, qd, [0.0, 0.0], None)
    u = math.sqrt(B[0] / 2) * g * (0.3 - 0.1)
    assert s2.limiter.e_recv == [0.0, 0.0]
    assert u > 0 and rec.qd_d[0] == 0.0  # nothing received: the limiter lets nothing out
    assert s2.diagnostic_values()[1] == 2.0  # ... and counts both joints' correction as cut


def test_first_sample_sent_and_declared_interface() -> None:
    m, s = scheme("master"), scheme("slave")
    out = m.begin_tick([1.0, 2.0])
    assert out.x == {"q": [0.1, -0.2], "u": [0.0, 0.0], "E": [0.0, 0.0]}
    assert out.k == 0 and out.peer_delay_steps == -1 and out.tau == [1.0, 2.0]
    assert s.begin_tick([0.0, 0.0]).x == {"q": [0.1, -0.2], "v": [0.0, 0.0], "E": [0.0, 0.0]}
    # the payload keys are what the other side reads
    assert set(WaveScheme.sends["master"]) == set(out.x)
    assert WaveScheme.diagnostic_names("slave", 2) == ("power_in", "clipped")
    assert len(m.diagnostic_values()) == len(WaveScheme.diagnostic_names("master", 2))
    assert "wave_energy" in WaveScheme.review_features


def test_defaults_and_gravity_compensation() -> None:
    c = WaveConfig()
    # the documented defaults: matched impedance and damping on the paper's arm
    assert c.b == (4.0, 2.25) and c.damping == (4.0, 2.25)
    assert c.kp == (40.0, 20.0) and c.kd == (4.0, 2.0)
    assert c.filter_hz == 0.0 and c.drift_gain == 0.0

    class Gravity:
        def gravity(self, q: list[float]) -> list[float]:
            return [10.0 * q[0], -3.0]

    m = WaveScheme(WaveConfig(b=B, kp=KP, kd=KD, damping=DAMP), cfg("master", Gravity()))
    q, qd = [0.2, 0.0], [0.1, 0.0]
    rec = m.finish_tick(q, qd, [0.0, 0.0], None)
    assert rec.tau_cmd[0] == pytest.approx(-B[0] * 0.1 - DAMP[0] * 0.1 + 2.0, rel=1e-12)
    assert rec.tau_cmd[1] == pytest.approx(-3.0, rel=1e-12)


@pytest.mark.parametrize(("key", "value", "accepted"), [
    ("filter_hz", -1.0, ">= 0"), ("drift_gain", float("nan"), ">= 0"),
    ("filter_hz", "fast", ">= 0"), ("b", (1.0, 0.0), "> 0"), ("kd", (1.0, -1.0), ">= 0"),
    ("damping", (1.0, float("inf")), ">= 0"), ("kp", 3.0, "list of numbers")])
def test_bad_options_name_the_key_and_what_is_accepted(key: str, value: object,
                                                      accepted: str) -> None:
    with pytest.raises(ValueError) as err:
        WaveConfig(**{key: value})
    message = err.value.args[0]
    assert message.startswith(key) and accepted in message
    given = str(list(value)) if isinstance(value, tuple) else repr(value)
    assert given in message  # the value given, as the user wrote it


def test_zero_filter_and_drift_are_accepted_and_length_is_checked() -> None:
    assert WaveConfig(kd=(0.0, 0.0), damping=(0.0, 0.0)).kd == (0.0, 0.0)
    with pytest.raises(ValueError, match=r"\[scheme\] b must have 2 entries"):
        WaveScheme(WaveConfig(b=(1.0,), kp=(1.0,), kd=(1.0,), damping=(1.0,)), cfg("master"))


def test_diagnostics_before_the_first_tick_are_zero() -> None:
    assert scheme("master").diagnostic_values() == [0.0, 0.0]
    assert scheme("slave", filter_hz=1.0).filtered == [0.0, 0.0]


def test_a_real_cut_smaller_than_the_energy_received_is_counted() -> None:
    m = scheme("master")
    z = [0.0, 0.0]
    # received 1 J, asked 1.5 J: cut by 0.5 J, far beyond the sums' rounding
    m.finish_tick(z, z, z, sample(1, 1, q=z, v=[math.sqrt(3.0 / DT), 0.0], E=[1.0, 0.0]))
    assert m.diagnostic_values()[1] == 1.0
    assert m.limiter.e_out[0] == pytest.approx(1.0, rel=1e-12)


def test_a_wave_of_the_wrong_length_is_not_silently_truncated() -> None:
    m = scheme("master", filter_hz=2.0)
    z = [0.0, 0.0]
    with pytest.raises(ValueError):
        m.finish_tick(z, z, z, sample(1, 1, q=z, v=[0.1, 0.2, 0.3], E=BIG_E))


@pytest.mark.parametrize("key", ["b", "kp", "kd", "damping"])
def test_gains_are_stored_as_tuples_of_floats(key: str) -> None:
    value = getattr(WaveConfig(**{key: [1, 2]}), key)
    assert value == (1.0, 2.0) and type(value) is tuple and type(value[0]) is float


def test_a_side_keeps_its_config() -> None:
    config = WaveConfig(b=B, kp=KP, kd=KD, damping=DAMP)
    side = WaveScheme(config, cfg("slave"))
    assert side.config is config and side.c is config
