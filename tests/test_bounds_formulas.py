"""Lemma 2 (20)(21) and Lemma 3 (25) of the paper on hand-picked inputs, computed here.

Lemma 2: c_j = rho_j (1 - exp(-K_j T / Mbar_j)) / K_j; ||rtilde|| <= sqrt(sum c_j^2).
Lemma 3: the smallest C_j = sum_i gamma_i^2 c_i^2 over the gammas that make the LMI (25)
feasible, found here by a numerical minimization (scipy) of the Schur-complement
condition alpha^2 > 4 sum_i b_i^2 / gamma_i^2, independent of the closed form the module
uses; then ||q_m - q_s|| <= sqrt(sum_j C_j / lam_j^2), ||qd_m - qd_s|| <= sqrt(sum_j 4 C_j).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from common.control.bounds import (
    BoundInputs,
    compute_bounds,
    lemma2_c,
    lmi_check,
    lmi_matrix,
    scenario_bounds,
)
from common.scenario import load_scenario

INP = BoundInputs(k=(3.0, 2.0), mbar_m=(1.5, 0.8), mbar_s=(1.2, 0.6), lam=(2.0, 5.0),
                  t_m=0.3, t_s=0.2, rho_op=(0.9, 0.4), rho_env=(0.5, 0.0),
                  c_op=(1.0, 0.3), c_env=(0.2, 0.0))


def lemma3_min(alpha: float, b: list[float], c: list[float]) -> float:
    """min sum gamma_i^2 c_i^2 s.t. sum b_i^2 / gamma_i^2 <= alpha^2 / 4, by SLSQP on
    log gamma^2 (terms with c_i = 0 drop out: their gamma can grow without cost)."""
    idx = [i for i, ci in enumerate(c) if ci > 0]

    def cost(x: np.ndarray) -> float:
        return float(sum(math.exp(xi) * c[i] ** 2 for xi, i in zip(x, idx, strict=True)))

    def slack(x: np.ndarray) -> float:
        return alpha ** 2 / 4 - sum(b[i] ** 2 / math.exp(xi) for xi, i in zip(x, idx,
                                                                             strict=True))

    res = minimize(cost, np.zeros(len(idx)), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": slack}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert res.success
    return float(res.fun)


def test_lemma2_constants_by_hand() -> None:
    assert lemma2_c(0.9, 3.0, 1.5, 0.3) == pytest.approx(0.9 * (1 - math.exp(-0.6)) / 3.0,
                                                          rel=1e-14)
    b = compute_bounds(INP)
    c_m = [0.9 * (1 - math.exp(-3.0 * 0.3 / 1.5)) / 3.0, 0.4 * (1 - math.exp(-2.0 * 0.3 / 0.8)) / 2]
    c_s = [0.5 * (1 - math.exp(-3.0 * 0.2 / 1.2)) / 3.0, 0.0]
    assert b["c_m"] == pytest.approx(c_m, rel=1e-12)
    assert b["c_s"] == pytest.approx(c_s, rel=1e-12)
    assert b["pred_err_md"] == pytest.approx(math.hypot(*c_m), rel=1e-12)
    assert b["pred_err_sd"] == pytest.approx(math.hypot(*c_s), rel=1e-12)
    assert b["delays_s"] == {"m2s": 0.3, "s2m": 0.2}


def test_lemma3_bounds_are_the_minimum_over_feasible_gammas() -> None:
    b = compute_bounds(INP)
    c_m, c_s = b["c_m"], b["c_s"]
    mins = []
    for j in range(2):
        k, mm, ms = INP.k[j], INP.mbar_m[j], INP.mbar_s[j]
        alpha = 2 * k * (1 / mm + 1 / ms)
        coef = [1 / mm, 1 / ms, k / mm, k / ms]
        mins.append(lemma3_min(alpha, coef, [INP.c_op[j], INP.c_env[j], c_m[j], c_s[j]]))
        ch = b["lmi"][j]
        assert ch["joint"] == j and ch["alpha"] == pytest.approx(alpha, rel=1e-12)
        assert ch["negative_definite"] and max(ch["eigenvalues"]) < 0
        # the gammas found make the LMI (25) negative definite, rebuilt here
        m = np.zeros((5, 5))
        m[0, 0] = 1 - alpha * ch["p"]
        for i in range(4):
            m[0, i + 1] = m[i + 1, 0] = ch["p"] * coef[i]
            m[i + 1, i + 1] = -ch["gamma2"][i]
        assert np.max(np.linalg.eigvalsh(m)) < 0
        assert ch["C_numeric"] == pytest.approx(ch["C_closed_form"], rel=1e-3)
        assert ch["C_numeric"] >= ch["C_closed_form"]  # a hair inside the optimum
    assert b["C"] == pytest.approx(mins, rel=1e-6)
    assert b["pos_err"] == pytest.approx(math.sqrt(mins[0] / 4.0 + mins[1] / 25.0), rel=1e-6)
    assert b["vel_err"] == pytest.approx(math.sqrt(4 * (mins[0] + mins[1])), rel=1e-6)
    assert b["lmi_ok"]


def test_lmi_matrix_of_unequal_vectors_is_an_error() -> None:
    with pytest.raises(ValueError):
        lmi_matrix(3.0, [1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0], 0.5)


def test_lmi_matrix_layout() -> None:
    m = lmi_matrix(3.0, [1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], 0.5)
    expect = np.array([[-0.5, 0.5, 1.0, 1.5, 2.0], [0.5, -5, 0, 0, 0], [1.0, 0, -6, 0, 0],
                       [1.5, 0, 0, -7, 0], [2.0, 0, 0, 0, -8]])
    assert np.array_equal(m, expect)


def test_lmi_check_with_every_constant_zero_but_one() -> None:
    """Inactive terms (c_i = 0) get a large gamma: still negative definite, C from one term."""
    inp = dataclasses.replace(INP, rho_op=(0.0, 0.0), rho_env=(0.0, 0.0), c_op=(0.0, 0.0),
                              c_env=(0.7, 0.0))
    ch = lmi_check(inp, 0)
    alpha = 2 * 3.0 * (1 / 1.5 + 1 / 1.2)
    # one active term: C = 4 (c b)^2 / alpha^2 with b = 1/Mbar_s
    assert ch["C_closed_form"] == pytest.approx(4 * (0.7 / 1.2) ** 2 / alpha ** 2, rel=1e-12)
    assert ch["negative_definite"]
    assert ch["C_numeric"] == pytest.approx(ch["C_closed_form"], rel=2e-3)
    # the inactive ones take each a share margin * target of the budget alpha^2/4 (1 - margin)
    coef = [1 / 1.5, 1 / 1.2, 3.0 / 1.5, 3.0 / 1.2]
    target = alpha ** 2 / 4 * (1 - 1e-4)
    for i in (0, 2, 3):
        assert coef[i] ** 2 / ch["gamma2"][i] == pytest.approx(1e-4 * target, rel=1e-9)
    assert coef[1] ** 2 / ch["gamma2"][1] == pytest.approx(target * (1 - 3e-4), rel=1e-9)
    assert ch["p"] == pytest.approx(alpha / (2 * target), rel=1e-9)
    # a different margin moves the gammas (and C) by about that much
    tight = lmi_check(inp, 0, margin=1e-2)
    assert tight["C_numeric"] > ch["C_numeric"] * 1.005
    # no constant at all: C = 0, the bounds are zero
    none = dataclasses.replace(inp, c_env=(0.0, 0.0))
    b = compute_bounds(none)
    assert b["C"] == [0.0, 0.0] and b["pos_err"] == 0.0 and b["lmi_ok"]


def test_lmi_ok_needs_both_definiteness_and_the_closed_form() -> None:
    b = compute_bounds(INP)
    assert b["lmi_ok"] and len(b["lmi"]) == 2


def test_inputs_from_the_scenario() -> None:
    sc = load_scenario("paper-sim", ["link.m2s.delay_ms=300"])
    inp = BoundInputs.from_scenario(sc)
    assert inp.k == sc.control.k and inp.mbar_m == sc.control.mbar == inp.mbar_s
    assert inp.lam == sc.control.lam
    assert inp.t_m == pytest.approx(0.3) and inp.t_s == pytest.approx(0.5)
    assert inp.rho_op == tuple(sc.bounds["rho_op"]) and inp.c_op == tuple(sc.bounds["c_op"])
    assert inp.rho_env == tuple(sc.bounds["rho_env"])
    assert inp.c_env == tuple(sc.bounds["c_env"])
    assert scenario_bounds(sc) == compute_bounds(inp)
    # a constant left out counts as zero
    bare = dataclasses.replace(sc, bounds={"rho_op": [1.0, 1.0]})
    inp = BoundInputs.from_scenario(bare)
    assert inp.c_op == (0.0, 0.0) and inp.rho_env == (0.0, 0.0) and inp.c_env == (0.0, 0.0)
    full = dataclasses.replace(sc, bounds={"rho_op": [1.0, 2.0], "c_op": [3.0, 4.0],
                                           "rho_env": [5.0, 6.0], "c_env": [7.0, 8.0]})
    inp = BoundInputs.from_scenario(full)
    assert (inp.rho_op, inp.c_op, inp.rho_env, inp.c_env) == ((1.0, 2.0), (3.0, 4.0),
                                                              (5.0, 6.0), (7.0, 8.0))
    bad = dataclasses.replace(sc, bounds={"rho_op": [1.0]})
    with pytest.raises(ValueError) as err:
        BoundInputs.from_scenario(bad)
    assert str(err.value) == "[bounds] rho_op must have 2 entries, got [1.0]"


@pytest.mark.parametrize(("closed", "numeric", "definite", "ok"), [
    (2.0, 2.001, True, True), (2.0, 2.004, True, False), (2.0, 1.996, True, False),
    (2.0, 2.0, False, False),
    # C = 0: an absolute 1e-15 allowed, inclusive
    (0.0, 1e-15, True, True), (0.0, 2e-15, True, False)])
def test_lmi_ok_accepts_a_relative_1e3_of_the_closed_form_and_definiteness(
        monkeypatch: pytest.MonkeyPatch, closed: float, numeric: float, definite: bool,
        ok: bool) -> None:
    import common.control.bounds as bounds

    def fake(inp: BoundInputs, j: int, margin: float = 1e-4) -> dict:
        return {"C_closed_form": closed, "C_numeric": numeric, "negative_definite": definite}

    monkeypatch.setattr(bounds, "lmi_check", fake)
    assert bounds.compute_bounds(INP)["lmi_ok"] is ok


@pytest.mark.parametrize(("top", "definite"), [(0.5, False), (0.0, False), (-1e-9, True)])
def test_lmi_check_reports_the_definiteness_of_the_matrix_it_built(
        monkeypatch: pytest.MonkeyPatch, top: float, definite: bool) -> None:
    import common.control.bounds as bounds

    monkeypatch.setattr(bounds, "lmi_matrix", lambda *a: np.diag([top, -1.0, -1.0, -1.0, -1.0]))
    assert bounds.lmi_check(INP, 0)["negative_definite"] is definite
