"""The predictors' shared bookkeeping (Section IV): history length, tick counter, delay
clamping, the registry and the config a name is built with.

Expectations are the documented contract of ``common/control/predictors/base.py``: the
history covers ``max_delay_steps`` ticks (4 s at 1 kHz by default), a delay is limited to
[0, min(k, max_delay_steps)] and only a delay past the history is counted, and a bad
setting is refused with a message naming the key and what is accepted. The predicted
values are checked against (18) summed directly from the histories in the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control.params import ControlParams
from common.control.predictors import (
    PREDICTORS,
    ConventionalConfig,
    ConventionalPredictor,
    NoPredictor,
    Predictor,
    PredictorConfig,
    ProposedPredictor,
    make_predictor,
    register_predictor,
)
from common.control.predictors import base as predictors_base

P = ControlParams()
PHI = np.array([math.exp(-k / m * P.dt) for k, m in zip(P.k, P.mbar, strict=True)])
KG = np.array(P.k)


def eq18(r_s: np.ndarray, f_s: np.ndarray, u: np.ndarray, k: int, n: int) -> np.ndarray:
    """(18) with zero-order hold, the window summed term by term over u(k-n)..u(k-1)."""
    window = np.zeros(2)
    for i in range(k - n, k):
        window += PHI ** (k - 1 - i) * (1.0 - PHI) * u[i]
    return PHI ** n * r_s + window + (1.0 - PHI ** n) * f_s / KG


def test_default_history_covers_four_seconds_at_1khz() -> None:
    """With no config the history holds a 4000-tick delay; 4001 ticks is clamped."""
    pred = make_predictor("proposed", P, [0.0, 0.0])
    assert isinstance(pred.cfg, PredictorConfig)
    u = np.zeros((4002, 2))
    u[2] = [1.0, -2.0]  # the oldest input a 4000-tick window holds at tick 4002
    for k in range(4002):
        pred.commit(list(u[k]))
    r_s, f_s = np.array([0.5, 0.25]), np.array([0.0, 0.0])
    got = np.array(pred.predict(list(r_s), list(f_s), 4000))
    np.testing.assert_allclose(got, eq18(r_s, f_s, u, 4002, 4000), rtol=1e-12, atol=1e-15)
    assert pred.clamped == 0
    pred.predict(list(r_s), list(f_s), 4001)
    assert pred.clamped == 1


@pytest.mark.parametrize("bad", [0, -3])
def test_history_of_no_tick_is_refused_by_name(bad: int) -> None:
    for name in ("proposed", "conventional", "none"):
        with pytest.raises(ValueError) as err:
            make_predictor(name, P, [0.0, 0.0], PredictorConfig(max_delay_steps=bad))
        assert str(err.value) == f"max_delay_steps must be >= 1, got {bad}"


def test_history_of_one_tick_is_accepted_and_holds_one_tick() -> None:
    pred = make_predictor("proposed", P, [0.0, 0.0], PredictorConfig(max_delay_steps=1))
    u = np.array([[0.3, -0.7], [1.1, 0.4], [-0.2, 0.9]])
    for k in range(3):
        pred.commit(list(u[k]))
    r_s, f_s = np.array([0.1, 0.2]), np.array([0.5, -0.5])
    got = np.array(pred.predict(list(r_s), list(f_s), 1))
    np.testing.assert_allclose(got, eq18(r_s, f_s, u, 3, 1), rtol=1e-12)
    assert pred.clamped == 0
    assert pred.predict(list(r_s), list(f_s), 2) == list(got)
    assert pred.clamped == 1


def test_commit_advances_the_tick_by_one() -> None:
    for name in ("proposed", "conventional", "none"):
        pred = make_predictor(name, P, [0.0, 0.0])
        assert pred.k == 0, name
        for _ in range(3):
            pred.commit([0.0, 0.0])
        assert pred.k == 3, name
        assert pred.clamped == 0, name


def test_initial_state_is_copied_as_floats() -> None:
    r0 = [1, -2]  # integers from a scenario file
    pred = make_predictor("none", P, r0)
    assert pred.r0 == [1.0, -2.0]
    assert all(type(v) is float for v in pred.r0)
    r0[0] = 99
    assert pred.r0 == [1.0, -2.0]
    assert pred.n_joints == 2


@pytest.mark.parametrize("n, k, expect, counted", [
    (-1, 5, 0, 0),   # a negative delay (clock skew): no history, not a long delay
    (0, 5, 0, 0),
    (5, 5, 5, 0),    # exactly the ticks seen so far
    (6, 5, 5, 0),    # longer than the ticks seen: all of them, not counted
    (8, 20, 8, 0),   # exactly the history
    (9, 20, 8, 1),   # one past the history: held at it and counted
    (30, 20, 8, 1),
    (30, 5, 5, 1),   # past the history and past the ticks seen: the smaller
    (8, 5, 5, 0),    # exactly the history but more than the ticks seen: not counted
])
def test_clamp_limits_the_delay_to_ticks_seen_and_history(n: int, k: int, expect: int,
                                                         counted: int) -> None:
    pred = make_predictor("none", P, [0.0, 0.0], PredictorConfig(max_delay_steps=8))
    for _ in range(k):
        pred.commit([0.0, 0.0])
    assert pred._clamp(n) == expect
    assert pred.clamped == counted


def test_delay_longer_than_ticks_seen_uses_the_start_state() -> None:
    """At tick 3 a delay of 10 is predicted as a delay of 3 from the sample given."""
    pred = make_predictor("proposed", P, [0.0, 0.0])
    u = np.array([[0.3, -0.7], [1.1, 0.4], [-0.2, 0.9]])
    for k in range(3):
        pred.commit(list(u[k]))
    r_s, f_s = np.array([0.1, 0.2]), np.array([0.5, -0.5])
    got = np.array(pred.predict(list(r_s), list(f_s), 10))
    np.testing.assert_allclose(got, eq18(r_s, f_s, u, 3, 3), rtol=1e-12)
    assert pred.clamped == 0


def test_tick_methods_default_to_predict_and_commit() -> None:
    pred = make_predictor("conventional", P, [0.0, 0.0])
    predict, commit = pred.tick_methods()
    assert predict == pred.predict
    assert commit == pred.commit
    none = make_predictor("none", P, [0.0, 0.0])
    assert none.tick_methods() == (none.predict, none.commit)


def test_register_predictor_makes_a_name_selectable_and_returns_the_class() -> None:
    class Echo(Predictor):
        name = "echo-for-test"

        def predict(self, r_sample: list[float], f_sample: list[float],
                    n: int) -> list[float]:
            return [2.0 * v for v in r_sample]

    try:
        assert register_predictor(Echo) is Echo
        pred = make_predictor("echo-for-test", P, [0.0, 0.0])
        assert isinstance(pred, Echo)
        assert pred.predict([1.0, 3.0], [0.0, 0.0], 0) == [2.0, 6.0]
    finally:
        PREDICTORS.pop("echo-for-test", None)


def test_unknown_name_lists_every_registered_predictor_sorted() -> None:
    with pytest.raises(ValueError) as err:
        make_predictor("smith", P, [0.0, 0.0])
    names = ", ".join(sorted(PREDICTORS))
    assert str(err.value) == f"unknown predictor 'smith'; choose one of: {names}"
    assert err.value.__cause__ is None
    if predictors_base.__file__.endswith(".py"):  # the compiled build keeps no "from None"
        assert err.value.__suppress_context__


def test_registry_maps_names_to_their_classes() -> None:
    assert PREDICTORS["proposed"] is ProposedPredictor
    assert PREDICTORS["conventional"] is ConventionalPredictor
    assert PREDICTORS["none"] is NoPredictor


def test_a_common_config_is_converted_to_the_predictors_own_keeping_its_history() -> None:
    pred = make_predictor("conventional", P, [0.0, 0.0], PredictorConfig(max_delay_steps=7))
    assert type(pred.cfg) is ConventionalConfig
    assert pred.cfg.max_delay_steps == 7
    assert pred.cfg.e_gain is None  # the scenario's gains
    own = ConventionalConfig(max_delay_steps=9, e_gain=(-0.5, -0.1))
    kept = make_predictor("conventional", P, [0.0, 0.0], own)
    assert kept.cfg is own
    common = PredictorConfig(max_delay_steps=5)
    assert make_predictor("proposed", P, [0.0, 0.0], common).cfg is common
    default = make_predictor("conventional", P, [0.0, 0.0])
    assert type(default.cfg) is ConventionalConfig and default.cfg.max_delay_steps == 4000


P3 = ControlParams(mbar=(2.0, 1.5, 1.0), lam=(2.0, 1.5, 3.0), k=(7.0, 4.0, 6.0),
                   ki=(8.0, 5.0, 4.0), lam_i=(5.0, 3.0, 2.0), e_conv=(-0.2, -0.3, -0.1),
                   n_joints=3)


def test_three_joint_proposed_clamps_like_the_planar_one() -> None:
    """The general (n-joint) path: delays past the ticks seen, negative, exactly one past
    the history and far past it, each against (18) with the delay clamped by hand."""
    history = 6
    phi = np.array([math.exp(-k / m * P3.dt) for k, m in zip(P3.k, P3.mbar, strict=True)])
    kg = np.array(P3.k)
    rng = np.random.default_rng(17)
    u = rng.normal(size=(12, 3))
    pred = make_predictor("proposed", P3, [0.0] * 3, PredictorConfig(max_delay_steps=history))
    r_s, f_s = np.array([0.3, -0.6, 0.2]), np.array([0.9, 0.1, -0.4])
    cases = {2: [(5, 2, 0), (-1, 0, 0)], 11: [(7, 6, 1), (30, 6, 1), (6, 6, 0), (0, 0, 0)]}
    for k in range(12):
        for n, used, counted in cases.get(k, []):
            before = pred.clamped
            got = np.array(pred.predict(list(r_s), list(f_s), n))
            window = sum((phi ** (k - 1 - i) * (1.0 - phi) * u[i] for i in range(k - used, k)),
                         np.zeros(3))
            expect = phi ** used * r_s + window + (1.0 - phi ** used) * f_s / kg
            np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-15)
            assert pred.clamped - before == counted, (k, n)
        pred.commit(list(u[k]))
