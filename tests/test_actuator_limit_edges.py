"""The actuator limiter (``common/control/limits.py``) at the limits exactly.

The module doc: a torque is clipped to [-tau_max, tau_max] (a torque *at* the limit is
delivered as it is, and is not counted), a NaN torque becomes 0, and a joint moving
faster than ``qd_max`` (strictly) gets no torque that would speed it up; a zero torque
is not "removed". Each tick on which a limit acted is counted once, whatever the joints.
"""

from __future__ import annotations

import math

from common.control.limits import ActuatorLimiter, Limits


def _limiter() -> ActuatorLimiter:
    return ActuatorLimiter(Limits(tau_max=(2.0, 1.0), qd_max=(1.0, 0.5)))


def test_torque_at_the_limit_is_delivered_and_not_counted() -> None:
    lim = _limiter()
    assert lim.apply([2.0, -1.0], [0.0, 0.0]) == [2.0, -1.0]
    assert lim.apply([-2.0, 1.0], [0.0, 0.0]) == [-2.0, 1.0]
    assert not lim.active and lim.counts() == {"tau_saturated_ticks": 0,
                                               "speed_limited_ticks": 0}


def test_speed_at_the_limit_keeps_its_torque() -> None:
    lim = _limiter()
    assert lim.apply([1.5, -0.5], [1.0, -0.5]) == [1.5, -0.5]
    assert not lim.active and lim.speed_limited_ticks == 0


def test_zero_torque_of_a_speeding_joint_is_not_counted() -> None:
    lim = _limiter()
    assert lim.apply([0.0, 0.0], [3.0, -3.0]) == [0.0, 0.0]
    assert not lim.active and lim.speed_limited_ticks == 0


def test_both_joints_limited_on_one_tick_count_once_each_kind() -> None:
    lim = _limiter()
    out = lim.apply([5.0, -7.0], [0.0, -0.6])  # both clipped; joint 1 also speeding
    assert out == [2.0, 0.0] and lim.active
    assert lim.counts() == {"tau_saturated_ticks": 1, "speed_limited_ticks": 1}
    out = lim.apply([math.nan, 0.2], [0.0, 0.0])
    assert out == [0.0, 0.2] and lim.active
    assert lim.counts() == {"tau_saturated_ticks": 2, "speed_limited_ticks": 1}
    assert lim.apply([0.1, 0.1], [0.0, 0.0]) == [0.1, 0.1] and not lim.active


def test_the_limiter_does_not_change_the_commanded_list() -> None:
    lim = _limiter()
    cmd = [9.0, -9.0]
    lim.apply(cmd, [0.0, 0.0])
    assert cmd == [9.0, -9.0]
    assert lim.limits.tau_max == (2.0, 1.0) and lim.tau_max == (2.0, 1.0)
    assert lim.qd_max == (1.0, 0.5)


def test_a_fresh_limiter_has_not_acted() -> None:
    lim = _limiter()
    assert lim.active is False
    assert lim.counts() == {"tau_saturated_ticks": 0, "speed_limited_ticks": 0}


def test_clipping_from_above_alone_is_counted() -> None:
    lim = _limiter()
    assert lim.apply([5.0, 0.0], [0.0, 0.0]) == [2.0, 0.0]
    assert lim.active and lim.saturated_ticks == 1
    assert lim.apply([0.0, 1.5], [0.0, 0.0]) == [0.0, 1.0]
    assert lim.active and lim.saturated_ticks == 2 and lim.speed_limited_ticks == 0
