"""The review's contact and force-reflection figures (``common.review.contact``) on a
hand-built run of 16 ticks of 0.25 s.

The run: in contact on ticks 2..13 (0.5 .. 3.25 s) with tau_env = (-2, -1); moving on
ticks 4 and 5, still and settled elsewhere, so the static-contact window is ticks 6..13
(2 s). In it the operator's torque is tau_env plus (0.3, 0) or (0, 0.4) on alternate
ticks, so ||tau_op - tau_env|| is 0.3 and 0.4 (max 0.4, rms sqrt(0.125)).
The desired positions differ by (-2/14, -1/6) rad, so K Lambda (q_md - q_sd) with
paper-contact's K = (7, 4), Lambda = (2, 1.5) is tau_env = (-2, -1) and Lemma 4's
residual is the same 0.3 / 0.4 deviation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.review import contact
from tests.synthetic_run import run, side

DT = 0.25
T = np.arange(16) * DT
CONTACT = np.zeros(16, dtype=bool)
CONTACT[2:14] = True
TAU_ENV = np.array([-2.0, -1.0])


def contact_msgs(flags, t=T, penetration=None, force=None) -> list[tuple[int, dict]]:
    out = []
    for i, (ti, f) in enumerate(zip(t, flags, strict=True)):
        m = {"t": float(ti), "in_contact": bool(f)}
        if penetration is not None:
            m["penetration"] = float(penetration[i])
        if force is not None:
            m["force"] = float(force[i])
        out.append((i, m))
    return out


def build(metadata=None, contact_flags=CONTACT, tau_op_after=(-1.0, 0.0), moving=(4, 5),
          tau_env=TAU_ENV):
    tau_env_s = np.where(contact_flags[:, None], tau_env, 0.0)
    tau_op = tau_env_s.copy()
    for i in range(6, 14):
        tau_op[i] += (0.3, 0.0) if i % 2 == 0 else (0.0, 0.4)
    tau_op[14] = tau_op_after
    qd = np.zeros((16, 2))
    for i in moving:
        qd[i] = (0.01, 0.0)
    q_sd = np.full((16, 2), 0.5)  # the slave's desired position; the master's is off it
    q_md = q_sd + [-2.0 / 14.0, -1.0 / 6.0]
    pen = np.where(contact_flags, 0.001, 0.0)
    pen[8] = 0.004
    force = np.where(contact_flags, 3.0, 0.0)
    force[9] = 7.5
    master = side(T, metadata={"scenario": "paper-contact", **(metadata or {})},
                  tau_ext=tau_op, qd=qd, q_d=q_md)
    slave = side(T, tau_ext=tau_env_s, q_d=q_sd, extra_topics={
        contact.CONTACT_TOPIC: contact_msgs(contact_flags, penetration=pen, force=force)})
    return run(master, slave)


def test_contact_series_interpolates_and_takes_the_flag_of_the_next_sample() -> None:
    # messages at 0, 1, 2 s; the run's ticks every 0.5 s from -0.5 s
    msgs = contact_msgs([False, True, False], t=[0.0, 1.0, 2.0],
                        penetration=[0.03, 0.01, 0.02])
    t = np.array([-0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    r = run(side(t), side(t, extra_topics={contact.CONTACT_TOPIC: msgs}))
    cs = contact.contact_series(r)
    # linear between samples, 0 outside them
    assert cs["penetration"] == pytest.approx([0.0, 0.03, 0.02, 0.01, 0.015, 0.02, 0.0])
    # the flag of the first message at or after each tick (the last one after the end)
    assert cs["in_contact"].tolist() == [False, False, True, True, False, False, False]
    assert cs["fx"].tolist() == [0.0] * 7  # absent fields read as 0
    assert set(cs) == {"in_contact", "penetration", "force", "fx", "fy"}
    assert contact.contact_series(run(side(t), side(t))) is None


def test_runs_of_true() -> None:
    mask = np.array([1, 1, 0, 1, 0, 0, 1], dtype=bool)
    assert contact._runs(mask) == [(0, 2), (3, 4), (6, 7)]
    assert contact._runs(np.zeros(3, dtype=bool)) == []


SIGNALS = [("master", "qd", contact.STILL_VEL), ("slave", "qd", contact.STILL_VEL),
           ("master", "qd_d", contact.STILL_VEL), ("slave", "qd_d", contact.STILL_VEL),
           ("master", "qdd_d", contact.STILL_ACC), ("slave", "qdd_d", contact.STILL_ACC),
           ("master", "r", contact.SETTLED_PRED), ("slave", "rhat", contact.SETTLED_PRED),
           ("slave", "r", contact.SETTLED_PRED), ("master", "rhat", contact.SETTLED_PRED)]


@pytest.mark.parametrize(("role", "name", "limit"), SIGNALS)
def test_static_mask_needs_every_signal_below_its_bound(role: str, name: str,
                                                        limit: float) -> None:
    # tick 0: the signal's norm just below the bound (still), tick 1: at it (moving),
    # tick 2: NaN (a signal the scheme does not have: does not count), tick 3: no contact
    t = np.arange(4) * 0.1
    x = np.zeros((4, 2))
    x[0] = (0.6 * limit * 0.999, 0.8 * limit * 0.999)
    x[1] = (limit, 0.0)
    x[2] = (np.nan, 0.0)
    sides = {"master": side(t), "slave": side(t)}
    sides[role].series[name] = x
    r = run(sides["master"], sides["slave"])
    mask = contact.static_contact_mask(r, np.array([True, True, True, False]))
    assert mask.tolist() == [True, False, True, False]


def test_settled_compares_each_prediction_with_the_peer_signal() -> None:
    # r and the peer's rhat equal and large: the prediction has settled (r - rhat = 0)
    t = np.arange(2) * 0.1
    big = np.full((2, 2), 1.0)
    master, slave = side(t, r=big, rhat=2 * big), side(t, r=2 * big, rhat=big)
    mask = contact.static_contact_mask(run(master, slave), np.array([True, True]))
    assert mask.tolist() == [True, True]


def test_bounds_are_the_documented_ones() -> None:
    assert (contact.STILL_VEL, contact.STILL_ACC, contact.SETTLED_PRED,
            contact.MIN_STATIC_S) == (0.002, 0.01, 0.002, 1.0)


def test_force_reflection_and_lemma4_in_the_static_window() -> None:
    got = contact.contact_metrics(build(), (-math.inf, math.inf))
    assert got["static_contact_window"] == [1.5, 3.25]  # ticks 6..13
    assert got["force_refl_err_max"] == pytest.approx(0.4)
    assert got["force_refl_err_rms"] == pytest.approx(math.sqrt(0.125))
    assert got["force_refl_rel_err_max"] == pytest.approx(0.4 / math.sqrt(5.0))
    assert got["force_refl_rel_err_rms"] == pytest.approx(math.sqrt(0.125 / 5.0))
    assert got["lemma4_err_max"] == pytest.approx(0.4)
    # relative to ||tau_op||: (-1.7, -1) on even ticks, (-2, -0.6) on odd ones
    assert got["lemma4_rel_err_max"] == pytest.approx(max(0.3 / math.hypot(1.7, 1.0),
                                                          0.4 / math.hypot(2.0, 0.6)))


def test_run_wide_contact_statistics() -> None:
    info = contact.contact_metrics(build(), (-math.inf, math.inf))["contact"]
    assert info["first_s"] == 0.5
    assert info["time_s"] == pytest.approx(12 * DT)
    assert info["onsets"] == 1
    # contact lost at tick 14 while tau_op = (-1, 0) pushes along u = (-2, -1) / sqrt(5)
    assert info["losses_pushing"] == 1
    assert info["penetration_max_m"] == pytest.approx(0.004)
    assert info["force_max_n"] == pytest.approx(7.5)
    assert info["tau_env_max"] == pytest.approx(math.sqrt(5.0))


def test_a_loss_while_pulling_away_is_not_counted() -> None:
    info = contact.contact_metrics(build(tau_op_after=(1.0, 0.0)), (-math.inf, math.inf))
    assert info["contact"]["losses_pushing"] == 0
    # pushing exactly across u (tau_op . u = 0) does not count either
    info = contact.contact_metrics(build(tau_op_after=(1.0, -2.0)), (-math.inf, math.inf))
    assert info["contact"]["losses_pushing"] == 0


def test_a_loss_with_no_contact_force_is_not_pushing() -> None:
    got = contact.contact_metrics(build(tau_env=np.zeros(2)), (-math.inf, math.inf))
    assert got["contact"]["losses_pushing"] == 0 and got["contact"]["tau_env_max"] == 0.0


def test_contact_lasting_past_the_run_or_the_window_is_not_a_loss() -> None:
    flags = CONTACT.copy()
    flags[14:] = True  # in contact to the end of the run
    assert contact.contact_metrics(build(contact_flags=flags), (-math.inf, math.inf))[
        "contact"]["losses_pushing"] == 0
    got = contact.contact_metrics(build(), (0.0, 3.25))  # window ends before the loss
    assert got["contact"]["losses_pushing"] == 0
    got = contact.contact_metrics(build(), (0.0, 3.5 - 5e-10))  # the loss at 3.5 s: in
    assert got["contact"]["losses_pushing"] == 1


def test_an_explicit_window_takes_every_contact_tick_in_it() -> None:
    got = contact.contact_metrics(build(), (1.0, 2.0))  # ticks 4..8
    assert got["static_contact_window"] == [1.0, 2.0]
    assert got["contact"]["first_s"] == 1.0
    assert got["contact"]["time_s"] == pytest.approx(5 * DT)
    assert got["contact"]["penetration_max_m"] == pytest.approx(0.004)
    got = contact.contact_metrics(build(), (1.0 + 5e-10, 2.0 - 5e-10))
    assert got["static_contact_window"] == [1.0, 2.0]  # bounds within a nanosecond
    got = contact.contact_metrics(build(), (-math.inf, 2.0))
    assert got["static_contact_window"] == [0.5, 2.0]  # one finite bound is enough


def test_the_longest_static_stretch_is_taken() -> None:
    # moving on ticks 9 and 10: still stretches 2..8 (7 ticks) and 11..13 (3 ticks)
    got = contact.contact_metrics(build(moving=(9, 10)), (-math.inf, math.inf))
    assert got["static_contact_window"] == [0.5, 2.0]


def test_a_static_stretch_of_exactly_one_second_counts() -> None:
    # moving on ticks 2..9: still in contact on 10..13, 4 ticks of 0.25 s = 1.0 s
    got = contact.contact_metrics(build(moving=range(2, 10)), (-math.inf, math.inf))
    assert got["static_contact_window"] == [2.5, 3.25]


def test_no_still_tick_at_all() -> None:
    got = contact.contact_metrics(build(moving=range(16)), (-math.inf, math.inf))
    assert got["static_contact_window"] is None and math.isnan(got["force_refl_err_max"])


def test_a_small_contact_force_still_tells_pushing() -> None:
    # ||u|| = 0.22 N m: pushing is the sign of tau_op . u, whatever the force's size
    got = contact.contact_metrics(build(tau_env=np.array([-0.2, -0.1])),
                                  (-math.inf, math.inf))
    assert got["contact"]["losses_pushing"] == 1


def test_losses_are_counted_over_every_contact() -> None:
    # two contacts, 2..5 and 8..12: lost at tick 6 while pushing, at 13 while pulling
    flags = np.zeros(16, dtype=bool)
    flags[2:6] = True
    flags[8:13] = True
    r = build(contact_flags=flags)
    r.master.series["tau_ext"][6] = (-1.0, 0.0)
    r.master.series["tau_ext"][13] = (1.0, 0.0)
    info = contact.contact_metrics(r, (-math.inf, math.inf))["contact"]
    assert info["onsets"] == 2 and info["losses_pushing"] == 1


def test_two_ticks_count_their_length() -> None:
    t = np.array([0.0, 0.25])
    r = run(side(t), side(t, extra_topics={contact.CONTACT_TOPIC: contact_msgs([True] * 2, t)}))
    assert contact.contact_metrics(r, (-math.inf, math.inf))["contact"]["time_s"] == 0.5


def test_no_numpy_warnings_without_force_or_contact() -> None:
    # static contact with no force (relative errors x/0 and 0/0) and a window with no
    # contact at all: the figures are inf / NaN, and the review prints no warnings
    import warnings

    inf = (-math.inf, math.inf)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        no_env = contact.contact_metrics(build(tau_env=np.zeros(2)), inf)
        assert no_env["force_refl_rel_err_max"] == math.inf
        assert no_env["force_refl_rel_err_rms"] == math.inf
        r = build(tau_env=np.zeros(2))
        r.master.series["tau_ext"][:] = 0.0
        nothing = contact.contact_metrics(r, inf)
        assert math.isnan(nothing["force_refl_rel_err_max"])
        assert math.isnan(nothing["force_refl_rel_err_rms"])
        assert nothing["lemma4_rel_err_max"] == math.inf  # K Lambda (q_md - q_sd) / 0
        r.master.series["q_d"] = r.slave["q_d"].copy()
        assert math.isnan(contact.contact_metrics(r, inf)["lemma4_rel_err_max"])  # 0 / 0
        outside = contact.contact_metrics(build(), (3.6, 3.75))
        assert outside["contact"]["onsets"] == 0


def test_no_static_window_gives_nan_figures() -> None:
    got = contact.contact_metrics(build(moving=range(2, 11)), (-math.inf, math.inf))
    assert got["static_contact_window"] is None
    for key in ("force_refl_err_max", "force_refl_err_rms", "force_refl_rel_err_max",
                "force_refl_rel_err_rms", "lemma4_err_max", "lemma4_rel_err_max"):
        assert math.isnan(got[key]), key
    wave = contact.contact_metrics(build({"scheme": "wave"}, moving=range(2, 11)),
                                   (-math.inf, math.inf))
    assert "lemma4_err_max" not in wave and "lemma4_rel_err_max" not in wave


def test_no_contact_in_the_window() -> None:
    got = contact.contact_metrics(build(), (3.6, 3.75))
    assert math.isnan(got["contact"]["first_s"]) and got["contact"]["onsets"] == 0
    assert got["contact"]["tau_env_max"] == 0.0 and got["contact"]["time_s"] == 0.0
    empty = contact.contact_metrics(build(), (10.0, 11.0))
    assert empty["contact"]["penetration_max_m"] == 0.0
    assert empty["contact"]["force_max_n"] == 0.0
    assert empty["contact"]["tau_env_max"] == 0.0


def test_lemma4_needs_the_generator_and_the_gains() -> None:
    wave = contact.contact_metrics(build({"scheme": "wave"}), (-math.inf, math.inf))
    assert "lemma4_err_max" not in wave
    assert wave["force_refl_err_max"] == pytest.approx(0.4)
    r = build()
    del r.master.metadata["scenario"]  # scenario unknown: no K, Lambda
    got = contact.contact_metrics(r, (-math.inf, math.inf))
    assert math.isnan(got["lemma4_err_max"]) and math.isnan(got["lemma4_rel_err_max"])
    assert got["force_refl_err_max"] == pytest.approx(0.4)


def test_runs_without_contact_data_get_nothing() -> None:
    assert contact.contact_metrics(run(side(T), side(T)), (0.0, 1.0)) == {}


def test_a_single_tick_run() -> None:
    t = np.array([0.0])
    r = run(side(t), side(t, extra_topics={contact.CONTACT_TOPIC: contact_msgs([True], t)}))
    got = contact.contact_metrics(r, (-math.inf, math.inf))
    assert got["contact"]["time_s"] == 0.0  # no tick length to count
