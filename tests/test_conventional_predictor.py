"""The conventional predictor of [16][17] against its model simulator, recomputed here.

The reconstruction (DESIGN.md section 4) is a model of the remote generator driven by the
delayed force with delayed error feedback, discretized with the zero-order hold:

    rhat(k+1) = phi rhat(k) + (1-phi)(u(k) + f(k-N)/K) - (1-phi)/a E (r(k-N) - rhat(k-N)).

The test keeps the whole rhat history in an array (no ring buffer) and takes phi from the
matrix exponential of dr/dt = -a r + a w, so it shares none of the predictor's
bookkeeping. Covered: any joint count (3 here), a delay that changes every tick, the
``e_gain`` option, a delay past the history, and a delay longer than the ticks seen.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from common.control.params import ControlParams
from common.control.predictors import (
    ConventionalConfig,
    ConventionalPredictor,
    Predictor,
    PredictorConfig,
    make_predictor,
)

P3 = ControlParams(mbar=(2.0, 1.5, 1.0), lam=(2.0, 1.5, 3.0), k=(7.0, 4.0, 6.0),
                   ki=(8.0, 5.0, 4.0), lam_i=(5.0, 3.0, 2.0), e_conv=(-0.2, -0.3, -0.1),
                   n_joints=3)


def zoh(params: ControlParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phi, 1 - phi, a) per joint, phi read off expm of the joint's (r, w) system."""
    a = np.array(params.k) / np.array(params.mbar)
    pairs = [expm(np.array([[-aj, aj], [0.0, 0.0]]) * params.dt)[0] for aj in a]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]), a


def simulate(params: ControlParams, e_gain: np.ndarray, r0: np.ndarray, r: np.ndarray,
             u: np.ndarray, f: np.ndarray, delays: list[int], history: int) -> np.ndarray:
    """rhat(k) of the model simulator, each delay limited to [0, min(k, history)]."""
    phi, gain, a = zoh(params)
    kg = np.array(params.k)
    rhat = np.empty((len(u) + 1, len(r0)))
    rhat[0] = r0
    for k, n in enumerate(delays):
        j = k - max(0, min(n, k, history))
        rhat[k + 1] = (phi * rhat[k] + gain * (u[k] + f[j] / kg)
                       - gain / a * e_gain * (r[j] - rhat[j]))
    return rhat


def run(pred: Predictor, r: np.ndarray, u: np.ndarray, f: np.ndarray,
        delays: list[int], history: int) -> np.ndarray:
    """The predictor's rhat(k), fed r and f sampled at the delay it will use."""
    got = np.empty((len(u), r.shape[1]))
    for k, n in enumerate(delays):
        j = k - max(0, min(n, k, history))
        got[k] = pred.predict(list(r[j]), list(f[j]), n)
        pred.commit(list(u[k]))
    return got


def test_three_joints_varying_delay_match_the_model_simulator() -> None:
    rng = np.random.default_rng(3)
    ticks, history = 900, 250
    r = np.cumsum(rng.normal(scale=0.05, size=(ticks, 3)), axis=0)  # the remote's r
    u = rng.normal(size=(ticks, 3))
    f = rng.normal(size=(ticks, 3))
    r0 = np.array([0.4, -0.2, 0.1])
    delays = [int(150 + 80 * np.sin(k / 23.0)) for k in range(ticks)]
    pred = make_predictor("conventional", P3, list(r0), PredictorConfig(max_delay_steps=history))
    got = run(pred, r, u, f, delays, history)
    expect = simulate(P3, np.array(P3.e_conv), r0, r, u, f, delays, history)
    np.testing.assert_allclose(got, expect[:ticks], rtol=1e-10, atol=1e-12)
    assert pred.clamped == 0
    # the feedback matters: without it (E = 0) the prediction is measurably different
    no_fb = simulate(P3, np.zeros(3), r0, r, u, f, delays, history)
    assert np.abs(no_fb[:ticks] - got).max() > 1e-3


def test_e_gain_option_overrides_the_scenarios_gains() -> None:
    rng = np.random.default_rng(8)
    ticks = 600
    r = np.cumsum(rng.normal(scale=0.05, size=(ticks, 3)), axis=0)
    u = rng.normal(size=(ticks, 3))
    f = rng.normal(size=(ticks, 3))
    r0 = np.array([0.0, 0.3, -0.3])
    delays = [100 + (k % 7) for k in range(ticks)]
    e_gain = (-0.9, -0.05, -0.4)
    pred = make_predictor("conventional", P3, list(r0), ConventionalConfig(e_gain=e_gain))
    got = run(pred, r, u, f, delays, 4000)
    expect = simulate(P3, np.array(e_gain), r0, r, u, f, delays, 4000)
    np.testing.assert_allclose(got, expect[:ticks], rtol=1e-10, atol=1e-12)
    scenario = simulate(P3, np.array(P3.e_conv), r0, r, u, f, delays, 4000)
    assert np.abs(scenario[:ticks] - got).max() > 1e-3


def test_delay_past_the_history_is_held_at_it_and_counted() -> None:
    rng = np.random.default_rng(21)
    ticks, history = 300, 40
    r = np.cumsum(rng.normal(scale=0.05, size=(ticks, 3)), axis=0)
    u = rng.normal(size=(ticks, 3))
    f = rng.normal(size=(ticks, 3))
    r0 = np.array([0.2, 0.2, -0.1])
    # every 10th tick asks for more than the history; early ticks for more than seen
    # and every 10th, 5 ticks later, exactly one tick more than the history holds
    delays = [60 if k % 10 == 0 else history + 1 if k % 10 == 5 else 35 + (k % 6)
              for k in range(ticks)]
    pred = make_predictor("conventional", P3, list(r0), PredictorConfig(max_delay_steps=history))
    got = run(pred, r, u, f, delays, history)
    expect = simulate(P3, np.array(P3.e_conv), r0, r, u, f, delays, history)
    np.testing.assert_allclose(got, expect[:ticks], rtol=1e-10, atol=1e-12)
    assert pred.clamped == sum(1 for n in delays if n > history)


def test_first_prediction_is_the_start_state_and_feedback_starts_from_it() -> None:
    """At k = 0 every delay reads the start state: the error fed back is r(0) - r0."""
    r0 = np.array([0.5, -0.25, 1.0])
    pred = make_predictor("conventional", P3, list(r0))
    assert pred.predict([0.7, 0.0, 1.0], [0.0, 0.0, 0.0], 12) == list(r0)
    pred.commit([0.0, 0.0, 0.0])
    phi, gain, a = zoh(P3)
    e = np.array(P3.e_conv)
    expect = phi * r0 - gain / a * e * (np.array([0.7, 0.0, 1.0]) - r0)
    np.testing.assert_allclose(pred.predict([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0), expect,
                               rtol=1e-12)


def test_built_directly_with_a_common_config_it_uses_the_scenarios_gains() -> None:
    """A plain PredictorConfig (no ``e_gain`` field) given to the class itself."""
    rng = np.random.default_rng(4)
    ticks = 200
    r = np.cumsum(rng.normal(scale=0.05, size=(ticks, 3)), axis=0)
    u = rng.normal(size=(ticks, 3))
    f = rng.normal(size=(ticks, 3))
    r0 = np.zeros(3)
    delays = [30] * ticks
    pred = ConventionalPredictor(P3, list(r0), PredictorConfig(max_delay_steps=50))
    got = run(pred, r, u, f, delays, 50)
    expect = simulate(P3, np.array(P3.e_conv), r0, r, u, f, delays, 50)
    np.testing.assert_allclose(got, expect[:ticks], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("e_gain", [(-0.2, -0.3), (-0.2, -0.3, -0.1, -0.5)])
def test_e_gain_of_the_wrong_length_is_refused(e_gain: tuple[float, ...]) -> None:
    """One gain per joint: a short or long tuple is an error, not silently truncated."""
    with pytest.raises(ValueError):
        make_predictor("conventional", P3, [0.0] * 3, ConventionalConfig(e_gain=e_gain))
