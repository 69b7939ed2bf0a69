"""Lock-step engine: determinism, zero delay, varying delay and adaptation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from conftest import run_lockstep_many

from common.lockstep import run_lockstep
from common.review.report import compute_metrics
from common.review.run_data import load_run
from common.scenario import load_scenario

ZERO = ["link.m2s.delay_ms=0", "link.s2m.delay_ms=0", "duration_s=6"]


def test_zero_delay_all_predictors_give_identical_generators(tmp_path: Path) -> None:
    sc = load_scenario("paper-sim", ZERO)
    names = ("proposed", "conventional", "none")
    run_lockstep_many({name: (sc, name, tmp_path / name) for name in names})
    runs = {name: load_run(tmp_path / name) for name in names}
    ref = runs["none"]
    for name in ("proposed", "conventional"):
        for side in ("master", "slave_raw"):
            for key in ("q_d", "qd_d", "r"):
                np.testing.assert_allclose(getattr(runs[name], side)[key],
                                           getattr(ref, side)[key], rtol=0, atol=1e-12)
        # with zero delay every prediction is the current remote value
        m = compute_metrics(runs[name])
        assert m["pred_err_md_max"] < 1e-12 and m["pred_err_sd_max"] < 1e-12


def test_seeded_runs_are_deterministic(tmp_path: Path) -> None:
    sc = load_scenario("paper-sim", ["duration_s=3", "link.m2s.jitter.sigma_ms=20",
                                     "link.m2s.in_order=false", "link.s2m.loss.p=0.05"])
    a = run_lockstep(sc, "proposed", tmp_path / "a")
    b = run_lockstep(sc, "proposed", tmp_path / "b")
    assert a.lost == b.lost and a.lost["s2m"] > 0
    ra, rb = load_run(tmp_path / "a"), load_run(tmp_path / "b")
    np.testing.assert_array_equal(ra.master["q"], rb.master["q"])
    np.testing.assert_array_equal(ra.slave["rhat"], rb.slave["rhat"])


def test_varying_delay_is_measured_per_tick(tmp_path: Path) -> None:
    """A sinusoidal delay profile: the n used by the slave follows the profile."""
    sc = load_scenario("paper-sim", [
        "duration_s=8", "link.m2s.profile.kind=\"sinusoid\"", "link.m2s.profile.mean_ms=300",
        "link.m2s.profile.amplitude_ms=100", "link.m2s.profile.period_s=2.0"])
    run_lockstep(sc, "proposed", tmp_path / "v")
    run = load_run(tmp_path / "v")
    n = run.slave_raw["n"][:, 0]
    t = run.slave_raw.t
    late = t > 1.0
    assert n[late].min() >= 195 and n[late].max() <= 405
    assert n[late].max() - n[late].min() > 150
    from common.control.bounds import scenario_bounds

    m = compute_metrics(run)
    # within Lemma 3's bound for the longest delay of the profile (400 ms each way)
    longest = load_scenario("paper-sim", ["link.m2s.delay_ms=400"])
    assert m["pos_sync_err_max"] < scenario_bounds(longest)["pos_err"]


def test_adaptation_makes_tracking_converge() -> None:
    """The adaptive controller alone tracking a rich trajectory on the PyBullet arm:
    with adaptation (9) the tracking error decays and theta_hat moves toward the
    URDF's true theta; with the adaptation gain at ~0 it does not."""
    import math

    from common.control.adaptive import AdaptiveImpedanceController
    from common.control.params import ControlParams
    from common.world.sim_arm import PyBulletArm
    from common.world.urdf import load_link_params

    true = np.array(load_link_params().theta())

    def track(gamma: float) -> tuple[float, float, np.ndarray]:
        p = ControlParams(gamma=(gamma, gamma, gamma))
        ctrl = AdaptiveImpedanceController(p, (0.08, 0.01, 0.01), tau_ext_sign=-1.0)
        arm = PyBulletArm([0.0, 0.5])
        errs = []
        try:
            for k in range(20000):
                t = k * 0.001
                w = (1.3, 2.1)
                q_d = [0.6 * math.sin(w[0] * t), 0.5 + 0.7 * math.sin(w[1] * t)]
                qd_d = [0.6 * w[0] * math.cos(w[0] * t), 0.7 * w[1] * math.cos(w[1] * t)]
                qdd_d = [-0.6 * w[0] ** 2 * math.sin(w[0] * t),
                         -0.7 * w[1] ** 2 * math.sin(w[1] * t)]
                q, qd = arm.state()
                out = ctrl.step(q, qd, q_d, qd_d, qdd_d, [0.0, 0.0])
                arm.step(out.tau)
                errs.append(math.hypot(*out.e))
        finally:
            arm.close()
        e = np.array(errs)
        return float(e[1000:3000].mean()), float(e[-2000:].mean()), np.array(ctrl.theta_hat)

    early, late, theta = track(20.0)
    _, late_fixed, theta_fixed = track(1e-9)
    assert late < 0.3 * early
    assert late < 0.7 * late_fixed
    assert np.linalg.norm(theta - true) < 0.5 * np.linalg.norm(theta_fixed - true)


def test_replicas_exact_when_forces_act_before_the_first_message(tmp_path: Path) -> None:
    """The operator pushes from 0.1 s, before anything has crossed the 0.5 s delay: each
    side's replica must still equal the other side's actual prediction at every tick."""
    sc = load_scenario("paper-sim", ["duration_s=5", "operator.t_start=0.1",
                                     "operator.t_end=4.1"])
    names = ("proposed", "conventional", "none")
    run_lockstep_many({name: (sc, name, tmp_path / name) for name in names})
    for name in names:
        m = compute_metrics(load_run(tmp_path / name))
        assert m["replica_err_max"]["master"] < 1e-12, name
        assert m["replica_err_max"]["slave"] < 1e-12, name
        if name == "proposed":
            assert m["pred_err_sd_max"] < 1e-12  # tau_env = 0: rhat_sd is exact
