"""The 7-DOF arms end to end (issue 25): the classic schemes on the Panda in lock-step
with their energy figures over all seven joints, and ``teleop up`` of ``panda-free`` over
the real relay: seven joints on the wire, the logs Foxglove draws the robot from, and the
Lemma 2/3 bounds for seven joints when the machine let the run meet their premise."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_lockstep_many
from log_checks import check_arm_log_is_foxglove_ready, check_panda_log
from rt_procs import finish, launch

from common.control.bounds import scenario_bounds
from common.lockstep import run_lockstep
from common.logs.mcap_read import read_mcap
from common.review.report import review
from common.scenario import load_scenario, scheme_override

N = 7
DURATION = 1.5
#: a short panda-free: the push from 0.1 s, 0.1 s delay each way
SHORT = [f"duration_s={DURATION}", "operator.t_start=0.1", "operator.t_end=4.1",
         "link.m2s.delay_ms=100", "link.s2m.delay_ms=100"]
CLASSIC = ("wave", "tdpa", "pd")


@pytest.fixture(scope="module")
def panda_scheme_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("panda_schemes")
    runs = {kind: root / kind for kind in CLASSIC}
    run_lockstep_many({kind: (load_scenario("panda-free", [*SHORT, *scheme_override(kind)]),
                              "proposed", out) for kind, out in runs.items()})
    return runs


def _scheme_topic(run: Path, role: str) -> list[dict]:
    return [m for _t, m in read_mcap(run / f"{role}.mcap").topics[f"/{role}/scheme"]]


def test_classic_schemes_on_the_panda_keep_their_energy_figures(
        panda_scheme_runs: dict[str, Path]) -> None:
    """Each classic scheme's passivity figure, over the 7 joints: wave E(t) >= 0, the
    TDPA observers W >= 0 after the PC, the PD margin >= 0 (all up to rounding)."""
    m = {kind: review(path) for kind, path in panda_scheme_runs.items()}
    for kind in CLASSIC:
        assert m[kind]["scheme"] == kind and m[kind]["run"]["valid"], m[kind]["run"]
        for role in ("master", "slave"):
            assert m[kind]["arm_limits"][role]["qd_max"] > 1e-3  # the operator moved it
    assert m["wave"]["wave_channel_energy_min"] >= -1e-9
    assert m["wave"]["wave_channel_energy_final"] > 0  # energy in flight in the delay
    assert m["tdpa"]["tdpa_observer_energy_min"] >= -1e-9
    assert m["pd"]["pd_passivity_margin_min"] >= -1e-9
    # at the torques the arms got: the schemes add the model's g(q) on a URDF arm, whose
    # work (potential energy, -0.2 J here if counted) is not the two-port's
    for kind in ("wave", "tdpa"):
        assert m[kind][f"{kind}_applied_energy_min"] >= -1e-6, kind
        assert m[kind][f"{kind}_applied_total_energy_min"] >= -1e-6, kind
    assert m["pd"]["pd_applied_margin_min"] >= -1e-6


def test_tdpa_observes_every_joint_of_the_panda(panda_scheme_runs: dict[str, Path]) -> None:
    """One passivity observer per joint and port, logged on ``/<role>/scheme``; the
    review's minimum is the minimum over all 2 x 7 of them, computed here from the raw
    log (it logged joints 1 and 2 only, and the review took NaN for the others)."""
    run = panda_scheme_runs["tdpa"]
    lows = []
    for role in ("master", "slave"):
        msgs = _scheme_topic(run, role)
        assert len(msgs) == int(DURATION / 0.001)
        w = np.array([[msg[f"observer_energy_{j}"] for j in range(N)] for msg in msgs])
        assert np.isfinite(w).all()
        assert f"observer_energy_{N}" not in msgs[-1]
        lows.append(float(w.min()))
        if role == "slave":  # the master's push sent energy through every joint's port
            assert (w.max(axis=0) > 0).all(), w.max(axis=0)
    assert review(run)["tdpa_observer_energy_min"] == min(lows)


@pytest.mark.parametrize("name", ["panda-free", "iiwa-free", "panda-contact"])
def test_safe_mode_gains_are_stable_on_each_joint(name: str) -> None:
    """A damping D on a joint of inertia M, integrated at dt, decays only while
    D dt / M < 2 (semi-implicit Euler: qd(k+1) = (1 - D dt / M) qd(k)); kept below 1 at
    the smallest M_jj over random states (from Pinocchio's crba, the truth)."""
    sc = load_scenario(name, [])
    rng = np.random.default_rng(25)
    q0 = np.array(sc.q0["slave"])
    m_min = np.min([np.diag(sc.arm_model.mass_matrix(list(q0 + rng.uniform(-1, 1, N))))
                    for _ in range(30)], axis=0)
    dt = sc.control.dt
    for key in ("hold_kd", "damping"):
        ratio = np.asarray(getattr(sc.safety, key)) * dt / m_min
        assert (ratio < 1.0).all(), (key, ratio)


def test_iiwa_holds_still_in_safe_mode() -> None:
    """The m2s delay steps from 100 to 300 ms at 1 s: the slave hears nothing for 200 ms,
    its watchdog (50 ms) holds it, and it resumes. The iiwa's wrist stays as slow as the
    operator's push makes it (about 0.15 rad/s; with the planar defaults' hold_kd it
    diverged to PyBullet's 100 rad/s cap)."""
    sets = ["duration_s=2.0", "operator.t_start=0.2", "operator.t_end=4.2",
            "link.s2m.delay_ms=100",
            'link.m2s.profile={kind = "step", times_s = [0.0, 1.0], delays_ms = [100.0, 300.0]}']
    fastest: list[float] = []
    run_lockstep(load_scenario("iiwa-free", sets), "proposed", None,
                 on_tick=lambda _m, s: fastest.append(max(abs(v) for v in s.qd)))
    assert len(fastest) == 2000 and max(fastest) < 1.0, max(fastest)


RT_DELAY_S = 0.2
RT_SETS = ["operator.t_start=0.5", "operator.t_end=4.5", f"link.m2s.delay_ms={RT_DELAY_S * 1e3:g}",
           f"link.s2m.delay_ms={RT_DELAY_S * 1e3:g}"]
TIMEOUT_S = 180


@pytest.mark.net
def test_up_panda_free_seven_joints_over_the_relay(tmp_path: Path) -> None:
    """``teleop up --scenario panda-free``: master and slave handshake with 7 joints and
    accept every message of the other; both logs are Foxglove-ready with the robot
    (joint states, link frames, the URDF); Lemma 2/3 bounds for 7 joints hold when the
    run met their premise (skipped with the measured reason when it did not)."""
    out = tmp_path / "run"
    cmd = ["up", "--scenario", "panda-free", "--duration", "3", "--out", str(out), "--quiet"]
    for kv in RT_SETS:
        cmd += ["--set", kv]
    finish(launch("common.cli", *cmd, cwd=tmp_path), TIMEOUT_S, "teleop up")
    m = json.loads((out / "metrics.json").read_text())
    motion, drawn = {}, {}
    for role in ("master", "slave"):
        meta = read_mcap(out / f"{role}.mcap").metadata["arm"]
        assert meta["n_joints"] == "7" and meta["arm_urdf"] == "panda"
        # the peer's 7-joint messages all accepted (only start-up hellos come late)
        rejected = dict(m["messages"][role]["rejected_by"])
        rejected.pop("late_hello", None)
        assert not rejected, m["messages"]
        counts = check_arm_log_is_foxglove_ready(out / f"{role}.mcap", role)
        assert counts[f"/{role}/robot_description"] == 1
        assert counts[f"/{role}/joints"] == counts[f"/{role}/tf"] > 0
        drawn[role] = counts[f"/{role}/tf"]
        motion[role] = check_panda_log(out / f"{role}.mcap", role)

    # what follows needs the loops on their deadlines and a near-constant delay: a
    # machine whose CPUs other programs take (a run started late, skipped ticks, the
    # watchdog's safe mode) does not give it; measured on the run, reported when not met
    missed = max(m["loop"][role]["missed_frac"] for role in ("master", "slave"))
    spread = max(m[d]["p99"] - m[d]["p50"] for d in ("delay_m2s", "delay_s2m"))
    losses = sum(m["realtime"]["peer_lost_events"].values())
    if missed > 0.05 or spread > 0.05 or losses:
        pytest.skip(f"premise of Lemma 2/3 not met on this machine during the run: "
                    f"{missed:.1%} ticks missed, delay p99 - p50 = {spread * 1e3:.0f} ms, "
                    f"peer lost {losses} time(s)")
    for role in ("master", "slave"):
        assert m["messages"][role]["received"] > 2000, m["messages"]
        assert motion[role] > 1e-3, motion  # the operator moved the master, the slave followed
        assert drawn[role] > 100, drawn  # 50 Hz of the ticks (a stalled loop writes fewer)
    b = scenario_bounds(load_scenario("panda-free", RT_SETS))
    assert math.isfinite(b["pred_err_md"]) and math.isfinite(b["pos_err"])
    assert m["pred_err_md_max"] <= b["pred_err_md"], (m["pred_err_md_max"], b)
    assert m["pos_sync_err_max"] <= b["pos_err"], (m["pos_sync_err_max"], b)
