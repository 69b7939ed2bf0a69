"""Every scheme in the lock-step engine with the real PyBullet arms (paper-contact, 0.5 s).

Each run goes through the whole pipeline (both sides' MCAP logs, then the review from
the files alone): the metrics are finite, the arms stay within limits, the
force-reflection metric is reported, the classic schemes' energy figures are within
their theory, the metrics a scheme does not have are absent, and the transparency
against the ``ideal`` run is zero for the ideal run itself.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import run_lockstep_many

from common.lockstep import run_lockstep
from common.review.report import compute_metrics, review
from common.review.run_data import load_run
from common.scenario import load_scenario, scheme_override

CLASSIC = ("wave", "tdpa", "pd")
ARM_QD_LIMIT = 2.0  # rad/s: far above what the operator asks for (~0.2 rad/s)
ARM_TAU_LIMIT = 20.0  # N m


@pytest.fixture(scope="module")
def contact_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("schemes")
    runs = {kind: root / kind for kind in (*CLASSIC, "ideal")}
    run_lockstep_many({kind: (load_scenario("paper-contact", scheme_override(kind)),
                              "proposed", out) for kind, out in runs.items()})
    return runs


@pytest.fixture(scope="module")
def reviews(contact_runs: dict[str, Path]) -> dict[str, dict]:
    return {kind: review(path) for kind, path in contact_runs.items()}


def _finite(d: dict) -> bool:
    for v in d.values():
        if isinstance(v, dict) and not _finite(v):
            return False
        if isinstance(v, float) and not math.isfinite(v):
            return False
    return True


@pytest.mark.parametrize("kind", (*CLASSIC, "ideal"))
def test_scheme_runs_paper_contact_to_the_end(kind: str, reviews: dict[str, dict]) -> None:
    m = reviews[kind]
    assert m["scheme"] == kind and m["run"]["scheme"] == kind
    assert m["window"][1] == pytest.approx(25.0, abs=2e-3)
    core = {k: v for k, v in m.items() if k not in ("notes", "run", "static_contact_window")}
    assert _finite(core), core
    for role in ("master", "slave"):
        assert m["arm_limits"][role]["qd_max"] < ARM_QD_LIMIT
        assert m["arm_limits"][role]["tau_cmd_max"] < ARM_TAU_LIMIT
    # the slave reached the wall and pushed it; the operator felt it
    assert m["contact"]["time_s"] > 5.0 and m["contact"]["losses_pushing"] == 0
    assert m["static_contact_window"] is not None
    assert 0.0 <= m["force_refl_err_max"] < 0.1  # N m, against tau_env of ~1.3 N m
    if kind in CLASSIC:  # no predictor, no generator: those metrics are absent, not zero
        for key in ("pred_err_md_max", "pred_err_sd_max", "gen_pos_sync_err_max",
                    "replica_err_max", "tracking_err_max", "lemma4_err_max"):
            assert key not in m
        assert "predictor" not in m["run"]
    else:
        assert m["pred_err_md_max"] < 1e-12  # zero delay: rhat is the peer's r


def test_energy_figures_within_theory(reviews: dict[str, dict]) -> None:
    wave, tdpa, pd = (reviews[k] for k in CLASSIC)
    assert wave["wave_channel_energy_min"] >= -1e-6
    assert wave["wave_channel_energy_final"] > 0  # the delay holds energy in flight
    assert tdpa["tdpa_observer_energy_min"] >= -1e-9
    assert tdpa["tdpa_dissipated"] > 0  # the passivity controller did act
    assert pd["pd_passivity_margin_min"] >= -1e-6
    for m, keys in ((wave, ("tdpa_observer_energy_min", "pd_passivity_margin_min")),
                    (tdpa, ("wave_channel_energy_min", "pd_passivity_margin_min")),
                    (pd, ("wave_channel_energy_min", "tdpa_observer_energy_min"))):
        assert not set(keys) & set(m)  # another scheme's figures are absent


def test_transparency_against_ideal(contact_runs: dict[str, Path]) -> None:
    ideal = contact_runs["ideal"]
    same = review(ideal, reference=ideal)["transparency"]
    assert same["slave_q_max"] == 0.0 and same["tau_op_max"] == 0.0
    run, ref = load_run(contact_runs["wave"]), load_run(ideal)
    tr = review(contact_runs["wave"], reference=ideal)["transparency"]
    # independent: the same distance computed here on the common lock-step time base
    d = ((run.slave["q"] - ref.slave["q"]) ** 2).sum(axis=1) ** 0.5
    assert tr["slave_q_max"] == pytest.approx(float(d.max()), rel=1e-12)
    assert tr["slave_q_rms"] == pytest.approx(float((d ** 2).mean() ** 0.5), rel=1e-12)
    assert tr["slave_q_max"] > 1e-3 and tr["samples"] == len(run.t)


def test_pd_synchronizes_under_constant_delay(tmp_path: Path) -> None:
    """paper-sim (operator stops at 5 s), 0.5 s each way. With the default gains Lee and
    Spong's condition holds: the arms synchronize and come to rest. With Kp beyond it the
    condition no longer guarantees passivity (the port test in test_schemes.py shows the
    generated energy); the loop still converges, oscillating and far slower, because the
    damping keeps the linearized loop delay-independent with these small inertias
    (B^2 + 2 B Kv >= 2 m Kp, ``pd_linear_critical_delay``), not because any positive gains
    would do (test_pd_stability.py runs a counterexample)."""
    gains = {"holds": [7.0, 4.0], "beyond": [40.0, 20.0]}
    run_lockstep_many({label: (load_scenario("paper-sim", [*scheme_override("pd"),
                                                           f"scheme.kp={kp}", "duration_s=25"]),
                               "proposed", tmp_path / label) for label, kp in gains.items()})
    out = {}
    for label in gains:
        run = load_run(tmp_path / label)
        out[label] = (compute_metrics(run, (20.0, 25.0)), compute_metrics(run))
    late, whole = out["holds"]
    assert late["pos_sync_err_max"] < 1e-9 and late["vel_sync_err_max"] < 1e-9
    assert whole["pd_passivity_margin_min"] >= -1e-9
    late_b, _ = out["beyond"]
    assert late_b["pos_sync_err_max"] < 1e-2  # converging ...
    assert late_b["pos_sync_err_max"] > 1e3 * late["pos_sync_err_max"]  # ... much slower


def test_paper_scheme_keeps_the_core_figures(tmp_path: Path) -> None:
    sc = load_scenario("paper-sim", scheme_override("paper"))
    run_lockstep(sc, "proposed", tmp_path)
    m = review(tmp_path)
    assert (round(m["pred_err_md_max"], 5), round(m["pos_sync_err_max"], 4),
            round(m["gen_pos_sync_err_max"], 4), round(m["vel_sync_err_max"], 4)) == \
        (0.07228, 0.0485, 0.0483, 0.0749)
    assert m["scheme"] == "paper" and "wave_channel_energy_min" not in m
