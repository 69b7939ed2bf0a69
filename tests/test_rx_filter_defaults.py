"""The receive filter's defaults and joint count, where a user reaches them.

``RxFilter()`` built without arguments must behave as its signature documents (a 10 s
delay limit, a 1024-message duplicate window; with a t0, 1 ms ticks, 2 ms early, 1 s
late, a 1000-tick sequence window), checked at each limit's edge against a filter given
those values explicitly, and by hand for the delay limit and the duplicate window.
``n_joints`` is validated by name, and a filter of another joint count than the paper's
decodes its own messages and hellos, not the paper's.
"""

from __future__ import annotations

import pytest

from common.net.hello import encode_hello
from common.net.rx_filter import RxFilter
from common.net.wire import StateMsg, encode

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
S = 1_000_000_000


def msg(seq: int, t_ns: int, n: int = 2, k: int | None = None) -> StateMsg:
    z = [0.0] * n
    return StateMsg(kind="m2s", seq=seq, k=seq if k is None else k, t_ns=t_ns, r=z, q_d=z,
                    qd_d=z, tau=z, q=z, qd=z)


def test_default_delay_limit_is_ten_seconds() -> None:
    f = RxFilter()
    assert f.offer(msg(0, T0), T0 + 10 * S)
    assert not f.offer(msg(1, T0 + 1), T0 + 1 + 10 * S + 1)
    assert f.last_reason == "absurd_delay"


def test_default_duplicate_window_is_1024_messages() -> None:
    f = RxFilter()
    for seq in range(1025):
        assert f.offer(msg(seq, T0 + seq * MS), T0 + seq * MS + MS)
    late = T0 + 2 * S
    assert not f.offer(msg(0, T0), late) and f.last_reason == "stale"  # forgotten
    assert not f.offer(msg(1, T0 + MS), late) and f.last_reason == "duplicate"  # remembered


def test_default_timeline_limits_are_the_documented_ones() -> None:
    explicit = dict(dt_ns=1_000_000, early_ns=2_000_000, late_ns=1_000_000_000,
                    seq_window=1000)
    arrivals = []
    for k in (1, 999, 1000, 5000, 20_000):
        tick_ns = T0 + k * MS
        for late in (-2 * MS - 1, -2 * MS, 0, S, S + 1):
            arrivals.append((msg(k, tick_ns + late, k=k), tick_ns + late + 5 * MS))
        for seq in (k - 1001, k - 1000, k + 2, k + 3):
            if seq >= 0:
                arrivals.append((msg(seq, tick_ns, k=k), tick_ns + 5 * MS))
    verdicts = {}
    for name, kw in (("default", {}), ("explicit", explicit)):
        out = []
        for m, t_recv in arrivals:
            f = RxFilter("m2s", t0_ns=T0, **kw)
            out.append(f.last_reason if not f.offer(m, t_recv) else "")
        verdicts[name] = out
    assert verdicts["default"] == verdicts["explicit"]
    assert {"", "tick_time", "future", "seq_window"} <= set(verdicts["explicit"])


def test_reset_forgets_the_newest_arrival_time() -> None:
    f = RxFilter()
    assert f.offer(msg(0, T0), T0 + MS) and f.newest_recv_ns == T0 + MS
    f.reset()
    assert f.newest_recv_ns == 0 and f.newest is None and f.received == 0


@pytest.mark.parametrize("bad", [0, -1, 2.0, True, None])
def test_joint_count_is_checked_by_name(bad: object) -> None:
    with pytest.raises(ValueError) as ei:
        RxFilter(n_joints=bad)  # type: ignore[arg-type]
    assert str(ei.value) == f"n_joints must be an int >= 1, got {bad!r}"


def test_a_one_joint_arm_is_accepted() -> None:
    f = RxFilter("m2s", n_joints=1)
    assert f.offer_bytes(encode(msg(0, T0, n=1)), T0 + MS) is not None


def test_a_three_joint_filter_decodes_its_own_messages_and_hellos() -> None:
    f = RxFilter("m2s", n_joints=3)
    assert f.offer_bytes(encode(msg(0, T0, n=3)), T0 + MS) is not None
    assert f.offer_bytes(encode(msg(1, T0 + MS, n=2)), T0 + 2 * MS) is None
    assert f.last_reason == "length"
    # a genuine hello of this arm arriving now is a late hello; one of a 2-joint arm is
    # only something that looks like a hello
    assert f.offer_bytes(encode_hello(msg(0, T0, n=3), T0 + S, 0), T0 + 3 * MS) is None
    assert f.last_reason == "late_hello"
    assert f.offer_bytes(encode_hello(msg(0, T0, n=2), T0 + S, 0), T0 + 3 * MS) is None
    assert f.last_reason == "hello_lookalike"


def test_delay_of_a_message_without_an_offset() -> None:
    """One host, no offset: the delay is the receive time minus the send time."""
    assert RxFilter.delay_s(msg(0, T0), T0 + 1_500_000) == pytest.approx(1.5e-3, abs=1e-15)
    assert RxFilter.delay_s(msg(0, T0), T0 + 1_500_000, 500_000) == pytest.approx(2e-3)
