"""The teleoperation schemes: each one's defining property against an independent computation.

A small pure harness drives both sides of a scheme (two decoupled 2-joint arms, double
integrators, an operator torque at the master and a stiff wall at the slave) over the
test's own random channel: delay, jitter, loss, duplication and reordering, with the
receiver keeping the newest sample by tick as the engines do. The energies are computed
here from what the schemes output (torques, velocities, commanded velocities), not from
their internal counters:

* ``wave``: the channel's energy E(t) = sum (F_m qd_m - F_s xd_sd) dt never goes below zero
  (what leaves never exceeds what entered; no initial storage), for any delay and jitter;
  without the energy limit, held samples under jitter do create energy (the test can fail);
* ``tdpa``: each port's passivity observer W = E_in,peer(as received) - E_out >= 0 after the
  controller; with the controller switched off the delayed coupling goes active;
* ``pd``: the energy a prescribed slow anti-phase motion draws from the delayed coupling
  matches the closed form, and changes sign where Lee and Spong's condition
  B >= Kp (T_1 + T_2)/2 says; in closed loop (PyBullet, lock-step) the arms synchronize
  once the operator lets go.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path

import pytest

from common.control.node import NodeConfig, PeerSample, TeleopNode
from common.control.params import ControlParams
from common.control.schemes import SCHEMES, make_scheme, scheme_config
from common.control.schemes.base import EnergyLimiter
from common.control.schemes.pd import PdConfig, pd_conditions
from common.errors import ScenarioError
from common.scenario import load_scenario

DT = 0.001
INERTIA = (0.12, 0.02)
WALL = 0.3  # joint-1 position of the slave's wall
WALL_K = 400.0


def node_cfg(role: str, nominal_delay: int = 0) -> NodeConfig:
    return NodeConfig(role=role, params=ControlParams(), predictor="proposed",
                      q0=(0.0, 0.5), peer_q0=(0.0, 0.5), theta_hat0=(0.08, 0.01, 0.01),
                      nominal_peer_delay_steps=nominal_delay)


class Channel:
    """The test's own link: per message a delay (ticks), maybe lost or duplicated."""

    def __init__(self, base: int, jitter: int, loss: float, dup: float, seed: int) -> None:
        self.base, self.jitter, self.loss, self.dup = base, jitter, loss, dup
        self.rng = random.Random(seed)
        self.queue: list[tuple[int, object]] = []

    def send(self, k: int, msg: object) -> None:
        copies = 0 if self.rng.random() < self.loss else 1
        if copies and self.rng.random() < self.dup:
            copies = 2
        for _ in range(copies):
            d = self.base + (self.rng.randint(0, self.jitter) if self.jitter else 0)
            self.queue.append((k + d, msg))

    def deliver(self, k: int) -> list:
        out = [m for t, m in self.queue if t <= k]
        self.queue = [(t, m) for t, m in self.queue if t > k]
        return out


class Newest:
    def __init__(self) -> None:
        self.sample: PeerSample | None = None

    def update(self, msgs: list, k: int) -> PeerSample | None:
        for m in msgs:
            if self.sample is None or m.k > self.sample.k:
                self.sample = PeerSample(m.k, m.r, m.tau, 0, m.peer_delay_steps, x=m.x)
        if self.sample is not None:
            self.sample.n = k - self.sample.k
        return self.sample


def operator(t: float) -> list[float]:
    """A hand pushing joint 1 towards the wall and joint 2 back and forth, then letting go."""
    if t > 6.0:
        return [0.0, 0.0]
    return [1.2 * math.sin(0.8 * t) + 0.3 * math.sin(7.0 * t), 0.4 * math.sin(2.3 * t)]


def run_pair(table: dict, ticks: int, channel: dict, seed: int = 1, hook=None) -> list[dict]:
    """Both sides of a scheme over the test channel; per tick what each side output."""
    m = make_scheme(table, node_cfg("master", channel["base"]))
    s = make_scheme(table, node_cfg("slave", channel["base"]))
    if hook is not None:
        hook(m, s)
    m2s = Channel(seed=seed, **channel)
    s2m = Channel(seed=seed + 100, **channel)
    at_m, at_s = Newest(), Newest()
    qm, qdm, qs, qds = [0.0, 0.5], [0.0, 0.0], [0.0, 0.5], [0.0, 0.0]
    rows = []
    for k in range(ticks):
        t = k * DT
        tau_op = operator(t)
        pen = qs[0] - WALL
        tau_env = [WALL_K * pen if pen > 0 else 0.0, 0.0]
        m2s.send(k, m.begin_tick(tau_op))
        s2m.send(k, s.begin_tick(tau_env))
        pm, ps = at_m.update(s2m.deliver(k), k), at_s.update(m2s.deliver(k), k)
        rm = m.finish_tick(list(qm), list(qdm), tau_op, pm)
        rs = s.finish_tick(list(qs), list(qds), tau_env, ps)
        rows.append({"k": k, "qd_m": list(qdm), "qd_s": list(qds), "tau_m": rm.tau_cmd,
                     "tau_s": rs.tau_cmd, "xd_sd": rs.qd_d, "pm": pm and pm.k,
                     "ps": ps and ps.k})
        for j in range(2):  # semi-implicit Euler: the arms
            qdm[j] += DT * (rm.tau_cmd[j] + tau_op[j]) / INERTIA[j]
            qds[j] += DT * (rs.tau_cmd[j] - tau_env[j]) / INERTIA[j]
            qm[j] += DT * qdm[j]
            qs[j] += DT * qds[j]
    return rows


CHANNELS = {
    "constant 0.5 s": {"base": 500, "jitter": 0, "loss": 0.0, "dup": 0.0},
    "jitter 0..80 ms, reordering": {"base": 100, "jitter": 80, "loss": 0.0, "dup": 0.0},
    "jitter, 20 % loss, 5 % duplicates": {"base": 50, "jitter": 200, "loss": 0.2, "dup": 0.05},
}


def wave_channel_energy(rows: list[dict], damping: tuple[float, ...]) -> list[float]:
    """E(k) from the outputs: F_m = -(tau_m + B qd_m), F_s = tau_s + B qd_s."""
    e, out = 0.0, []
    for r in rows:
        for j in range(2):
            f_m = -(r["tau_m"][j] + damping[j] * r["qd_m"][j])
            f_s = r["tau_s"][j] + damping[j] * r["qd_s"][j]
            e += (f_m * r["qd_m"][j] - f_s * r["xd_sd"][j]) * DT
        out.append(e)
    return out


@pytest.mark.parametrize("options", [{}, {"filter_hz": 5.0, "drift_gain": 1.0}],
                         ids=["plain", "filter+drift"])
@pytest.mark.parametrize("channel", list(CHANNELS), ids=list(CHANNELS))
def test_wave_channel_never_gives_more_energy_than_it_got(channel: str, options: dict) -> None:
    table = {"kind": "wave", **options}
    damping = scheme_config(table).damping
    rows = run_pair(table, 8000, CHANNELS[channel])
    energy = wave_channel_energy(rows, damping)
    entered = sum(max(0.0, -(r["tau_m"][0] + damping[0] * r["qd_m"][0]) * r["qd_m"][0])
                  for r in rows) * DT
    assert entered > 1e-3  # the operator really put energy through the channel
    assert min(energy) >= -1e-9, min(energy)
    assert max(abs(v) for r in rows for v in r["qd_s"]) < 10.0


@pytest.mark.parametrize("limited", [True, False], ids=["energy limit", "no limit"])
def test_wave_held_sample_gives_out_at_most_the_energy_sent(limited: bool) -> None:
    """One wave sample arrives (its sender reports the energy it carried), then a burst of
    losses: the slave holds it. What leaves through the slave's port, sum F_s xd_sd dt
    computed from its outputs, stays within what was sent; holding the sample without the
    energy limit lets out many times that (the test can fail)."""
    slave = make_scheme({"kind": "wave"}, node_cfg("slave"))
    if not limited:
        slave.limiter = _Unlimited(2)
    b, damping = slave.c.b, slave.c.damping
    u = [0.5, -0.3]
    sent = sum(0.5 * x * x * DT for x in u)
    sample = PeerSample(0, [], [0.0, 0.0], 0, 0, x={"q": [0.0, 0.5], "u": u,
                                                    "E": [0.5 * x * x * DT for x in u]})
    q, qd = [0.0, 0.5], [0.0, 0.0]
    out = 0.0
    for k in range(300):
        sample.n = k
        rec = slave.finish_tick(list(q), list(qd), [0.0, 0.0], sample)
        for j in range(2):
            f_s = rec.tau_cmd[j] + damping[j] * qd[j]
            out += f_s * rec.qd_d[j] * DT
            assert abs(rec.qd_d[j]) < 10 * max(abs(x) for x in u) / math.sqrt(min(b))
    if limited:
        assert out <= sent * (1 + 1e-9)
        assert out > 0.2 * sent  # it did let the energy through
    else:
        assert out > 10 * sent


def tdpa_observer(rows: list[dict], damping: tuple[float, ...]) -> list[float]:
    """Each port's W = E_in of the peer as of the sample held - E_out, per tick (min)."""
    e_in = {"m": [0.0, 0.0], "s": [0.0, 0.0]}
    e_out = {"m": [0.0, 0.0], "s": [0.0, 0.0]}
    hist = {"m": [], "s": []}  # cumulative E_in after each tick's finish
    lows = []
    for r in rows:
        for side, tau, qd in (("m", r["tau_m"], r["qd_m"]), ("s", r["tau_s"], r["qd_s"])):
            for j in range(2):
                force = tau[j] + damping[j] * qd[j]  # the coupling's force after the PC
                p_in = -force * qd[j] * DT
                if p_in >= 0:
                    e_in[side][j] += p_in
                else:
                    e_out[side][j] -= p_in
            hist[side].append(list(e_in[side]))
        for side, peer, held in (("m", "s", r["pm"]), ("s", "m", r["ps"])):
            # the sample sent at tick h carries the E_in after the peer's tick h - 1
            got = hist[peer][held - 1] if held is not None and held >= 1 else [0.0, 0.0]
            lows.append(min(got[j] - e_out[side][j] for j in range(2)))
    return lows


@pytest.mark.parametrize("channel", list(CHANNELS), ids=list(CHANNELS))
def test_tdpa_observer_energy_stays_non_negative_after_the_controller(channel: str) -> None:
    table = {"kind": "tdpa"}
    damping = scheme_config(table).damping
    rows = run_pair(table, 8000, CHANNELS[channel])
    lows = tdpa_observer(rows, damping)
    assert min(lows) >= -1e-9, min(lows)
    assert max(abs(v) for r in rows for v in r["qd_s"]) > 0.05  # the slave did follow


def test_tdpa_without_the_passivity_controller_goes_active() -> None:
    """Switched off (all energy deemed available), the delayed coupling's output exceeds
    the input the observer has seen: the same observer computed here goes negative."""
    def no_pc(m, s) -> None:
        for side in (m, s):
            side.observer = _Unlimited(2)

    table = {"kind": "tdpa", "kp": [60.0, 20.0], "damping": [0.5, 0.2]}
    damping = scheme_config(table).damping
    rows = run_pair(table, 8000, CHANNELS["constant 0.5 s"], hook=no_pc)
    assert min(tdpa_observer(rows, damping)) < -1e-3


class _Unlimited(EnergyLimiter):
    def available(self, j: int) -> float:
        return math.inf


# -- PD plus damping ------------------------------------------------------------------------


def pd_port_power(cfg: PdConfig, delay: int, amp: float, omega: float, seconds: float) -> float:
    """Average power the pd controllers deliver to arms that move as qd_m = -qd_s = amp sin
    w t (prescribed: the arms are velocity sources), over whole periods after the start."""
    table = {"kind": "pd", "kp": list(cfg.kp), "kv": list(cfg.kv), "damping": list(cfg.damping)}
    m = make_scheme(table, node_cfg("master", delay))
    s = make_scheme(table, node_cfg("slave", delay))
    ch_m, ch_s = Channel(delay, 0, 0, 0, 1), Channel(delay, 0, 0, 0, 2)
    at_m, at_s = Newest(), Newest()
    q_m, q_s = [0.0, 0.5], [0.0, 0.5]
    ticks = int(seconds / DT)
    period = int(round(2 * math.pi / omega / DT))
    start = ticks - (ticks - 2 * delay) // period * period  # whole periods at the end
    energy = 0.0
    for k in range(ticks):
        v = amp * math.sin(omega * k * DT)
        qd_m, qd_s = [v, v], [-v, -v]
        ch_m.send(k, m.begin_tick([0.0, 0.0]))
        ch_s.send(k, s.begin_tick([0.0, 0.0]))
        rm = m.finish_tick(list(q_m), qd_m, [0.0, 0.0], at_m.update(ch_s.deliver(k), k))
        rs = s.finish_tick(list(q_s), qd_s, [0.0, 0.0], at_s.update(ch_m.deliver(k), k))
        if k >= start:
            energy += sum(rm.tau_cmd[j] * qd_m[j] + rs.tau_cmd[j] * qd_s[j]
                          for j in range(2)) * DT
        for j in range(2):
            q_m[j] += qd_m[j] * DT
            q_s[j] += qd_s[j] * DT
    return energy / ((ticks - start) * DT) / 2  # per joint (both joints move alike)


def pd_power_closed_form(kp: float, kv: float, b: float, amp: float, omega: float,
                         t: float) -> float:
    """Average power delivered per joint pair for qd_m = -qd_s = A sin w t, T_1 = T_2 = T:
    Kp A^2 sin(wT)/w - B A^2 - Kv A^2 (1 + cos wT) (worked out in ``pd.py``'s doc), for the
    sampled loop: a sample is used one tick after it was taken (T + dt) and the spring's
    forward-Euler sum adds Kp A^2 dt."""
    t = t + DT
    return (kp * amp ** 2 * (math.sin(omega * t) / omega + DT) - b * amp ** 2
            - kv * amp ** 2 * (1 + math.cos(omega * t)))


@pytest.mark.parametrize("kp, expect_passive", [(6.0, True), (7.9, True), (8.2, False),
                                                (16.0, False)])
def test_pd_energy_matches_the_condition(kp: float, expect_passive: bool) -> None:
    """B = 4, T = 0.5 s each way: passive iff Kp <= B / T = 8 (slow motion is the worst)."""
    delay, b, amp, omega = 500, 4.0, 0.2, 0.4
    cfg = PdConfig(kp=(kp, kp), kv=(0.0, 0.0), damping=(b, b))
    cond = pd_conditions(cfg, 0.5, 0.5)
    assert cond["passivity_holds"] is expect_passive
    assert cond["joints"][0]["passivity_max_kp"] == pytest.approx(8.0)
    measured = pd_port_power(cfg, delay, amp, omega, 2 * math.pi / omega + 2.0)
    expected = pd_power_closed_form(kp, 0.0, b, amp, omega, delay * DT)
    assert measured == pytest.approx(expected, rel=0.02, abs=2e-5)
    assert (measured <= 0) is expect_passive  # energy generated only beyond the condition


def test_pd_velocity_coupling_dissipates_as_computed() -> None:
    cfg = PdConfig(kp=(10.0, 10.0), kv=(2.0, 2.0), damping=(4.0, 4.0))
    measured = pd_port_power(cfg, 500, 0.2, 1.0, 4 * math.pi + 2.0)
    assert measured == pytest.approx(pd_power_closed_form(10.0, 2.0, 4.0, 0.2, 1.0, 0.5),
                                     rel=0.02, abs=2e-5)


def test_pd_conditions_of_the_default_gains() -> None:
    cond = pd_conditions(PdConfig(), 0.5, 0.5)
    needed = [j["passivity_damping_needed"] for j in cond["joints"]]
    assert needed == pytest.approx([3.5, 2.0])  # Kp (T1 + T2)/2 with Kp = (7, 4)
    assert cond["passivity_holds"] and cond["nuno2009_holds"]
    assert not pd_conditions(PdConfig(), 1.0, 1.0)["passivity_holds"]


# -- registry and the paper scheme ----------------------------------------------------------


def test_registry_builds_every_scheme_and_names_bad_keys() -> None:
    assert {"paper", "ideal", "wave", "tdpa", "pd"} <= set(SCHEMES)
    paper = make_scheme({}, node_cfg("master"))
    assert isinstance(paper, TeleopNode) and type(paper).wire_version == 1
    ideal = make_scheme({"kind": "ideal"}, node_cfg("slave", 500))
    assert ideal.cfg.predictor == "none" and ideal.cfg.nominal_peer_delay_steps == 0
    for kind in ("wave", "tdpa", "pd"):
        cls = SCHEMES[kind]
        assert cls.wire_version == 2 and cls.sends["master"] and cls.sends["slave"]
    with pytest.raises(ValueError, match=r"\[scheme\] kind=wave: unknown key\(s\) \['bb'\]"):
        make_scheme({"kind": "wave", "bb": 1.0}, node_cfg("master"))
    with pytest.raises(ValueError, match="choose one of"):
        make_scheme({"kind": "smith"}, node_cfg("master"))
    with pytest.raises(ValueError, match="b entries must be finite and > 0"):
        scheme_config({"kind": "wave", "b": [1.0, -1.0]})


def test_scheme_choice_in_the_scenario(tmp_path: Path) -> None:
    sc = load_scenario("paper-sim", ['scheme.kind="wave"', "scheme.b=[2.0, 1.0]"])
    assert sc.scheme_kind == "wave" and sc.scheme["b"] == [2.0, 1.0]
    # another kind drops the file's [scheme] keys (they belong to the old kind) ...
    f = tmp_path / "wave.toml"
    f.write_text('duration_s = 1.0\n[scheme]\nkind = "wave"\nb = [2.0, 1.0]\n')
    assert load_scenario(str(f), ['scheme.kind="pd"']).scheme == {"kind": "pd"}
    assert load_scenario(str(f), ['scheme.kind="wave"']).scheme["b"] == [2.0, 1.0]
    # ... but is refused after an override of a scheme key it would drop silently
    for late_kind in (['scheme.kind="ideal"'], ['scheme.kind="pd"']):
        with pytest.raises(ScenarioError, match=r"comes after scheme\.b.*before the scheme"):
            load_scenario("paper-sim", ['scheme.kind="wave"', "scheme.b=[2.0, 1.0]",
                                        *late_kind])
    # the same kind again keeps them; ideal replaces the link by a perfect one
    sc = load_scenario("paper-sim", ['scheme.kind="wave"', "scheme.b=[2.0, 1.0]",
                                     'scheme.kind="wave"'])
    assert sc.scheme == {"kind": "wave", "b": [2.0, 1.0]}
    sc = load_scenario("paper-sim", ['scheme.kind="ideal"'])
    assert sc.scheme == {"kind": "ideal"}
    assert sc.nominal_delay_steps("m2s") == 0 and sc.nominal_delay_steps("s2m") == 0
    assert load_scenario("paper-sim").nominal_delay_steps("m2s") == 500
    with pytest.raises(ScenarioError, match=r"\[scheme\] kp must have 2 entries"):
        load_scenario("paper-sim", ['scheme.kind="pd"', "scheme.kp=[1.0]"])
    with pytest.raises(ScenarioError, match="kp must be a list of numbers, one per joint"):
        load_scenario("paper-sim", ['scheme.kind="tdpa"', 'scheme.kp="five"'])


def test_paper_scheme_is_the_node_tick_for_tick() -> None:
    """`paper` is TeleopNode: the same records for the same inputs."""
    cfg = replace(node_cfg("master", 3), predictor="proposed")
    a, b = TeleopNode(cfg), make_scheme({"kind": "paper"}, cfg)
    for k in range(50):
        tau = [0.3 * math.sin(k / 7), 0.1]
        oa, ob = a.begin_tick(tau), b.begin_tick(tau)
        assert oa == ob
        peer = PeerSample(max(0, k - 3), [0.01 * k, 0.2], [0.0, 0.1], min(k, 3), 3)
        ra = a.finish_tick([0.01, 0.5], [0.0, 0.0], tau, peer)
        rb = b.finish_tick([0.01, 0.5], [0.0, 0.0], tau, peer)
        assert ra == rb
