"""The link watchdog, the torque blend and the horizon guard, tick by tick at their edges.

Expectations are hand-computed schedules from the module docs of
``common/control/safety.py`` (safe at the first tick with ``silence`` ticks since the last
fresh arrival; fresh means age <= ``max_age``; resume ramps the weight 0 -> 1 over
``resume`` ticks) and ``common/control/guard.py`` (w = clip((N - H) / R, 0, 1)).
"""

from __future__ import annotations

import pytest

from common.control.guard import HorizonGuard
from common.control.safety import NORMAL, RESUMING, SAFE, LinkWatchdog, blend_torque


def _trace(wd: LinkWatchdog, ticks: range, hear: dict[int, int]) -> dict[int, tuple]:
    """Per tick (mode, weight, reason, silence_ticks, changed); ``hear``: tick -> age."""
    out = {}
    for k in ticks:
        if k in hear:
            wd.heard(k, hear[k])
        st = wd.update(k)
        out[k] = (st.mode, st.weight, st.reason, st.silence_ticks, st.changed)
    return out


def test_silence_safe_resume_schedule_hand_computed() -> None:
    wd = LinkWatchdog(silence_ticks=5, max_age_ticks=3, grace_ticks=10, resume_ticks=4)
    hear = {k: 0 for k in range(3)} | {k: 1 for k in range(9, 30)}
    t = _trace(wd, range(30), hear)
    assert [t[k][3] for k in range(7)] == [0, 0, 0, 1, 2, 3, 4]
    assert all(t[k][:2] == (NORMAL, 1.0) and not t[k][4] for k in range(7))
    assert t[7] == (SAFE, 0.0, "silence", 5, True)  # 5 ticks after the last fresh (2)
    assert t[8] == (SAFE, 0.0, "silence", 6, False)
    assert t[9] == (RESUMING, 0.0, "fresh", 0, True)
    assert [t[k][1] for k in (10, 11, 12)] == [0.25, 0.5, 0.75]
    assert all(t[k][0] == RESUMING and not t[k][4] for k in (10, 11, 12))
    assert t[13] == (NORMAL, 1.0, "resumed", 0, True)
    assert t[14][:2] == (NORMAL, 1.0) and not t[14][4]
    assert wd.intervals == 1


def test_age_equal_to_max_age_is_fresh_one_more_is_stale() -> None:
    wd = LinkWatchdog(silence_ticks=4, max_age_ticks=3, grace_ticks=100, resume_ticks=2)
    t = _trace(wd, range(20), {k: 3 if k < 5 else 4 for k in range(20)})
    assert all(t[k][0] == NORMAL for k in range(8))
    assert t[8] == (SAFE, 0.0, "stale", 4, True)  # last fresh at 4; heard since, all stale
    assert wd.last_heard_k == 19 and wd.last_fresh_k == 4


def test_resuming_falls_back_to_safe_when_silent_again() -> None:
    wd = LinkWatchdog(silence_ticks=3, max_age_ticks=10, grace_ticks=100, resume_ticks=10)
    t = _trace(wd, range(20), {0: 0, 6: 0})
    assert t[3] == (SAFE, 0.0, "silence", 3, True)
    assert t[6] == (RESUMING, 0.0, "fresh", 0, True)
    assert t[7][:2] == (RESUMING, 0.1) and t[8][:2] == (RESUMING, 0.2)
    assert t[9] == (SAFE, 0.0, "silence", 3, True)
    assert wd.intervals == 2


def test_startup_grace_counts_from_tick_zero() -> None:
    wd = LinkWatchdog(silence_ticks=2, max_age_ticks=10, grace_ticks=6, resume_ticks=1)
    t = _trace(wd, range(10), {8: 0})
    assert [t[k][3] for k in range(6)] == [0, 1, 2, 3, 4, 5]
    assert all(t[k][0] == NORMAL for k in range(6))
    assert t[6] == (SAFE, 0.0, "startup", 6, True)
    assert t[8] == (RESUMING, 0.0, "fresh", 0, True)
    assert t[9] == (NORMAL, 1.0, "resumed", 1, True)  # a ramp of one tick


def test_first_message_before_the_grace_ends_starts_the_silence_clock() -> None:
    wd = LinkWatchdog(silence_ticks=3, max_age_ticks=10, grace_ticks=50, resume_ticks=1)
    t = _trace(wd, range(10), {2: 0})
    assert [t[k][3] for k in range(5)] == [0, 1, 0, 1, 2]
    assert t[5] == (SAFE, 0.0, "silence", 3, True)


def test_heard_keeps_the_newest_ticks_whatever_the_order() -> None:
    wd = LinkWatchdog(silence_ticks=5, max_age_ticks=3, grace_ticks=10, resume_ticks=1)
    wd.heard(10, 0)
    wd.heard(7, 0)  # an older tick reported after a newer one
    assert (wd.last_heard_k, wd.last_fresh_k) == (10, 10)
    wd.heard(12, 9)  # stale: heard, not fresh
    assert (wd.last_heard_k, wd.last_fresh_k) == (12, 10)
    wd.heard(11, 0)
    assert (wd.last_heard_k, wd.last_fresh_k) == (12, 11)


def test_disabled_watchdog_never_leaves_normal_nor_reports_a_change() -> None:
    wd = LinkWatchdog(silence_ticks=1, max_age_ticks=0, grace_ticks=0, resume_ticks=1,
                      enabled=False)
    for k in range(50):
        st = wd.update(k)
        assert (st.mode, st.weight, st.changed) == (NORMAL, 1.0, False)
    assert wd.intervals == 0


def test_zero_silence_and_resume_are_held_at_one_tick() -> None:
    wd = LinkWatchdog(silence_ticks=0, max_age_ticks=5, grace_ticks=0, resume_ticks=0)
    assert (wd.silence, wd.resume) == (1, 1)
    assert wd.enabled is True
    t = _trace(wd, range(6), {1: 0, 3: 0})
    assert t[0] == (SAFE, 0.0, "startup", 0, True)  # a start-up grace of 0 ticks
    assert t[1] == (RESUMING, 0.0, "fresh", 0, True)
    assert t[2] == (SAFE, 0.0, "silence", 1, True)  # one tick without a message is silence
    assert t[3][0] == RESUMING and t[4][0] == SAFE


def test_blend_torque_weights_and_clips_at_the_bound_exactly() -> None:
    assert blend_torque([2.0, -4.0], [6.0, 0.0], 0.75, (10.0, 10.0)) == [5.0, -1.0]
    assert blend_torque([10.0, -5.0], [10.0, -5.0], 0.5, (10.0, 5.0)) == [10.0, -5.0]
    assert blend_torque([10.5, -5.5], [10.5, -5.5], 1.0, (10.0, 5.0)) == [10.0, -5.0]
    assert blend_torque([-3.0, 3.0], [0.0, 0.0], 0.0, (1.0, 2.0)) == [-1.0, 2.0]
    with pytest.raises(ValueError):
        blend_torque([1.0], [1.0, 2.0], 0.5, (1.0, 1.0))


def test_guard_ramp_edges() -> None:
    g = HorizonGuard(horizon_ticks=10, ramp_ticks=4)
    rhat, r_s = [0.0, 8.0], [4.0, 0.0]
    assert g.apply(rhat, r_s, 10) is rhat and g.active_ticks == 0
    assert g.apply(rhat, r_s, 11) == [1.0, 6.0]  # w = 1/4
    assert g.apply(rhat, r_s, 13) == [3.0, 2.0]  # w = 3/4
    out = g.apply(rhat, r_s, 14)
    assert out == r_s and out is not r_s  # a copy: the caller's sample is not shared
    assert g.active_ticks == 3
    with pytest.raises(ValueError):
        g.apply([0.0], r_s, 12)


def test_guard_without_ramp_switches_at_the_horizon() -> None:
    g = HorizonGuard(horizon_ticks=5, ramp_ticks=0)
    assert g.apply([1.0], [2.0], 5) == [1.0]
    assert g.apply([1.0], [2.0], 6) == [2.0]
    assert HorizonGuard(5, -3).ramp == 0
    assert HorizonGuard(5, 2).horizon == 5
