"""The TDPA scheme's single tick against the passivity observer and controller, written here.

Per port and joint (Ryu, Kwon and Hannaford 2004; Artigas et al. 2011): the coupling force
F = Kp (q_peer - q) + Kd (qd_peer - qd), the power into the two-port P = -F qd, the energy
entering E_in = dt sum max(P, 0) sent to the peer, the observer W = E_in,peer - E_out, and
the controller's variable damper alpha = (F qd dt - W) / (qd^2 dt) when the output would
make W negative, F' = F - alpha qd. Computed here on small numbers; pure, no arm, no link.
"""

from __future__ import annotations

import pytest

from common.control.node import NodeConfig, PeerSample
from common.control.params import ControlParams
from common.control.schemes.tdpa import TdpaConfig, TdpaScheme

DT = ControlParams().dt
KP = (20.0, 8.0)
KD = (2.0, 0.5)
DAMP = (0.4, 0.3)


def tdpa(role: str = "master") -> TdpaScheme:
    cfg = NodeConfig(role=role, params=ControlParams(), predictor="none", q0=(0.1, -0.2),
                     peer_q0=(0.3, 0.4), theta_hat0=(0.08, 0.01, 0.01))
    return TdpaScheme(TdpaConfig(kp=KP, kd=KD, damping=DAMP), cfg)


def peer(k: int, q: list[float], qd: list[float], e: list[float], n: int = 2) -> PeerSample:
    return PeerSample(k, [0.0, 0.0], [0.0, 0.0], n, -1, x={"q": q, "qd": qd, "E": e})


def coupling(j: int, pq: float, pqd: float, q: float, qd: float) -> float:
    return KP[j] * (pq - q) + KD[j] * (pqd - qd)


def test_energy_entering_the_port_is_summed_and_sent() -> None:
    s = tdpa()
    q, qd = [0.5, 0.0], [1.0, -2.0]
    pq, pqd = [0.0, 0.1], [0.0, 0.0]
    rec = s.finish_tick(q, qd, [0.0, 0.0], peer(3, pq, pqd, [0.0, 0.0]))
    e_in = []
    for j in range(2):
        f = coupling(j, pq[j], pqd[j], q[j], qd[j])
        power_into_port = -f * qd[j]
        assert power_into_port > 0  # both joints push energy into the two-port
        e_in.append(power_into_port * DT)
        assert rec.tau_cmd[j] == pytest.approx(f - DAMP[j] * qd[j], rel=1e-12)
        assert s.port_effort[j] == pytest.approx(f, rel=1e-12)
    assert s.payload == {"q": q, "qd": qd, "E": pytest.approx(e_in, rel=1e-12)}
    assert s.diagnostic_values() == [0.0, 0.0, 0.0, 0.0]  # nothing left: W = 0, PC idle
    assert rec.q_d == pq and rec.qd_d == pqd  # the reference: the peer's delayed state
    assert rec.e == pytest.approx([q[j] - pq[j] for j in range(2)], rel=1e-12)
    assert (rec.n, rec.sample_k) == (2, 3)
    assert (rec.q, rec.qd, rec.tau_ext) == (q, qd, [0.0, 0.0])
    s.finish_tick(q, qd, [0.0, 0.0], peer(4, pq, pqd, [0.0, 0.0]))
    assert s.payload["E"] == pytest.approx([2 * e for e in e_in], rel=1e-12)


def test_passivity_controller_cuts_the_output_to_the_observer_energy() -> None:
    s = tdpa()
    q, qd = [0.0, 0.0], [0.5, -0.4]
    pq, pqd = [0.2, -0.3], [0.0, 0.0]
    w_peer = [1e-4, 3e-4]  # the peer's E_in, as received
    rec = s.finish_tick(q, qd, [0.0, 0.0], peer(1, pq, pqd, w_peer))
    dissipated = 0.0
    for j in range(2):
        f = coupling(j, pq[j], pqd[j], q[j], qd[j])
        out = f * qd[j] * DT
        assert out > w_peer[j]  # the output would make W negative: the PC acts
        alpha = (f * qd[j] * DT - w_peer[j]) / (qd[j] ** 2 * DT)  # Ryu et al. 2004 (11)
        f_pc = f - alpha * qd[j]
        assert s.port_effort[j] == pytest.approx(f_pc, rel=1e-9)
        assert rec.tau_cmd[j] == pytest.approx(f_pc - DAMP[j] * qd[j], rel=1e-9)
        dissipated += out - w_peer[j]
    w, diss, active = s.diagnostic_values()[:2], *s.diagnostic_values()[2:]
    assert w == pytest.approx([0.0, 0.0], abs=1e-15)  # W = 0 after the controller
    assert diss == pytest.approx(dissipated, rel=1e-12)
    assert active == 2.0
    assert s.payload["E"] == [0.0, 0.0]  # energy left the port: none entered
    # dissipated energy accumulates; the activity count is per tick
    s.finish_tick(q, qd, [0.0, 0.0], peer(2, pq, pqd, w_peer))
    assert s.diagnostic_values()[2] > dissipated
    assert s.diagnostic_values()[3] == 2.0
    assert s.diagnostic_values()[2] == pytest.approx(
        dissipated + sum(coupling(j, pq[j], 0.0, 0.0, qd[j]) * qd[j] * DT for j in range(2)),
        rel=1e-12)


def test_output_within_the_observer_energy_passes_unchanged() -> None:
    s = tdpa()
    q, qd = [0.0, 0.0], [0.5, -0.4]
    pq, pqd = [0.2, -0.3], [0.0, 0.0]
    w_peer = [1.0, 1.0]
    s.finish_tick(q, qd, [0.0, 0.0], peer(1, pq, pqd, w_peer))
    outs = [coupling(j, pq[j], pqd[j], q[j], qd[j]) * qd[j] * DT for j in range(2)]
    assert s.port_effort == pytest.approx([coupling(j, pq[j], pqd[j], q[j], qd[j])
                                           for j in range(2)], rel=1e-12)
    values = s.diagnostic_values()
    assert values[:2] == pytest.approx([1.0 - o for o in outs], rel=1e-12)  # W = E_in - E_out
    assert values[2:] == [0.0, 0.0]
    # an older, smaller cumulative energy arriving late changes nothing (it never decreases)
    s.finish_tick(q, [0.0, 0.0], [0.0, 0.0], peer(0, pq, pqd, [0.1, 0.1], n=5))
    assert s.observer.e_recv == [1.0, 1.0]


def test_before_any_sample_the_coupling_pulls_to_the_peers_initial_position() -> None:
    s = tdpa("slave")
    q, qd = [0.1, -0.2], [0.0, 0.0]
    rec = s.finish_tick(q, qd, [0.0, 0.0], None)
    assert rec.tau_cmd == pytest.approx([KP[0] * 0.2, KP[1] * 0.6], rel=1e-12)
    assert (rec.n, rec.sample_k) == (-1, -1)
    out = s.begin_tick([0.5, 0.5])
    assert out.x == {"q": q, "qd": qd, "E": [0.0, 0.0]}
    assert out.peer_delay_steps == -1 and out.k == 1


def test_interface_names_and_defaults() -> None:
    assert TdpaScheme.diagnostic_names("master", 3) == (
        "observer_energy_0", "observer_energy_1", "observer_energy_2", "dissipated",
        "pc_active")
    # the class table is the 2-joint case of the same names
    assert TdpaScheme.diagnostics["slave"] == TdpaScheme.diagnostic_names("slave", 2)
    assert TdpaScheme.sends["master"] == ("q", "qd", "E")
    assert "tdpa_energy" in TdpaScheme.review_features
    s = tdpa()
    assert s.begin_tick([0.0, 0.0]).x == {"q": [0.1, -0.2], "qd": [0.0, 0.0], "E": [0.0, 0.0]}
    c = TdpaConfig()
    assert (c.kp, c.kd, c.damping) == ((20.0, 10.0), (2.0, 1.0), (4.0, 2.25))
    assert c.architecture == "position-position"


def test_bad_options_name_the_key_and_what_is_accepted() -> None:
    with pytest.raises(ValueError) as err:
        TdpaConfig(architecture="position-force")
    assert str(err.value) == ("architecture 'position-force' is not implemented; "
                              "accepted: 'position-position'")
    with pytest.raises(ValueError, match=r"^kp entries must be finite and > 0"):
        TdpaConfig(kp=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"^kd entries must be finite and >= 0"):
        TdpaConfig(kd=(-1.0, 1.0))
    with pytest.raises(ValueError, match=r"^damping entries must be finite and >= 0"):
        TdpaConfig(damping=(-1.0, 1.0))
    assert TdpaConfig(kd=(0.0, 0.0), damping=(0.0, 0.0)).damping == (0.0, 0.0)
    cfg = NodeConfig(role="master", params=ControlParams(), predictor="none", q0=(0.0, 0.0),
                     peer_q0=(0.0, 0.0), theta_hat0=(0.08, 0.01, 0.01))
    with pytest.raises(ValueError, match=r"^\[scheme\] kp must have 2 entries"):
        TdpaScheme(TdpaConfig(kp=(1.0,), kd=(1.0,), damping=(1.0,)), cfg)


def test_output_exactly_equal_to_the_observer_energy_needs_no_controller() -> None:
    s = tdpa()
    q, qd = [0.0, 0.0], [0.5, -0.4]
    pq, pqd = [0.2, -0.3], [0.0, 0.0]
    # the peer reported exactly the energy this tick lets out (same float operations)
    exact = [coupling(j, pq[j], pqd[j], q[j], qd[j]) * qd[j] * DT for j in range(2)]
    s.finish_tick(q, qd, [0.0, 0.0], peer(1, pq, pqd, exact))
    assert s.diagnostic_values()[2:] == [0.0, 0.0]  # W reaches 0, not below: PC idle
    assert s.diagnostic_values()[:2] == [0.0, 0.0]


def test_fresh_side_reports_zero_and_keeps_its_config() -> None:
    s = tdpa()
    assert s.diagnostic_values() == [0.0, 0.0, 0.0, 0.0]
    assert s.port_effort == [0.0, 0.0]
    assert s.config is s.c and s.config.kp == KP


@pytest.mark.parametrize("key", ["kp", "kd", "damping"])
def test_gains_are_stored_as_tuples_of_floats(key: str) -> None:
    value = getattr(TdpaConfig(**{key: [1, 2]}), key)
    assert value == (1.0, 2.0) and type(value) is tuple and type(value[0]) is float
