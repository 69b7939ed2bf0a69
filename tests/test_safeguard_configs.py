"""The safeguard tables ``[safety]``, ``[guard]``, ``[playout]`` and ``[limits]``: their
documented defaults, where a scenario without the table reaches them, and their refusals.

The project's standard for bad input: one line naming the key and what would be accepted.
Each range is probed at both ends (accepted) and just outside (refused, message checked
word for word against the accepted range the module documents).
"""

from __future__ import annotations

import math

import pytest

from common.control.guard import GuardConfig
from common.control.limits import Limits
from common.control.playout import PlayoutBuffer, PlayoutConfig
from common.control.safety import SAFETY_KEYS, LinkWatchdog, SafetyConfig

# -- [safety] ----------------------------------------------------------------------------


def test_safety_defaults_reach_the_watchdog_of_a_scenario_without_the_table() -> None:
    """The module doc: safe mode after 50 ms of silence, a 500 ms ramp back, start-up grace
    the nominal delay plus 1 s, freshness bounded by the guard horizon when unset."""
    cfg = SafetyConfig.from_dict(None)
    assert cfg.enabled is True and cfg.n_joints == 2
    wd = LinkWatchdog.from_config(cfg, dt=0.001, max_age_ms=240.0, nominal_delay_s=0.015)
    assert (wd.silence, wd.resume, wd.grace, wd.max_age, wd.enabled) == \
        (50, 500, 1015, 240, True)
    assert (cfg.hold_kp, cfg.hold_kd, cfg.damping, cfg.tau_max) == \
        ((30.0, 10.0), (3.0, 1.0), (1.0, 0.4), (10.0, 5.0))
    assert (cfg.max_age_ms, cfg.startup_grace_ms) == (None, None)


def test_startup_grace_is_the_nominal_delay_plus_one_second() -> None:
    cfg = SafetyConfig()
    for nominal_s, grace in ((2.0, 3000), (0.25, 1250), (0.0, 1000)):
        wd = LinkWatchdog.from_config(cfg, dt=0.001, max_age_ms=100.0, nominal_delay_s=nominal_s)
        assert wd.grace == grace, nominal_s
    coarse = LinkWatchdog.from_config(cfg, dt=0.002, max_age_ms=100.0, nominal_delay_s=2.0)
    assert (coarse.grace, coarse.silence, coarse.max_age) == (1500, 25, 50)


def test_safety_values_given_override_the_derived_ones() -> None:
    cfg = SafetyConfig.from_dict({"max_age_ms": 30, "startup_grace_ms": 250, "silence_ms": 7,
                                  "resume_ms": 2.5, "enabled": False})
    wd = LinkWatchdog.from_config(cfg, dt=0.0005, max_age_ms=999.0, nominal_delay_s=2.0)
    assert (wd.silence, wd.resume, wd.grace, wd.max_age, wd.enabled) == \
        (14, 5, 500, 60, False)


@pytest.mark.parametrize("key", ["silence_ms", "resume_ms"])
def test_safety_durations_accept_0_to_60_s(key: str) -> None:
    assert getattr(SafetyConfig(**{key: 60_000}), key) == 60_000
    assert getattr(SafetyConfig(**{key: 1e-6}), key) == 1e-6
    for bad in (0, -1.0, 60_000.5, True, "50"):
        with pytest.raises(ValueError) as err:
            SafetyConfig(**{key: bad})
        assert str(err.value) == f"{key} must be a number in (0, 60000] ms, got {bad!r}"


@pytest.mark.parametrize("key", ["max_age_ms", "startup_grace_ms"])
def test_safety_optional_durations_accept_none_and_up_to_600_s(key: str) -> None:
    assert getattr(SafetyConfig(**{key: None}), key) is None
    assert getattr(SafetyConfig(**{key: 600_000}), key) == 600_000
    assert getattr(SafetyConfig(**{key: 0.001}), key) == 0.001
    for bad in (0, -5, 600_001, False, "1"):
        with pytest.raises(ValueError) as err:
            SafetyConfig(**{key: bad})
        assert str(err.value) == f"{key} must be a number in (0, 600000] ms, got {bad!r}"


@pytest.mark.parametrize("key", ["hold_kp", "hold_kd", "damping"])
def test_safety_gains_are_one_non_negative_number_per_joint(key: str) -> None:
    assert getattr(SafetyConfig(**{key: (0, 0.0)}), key) == (0, 0.0)
    for bad in ((1.0,), (1.0, 2.0, 3.0), (1.0, -0.1), (1.0, "x"), [1.0, 2.0]):
        with pytest.raises(ValueError) as err:
            SafetyConfig(**{key: bad})
        assert str(err.value) == f"{key} must be a list of 2 numbers >= 0, got {list(bad)!r}"


def test_safety_torque_bound_must_be_positive() -> None:
    assert SafetyConfig(tau_max=(0.5, 0.25)).tau_max == (0.5, 0.25)  # small, but > 0
    with pytest.raises(ValueError) as err:
        SafetyConfig(tau_max=(1.0, 0.0))
    assert str(err.value) == "tau_max must be > 0 per joint, got [1.0, 0.0]"
    with pytest.raises(ValueError) as err:
        SafetyConfig(tau_max=(1.0, -2.0))
    assert str(err.value) == "tau_max must be a list of 2 numbers >= 0, got [1.0, -2.0]"


def test_safety_enabled_must_be_a_boolean() -> None:
    for bad in (1, "yes", None):
        with pytest.raises(ValueError) as err:
            SafetyConfig(enabled=bad)  # type: ignore[arg-type]
        assert str(err.value) == f"enabled must be true or false, got {bad!r}"


def test_safety_table_unknown_key_lists_the_allowed_ones() -> None:
    with pytest.raises(ValueError) as err:
        SafetyConfig.from_dict({"silence": 5, "zz": 1})
    assert str(err.value) == (f"unknown key(s) ['silence', 'zz']; allowed "
                              f"{sorted(SAFETY_KEYS)}")


def test_safety_table_vectors_from_lists_and_scalars_for_any_joint_count() -> None:
    cfg = SafetyConfig.from_dict({"hold_kp": [1, 2, 3], "hold_kd": [0.1, 0.2, 0.3],
                                  "damping": [1.0, 1.0, 1.0], "tau_max": [4.0, 4.0, 4.0]},
                                 n_joints=3)
    assert cfg.n_joints == 3 and cfg.hold_kp == (1, 2, 3) and cfg.tau_max == (4.0,) * 3
    one = SafetyConfig.from_dict({"hold_kp": 5.0, "hold_kd": 0.5, "damping": 0.2,
                                  "tau_max": 3.0}, n_joints=1)
    assert (one.hold_kp, one.hold_kd, one.damping, one.tau_max) == \
        ((5.0,), (0.5,), (0.2,), (3.0,))
    with pytest.raises(ValueError, match="hold_kp must be a list of 3 numbers"):
        SafetyConfig.from_dict({}, n_joints=3)  # the two-joint defaults do not fit
    given = {"hold_kp": [1.0, 2.0]}
    SafetyConfig.from_dict(given)
    assert given == {"hold_kp": [1.0, 2.0]}  # the caller's table is not modified


# -- [guard] -----------------------------------------------------------------------------


def test_guard_ranges_and_messages() -> None:
    assert GuardConfig(max_horizon_ms=0).horizon_ms(1.0) == 0.0
    assert GuardConfig(max_horizon_ms=600_000).max_horizon_ms == 600_000
    assert GuardConfig(ramp_ms=0).ramp_ms == 0 and GuardConfig(ramp_ms=60_000).ramp_ms == 60_000
    assert GuardConfig().ramp_ms == 100.0 and GuardConfig().enabled is True
    for bad in (-1, 600_001, True, "5"):
        with pytest.raises(ValueError) as err:
            GuardConfig(max_horizon_ms=bad)
        assert str(err.value) == f"max_horizon_ms must be a number in [0, 600000] ms, got {bad!r}"
    for bad in (-0.5, 60_001, False, None):
        with pytest.raises(ValueError) as err:
            GuardConfig(ramp_ms=bad)  # type: ignore[arg-type]
        assert str(err.value) == f"ramp_ms must be a number in [0, 60000] ms, got {bad!r}"
    with pytest.raises(ValueError) as err:
        GuardConfig(enabled="no")  # type: ignore[arg-type]
    assert str(err.value) == "enabled must be true or false, got 'no'"


def test_guard_table() -> None:
    assert GuardConfig.from_dict(None) == GuardConfig()
    assert GuardConfig.from_dict({"ramp_ms": 5}).ramp_ms == 5
    with pytest.raises(ValueError) as err:
        GuardConfig.from_dict({"horizon": 1})
    assert str(err.value) == ("unknown key(s) ['horizon']; allowed "
                              "['enabled', 'max_horizon_ms', 'ramp_ms']")


def test_guard_default_horizon_is_four_delays_or_200_ms() -> None:
    cfg = GuardConfig()
    assert cfg.horizon_ms(0.05) == 200.0  # 4 x 50 ms = 200 ms: both the same
    assert cfg.horizon_ms(0.0501) == pytest.approx(200.4)
    assert cfg.horizon_ms(0.0) == 200.0
    assert isinstance(GuardConfig(max_horizon_ms=7).horizon_ms(0.5), float)


# -- [playout] ---------------------------------------------------------------------------

PLAYOUT_RANGES = {"delay_ms": (0, 600_000), "percentile": (0, 100), "window_s": (1e-3, 3600),
                  "max_ms": (0, 600_000), "margin_ms": (0, 60_000),
                  "step_ms": (1e-3, 600_000)}


@pytest.mark.parametrize("key", sorted(PLAYOUT_RANGES))
def test_playout_numbers_accept_their_range_and_name_it(key: str) -> None:
    lo, hi = PLAYOUT_RANGES[key]
    assert getattr(PlayoutConfig(**{key: lo}), key) == lo
    assert getattr(PlayoutConfig(**{key: hi}), key) == hi
    for bad in (lo - 1e-4, hi * 1.001, True, "3"):
        with pytest.raises(ValueError) as err:
            PlayoutConfig(**{key: bad})
        assert str(err.value) == f"{key} must be a number in [{lo}, {hi}], got {bad!r}"


@pytest.mark.parametrize("key", ["lead_ms", "initial_ms"])
def test_playout_optional_numbers(key: str) -> None:
    assert getattr(PlayoutConfig(**{key: 0}), key) == 0
    assert getattr(PlayoutConfig(**{key: 600_000}), key) == 600_000
    for bad in (-1, 600_000.5, True, "0"):
        with pytest.raises(ValueError) as err:
            PlayoutConfig(**{key: bad})
        assert str(err.value) == f"{key} must be a number in [0, 600000] ms, got {bad!r}"


def test_playout_mode_and_table() -> None:
    with pytest.raises(ValueError) as err:
        PlayoutConfig(mode="on")
    assert str(err.value) == "mode must be one of off, fixed, adaptive, got 'on'"
    assert PlayoutConfig.from_dict(None) == PlayoutConfig()
    with pytest.raises(ValueError) as err:
        PlayoutConfig.from_dict({"delay": 3})
    assert str(err.value).startswith("unknown key(s) ['delay']; allowed ['delay_ms', ")


def test_playout_defaults_of_the_module_doc() -> None:
    """off; adaptive: 99.9th percentile of 2 s plus 20 ms, at most 1000 ms, 50 ms steps,
    decided max_ms ahead, starting at the nominal delay + 5 margins."""
    cfg = PlayoutConfig()
    assert cfg.mode == "off" and cfg.initial_tv_ms(0.5) == 0.0
    ad = PlayoutConfig(mode="adaptive")
    assert ad.initial_tv_ms(0.015) == pytest.approx(115.0)
    assert ad.initial_tv_ms(2.0) == 1000.0  # capped at max_ms
    buf = PlayoutBuffer(ad, dt=0.001, history=4000, nominal_delay_s=0.015)
    assert (buf.tv(0), buf._max, buf._step, buf._margin, buf._lead, buf._window,
            buf._decide_every) == (115, 1000, 50, 20, 1001, 2000, 500)
    assert ad.percentile == 99.9
    assert PlayoutConfig(mode="fixed", delay_ms=30).initial_tv_ms(0.5) == 30.0
    assert PlayoutConfig(mode="adaptive", initial_ms=40).initial_tv_ms(0.5) == 40.0


# -- [limits] ----------------------------------------------------------------------------


def test_limits_defaults_of_a_scenario_without_the_table() -> None:
    """Twice paper-contact's peak torque, ten times the scenarios' peak speed, 50 N m of
    external torque, five turns, a margin of 2 (the module doc)."""
    lim = Limits.from_table({})
    assert lim == Limits()
    assert (lim.tau_max, lim.qd_max, lim.tau_ext_max, lim.wire_margin) == \
        ((20.0, 10.0), (3.0, 3.0), (50.0, 50.0), 2.0)
    assert lim.q_max == (10 * math.pi, 10 * math.pi)


def test_limits_table_values_and_refusals() -> None:
    lim = Limits.from_table({"tau_max": [1, 2, 3], "qd_max": [1.0, 1.0, 1.0],
                             "tau_ext_max": [5.0, 5.0, 5.0], "q_max": [3.0, 3.0, 3.0],
                             "wire_margin": 1}, n_joints=3)
    assert lim.tau_max == (1.0, 2.0, 3.0) and all(type(v) is float for v in lim.tau_max)
    assert lim.wire_margin == 1.0 and type(lim.wire_margin) is float
    assert Limits.from_table({"wire_margin": 100}).wire_margin == 100.0
    for bad in (0.99, 100.5, math.nan, True, "2"):
        with pytest.raises(ValueError) as err:
            Limits.from_table({"wire_margin": bad})
        assert str(err.value) == f"[limits] wire_margin must be a number in [1, 100], got {bad!r}"
    for bad in ([1.0], (1.0, 2.0, 3.0), "12"):
        with pytest.raises(ValueError) as err:
            Limits.from_table({"qd_max": bad})
        assert str(err.value) == \
            f"[limits] qd_max must be a list of 2 positive numbers, got {bad!r}"
    for bad in ([1.0, 0.0], [1.0, -1.0], [1.0, math.inf], [True, 1.0], [1.0, "1"]):
        with pytest.raises(ValueError) as err:
            Limits.from_table({"tau_ext_max": bad})
        assert str(err.value) == ("[limits] tau_ext_max must be a list of 2 positive finite "
                                  f"numbers, got {bad!r}")
    with pytest.raises(ValueError) as err:
        Limits.from_table({"tau": 1, "speed": 2})
    assert str(err.value) == ("[limits]: unknown key(s) ['speed', 'tau']; allowed "
                              "['tau_max', 'qd_max', 'tau_ext_max', 'q_max', 'wire_margin']")


def test_wire_bounds_follow_eq_11() -> None:
    """r = qd_d + Lambda q_d (11): its bound is the speed bound plus Lambda times the angle
    bound; speeds get the margin over qd_max."""
    lim = Limits(tau_max=(1.0, 1.0), qd_max=(2.0, 0.5), tau_ext_max=(7.0, 8.0),
                 q_max=(3.0, 4.0), wire_margin=1.5)
    b = lim.wire_bounds((2.0, 0.25))
    assert b == {"tau": (7.0, 8.0), "q": (3.0, 4.0), "q_d": (3.0, 4.0), "qd": (3.0, 0.75),
                 "qd_d": (3.0, 0.75), "r": (3.0 + 2.0 * 3.0, 0.75 + 0.25 * 4.0)}
    with pytest.raises(ValueError):
        lim.wire_bounds((2.0,))  # one Lambda per joint
