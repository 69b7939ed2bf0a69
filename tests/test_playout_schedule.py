"""The playout buffer and the per-side peer input, against models written in the test.

Fixed playout (``common/control/playout.py``'s module doc): at tick k the sample of tick
``k - T_v`` is used; if it has not arrived, the newest earlier sample that did. So the
sample used is ``max{s : s arrived by k, s <= k - T_v}``, computed here from the arrival
list directly. Adaptive playout: every ``window / 4`` ticks (and not before a pending
switch) T_v moves towards the ``percentile`` of the ages of the last ``window`` ticks'
arrivals plus the margin, capped, by at most ``step``, and only when the move exceeds
half a margin; the switch takes effect ``lead`` ticks later. The percentile is taken here
with a sort of the recent ages (the buffer keeps a histogram).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from common.control.node import PeerSample
from common.control.peer_input import PeerInput
from common.control.playout import PlayoutBuffer, PlayoutConfig, replica_delay
from common.control.safety import LinkWatchdog


def _sample(k: int, playout: list[int] | None = None) -> PeerSample:
    return PeerSample(k, [float(k)], [0.0], 0, -1, playout)


def _arrivals(rng: np.random.Generator, ticks: int, lo: int, hi: int,
              lost: float) -> dict[int, list[int]]:
    """Arrival tick -> sample ticks: delays lo..hi (so out of order), some lost."""
    out: dict[int, list[int]] = {}
    for s in range(ticks):
        if rng.random() >= lost:
            out.setdefault(s + int(rng.integers(lo, hi + 1)), []).append(s)
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_fixed_playout_uses_the_newest_sample_due(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tv, ticks = 12, 400
    arrivals = _arrivals(rng, ticks, 2, 30, lost=0.15)
    buf = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=tv), dt=0.001, history=200)
    assert buf.enabled and buf.tv(0) == tv and buf.announcement() == [tv, tv, 0]
    arrived: list[int] = []
    late = 0
    for k in range(ticks):
        for s in arrivals.get(k, []):
            buf.offer(k, s, _sample(s))
            arrived.append(s)
            late += k - s > tv
        got = buf.release(k)
        due = [s for s in arrived if s <= k - tv]
        expect = max(due) if due else None
        assert (None if got is None else got.k) == expect, k
    assert buf.late_for_playout == late > 0
    assert buf.newest_k == max(arrived) and buf.newest.k == buf.newest_k


def test_a_sample_overwritten_in_the_ring_is_not_used() -> None:
    """History 4 (5 slots): a sample 5 ticks newer lands in the slot of the one held."""
    buf = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=2), dt=0.001, history=4)
    buf.offer(0, 0, _sample(0))
    assert buf.release(2).k == 0
    assert buf.release(3).k == 0  # sample 1 lost: the newest earlier one
    buf.offer(4, 5, _sample(5))  # same slot as 0 (5 % 5)
    assert buf.release(4) is None  # 0 is gone, 2 never came
    assert buf.release(7).k == 5


def test_fixed_playout_delay_is_held_at_the_history() -> None:
    buf = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=500), dt=0.001, history=100)
    assert buf.tv(0) == 100 and buf.announcement() == [100, 100, 0]
    fine = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=3), dt=0.0005, history=100)
    assert fine.tv(0) == 6


def test_off_mode_hands_out_the_newest_and_counts_nothing() -> None:
    buf = PlayoutBuffer(PlayoutConfig(), dt=0.001, history=10)
    assert not buf.enabled and buf.release(0) is None
    buf.offer(0, 0, _sample(0))  # the peer's first tick is a sample like any other
    assert buf.release(0).k == 0
    buf.offer(5, 3, _sample(3))
    buf.offer(6, 1, _sample(1))  # older: not the newest
    assert buf.release(6).k == 3
    buf.offer(40, 4, _sample(4))
    assert buf.release(40).k == 4 and buf.late_for_playout == 0
    assert buf._slot_k == [-1] * 11  # nothing stored in the ring


def _adaptive_reference(cfg: PlayoutConfig, dt: float, history: int, ages_at: dict[int, int],
                        ticks: int, tv0: int) -> list[list[int]]:
    """The announced [before, after, switch] per tick, recomputed from the module doc."""
    window = max(1, round(cfg.window_s / dt))
    every = max(1, window // 4)
    margin = round(cfg.margin_ms * 1e-3 / dt)
    step = max(1, round(cfg.step_ms * 1e-3 / dt))
    cap = min(history, round(cfg.max_ms * 1e-3 / dt))
    lead = round((cfg.lead_ms if cfg.lead_ms is not None else cfg.max_ms) * 1e-3 / dt) + 1
    before = after = tv0
    switch = 0
    seen: deque[tuple[int, int]] = deque()
    out = []
    for k in range(ticks):
        if k in ages_at:
            seen.append((k, min(max(ages_at[k], 0), history + 1)))
        while seen and seen[0][0] <= k - window:  # only the last `window` ticks count
            seen.popleft()
        if k % every == 0 and k >= switch and seen:
            recent = sorted(a for _, a in seen)
            pct = recent[int(len(recent) * cfg.percentile / 100.0)]
            target = min(pct + margin, cap)
            if abs(target - after) > margin // 2:
                before, after, switch = after, after + max(-step, min(step, target - after)), \
                    k + lead
        out.append([before, after, switch])
    return out


def test_adaptive_schedule_matches_the_documented_rule() -> None:
    rng = np.random.default_rng(7)
    dt, history, ticks = 0.001, 300, 3000
    cfg = PlayoutConfig(mode="adaptive", percentile=90.0, window_s=0.2, max_ms=95,
                        margin_ms=6, step_ms=9, lead_ms=60, initial_ms=10)
    # ages: around 40 ticks, then around 110, then a few negative and huge ones, then 20
    ages_at = {}
    for k in range(ticks):
        if rng.random() < 0.7:
            base = 40 if k < 1000 else 110 if k < 2000 else 20
            a = base + int(rng.integers(-8, 9))
            if 2000 <= k < 2100 and k % 10 == 0:
                a = -3 if k % 20 else 900
            ages_at[k] = a
    buf = PlayoutBuffer(cfg, dt, history)
    expect = _adaptive_reference(cfg, dt, history, ages_at, ticks, 10)
    got = []
    for k in range(ticks):
        if k in ages_at:
            buf.offer(k, k - ages_at[k], _sample(k - ages_at[k]))
        buf.release(k)
        got.append(buf.announcement())
    assert got == expect
    schedule = [[10, 10, 0], *expect]
    changes = sum(1 for i in range(1, len(schedule)) if schedule[i] != schedule[i - 1])
    assert buf.changes == changes > 10
    assert max(a for _, a, _ in expect) == 95  # capped at max_ms (ages reach ~118)
    assert expect[-1][1] < 40  # came back down


def test_adaptive_start_and_first_decision() -> None:
    cfg = PlayoutConfig(mode="adaptive", window_s=0.04, margin_ms=2, step_ms=100,
                        max_ms=80, lead_ms=5, percentile=50.0)
    buf = PlayoutBuffer(cfg, dt=0.001, history=100, nominal_delay_s=0.01)
    assert buf.tv(0) == 20  # 10 ms nominal + 5 margins of 2 ms
    for k in range(11):
        buf.offer(k, k - 30, _sample(k - 30))  # ages of 30
        buf.release(k)
    # decided at k = 0 (one arrival, age 30): 30 + 2 -> 32, effective at 0 + 5 + 1
    assert buf.announcement() == [20, 32, 6]
    assert buf.tv(5) == 20 and buf.tv(6) == 32


@pytest.mark.parametrize("percentile, ages, expect", [
    (100.0, [30, 31, 44, 30], 44 + 2),  # the 100th percentile is the oldest age
    (0.0, [-5, -5, 9, 12], 0 + 2),  # the youngest; a negative age (skewed clocks) counts as 0
    (50.0, [10, 20, 30, 40], 30 + 2),  # rank int(4 * 0.5) = 2 of the sorted ages
])
def test_adaptive_percentile_rank_of_the_recent_ages(percentile: float, ages: list[int],
                                                      expect: int) -> None:
    """The first decision (at tick len(ages)) from the ages of that many arrivals."""
    cfg = PlayoutConfig(mode="adaptive", window_s=0.016, margin_ms=2, step_ms=100,
                        max_ms=80, lead_ms=5, percentile=percentile, initial_ms=15)
    buf = PlayoutBuffer(cfg, dt=0.001, history=100)
    k = 0
    for k, a in enumerate(ages, start=1):  # ticks 1..n: no decision before tick 4
        buf.offer(k, k - a, _sample(k - a))
        buf.release(k)
    assert k == 4 and buf.announcement() == [15, expect, 4 + 6]


def _adaptive(ages: dict[int, int], **cfg: float) -> list[list[int]]:
    """The announcement after each tick 1..max(ages) with these arrival ages."""
    buf = PlayoutBuffer(PlayoutConfig(mode="adaptive", **cfg), dt=0.001, history=200)
    out = []
    for k in range(1, max(ages) + 1):
        buf.offer(k, k - ages[k], _sample(k - ages[k]))
        buf.release(k)
        out.append(buf.announcement())
    return out


def test_adaptive_one_tick_window_decides_every_tick_by_one_tick_steps() -> None:
    """window 1 tick: only this tick's arrival counts, a decision every tick (window // 4
    held at 1), a step of 1 ms moves T_v by one tick, decided one tick ahead."""
    got = _adaptive({k: 30 if k % 2 else 0 for k in range(1, 5)}, window_s=0.001,
                    percentile=50.0, margin_ms=0, step_ms=1, lead_ms=0, max_ms=50,
                    initial_ms=10)
    assert got == [[10, 11, 2], [11, 10, 3], [10, 11, 4], [11, 10, 5]]


def test_adaptive_decides_every_quarter_window_in_whole_ticks() -> None:
    """window 10 ticks: a decision every 2 ticks (10 // 4), at ticks 0, 2, 4, ..."""
    buf = PlayoutBuffer(PlayoutConfig(mode="adaptive", window_s=0.01, percentile=50.0,
                                      margin_ms=0, step_ms=100, lead_ms=0, initial_ms=10),
                        dt=0.001, history=200)
    seen = []
    for k, age in enumerate([30, 60, 60]):
        buf.offer(k, k - age, _sample(k - age))
        buf.release(k)
        seen.append(buf.announcement())
    assert seen == [[10, 30, 1], [10, 30, 1], [30, 60, 3]]


def test_adaptive_moves_only_by_more_than_half_a_margin() -> None:
    """margin 4 ticks: a target 2 ticks away (half a margin) is no reason to change."""
    got = _adaptive({1: 14, 2: 13, 3: 13}, window_s=0.004, percentile=50.0, margin_ms=4,
                    step_ms=100, lead_ms=0, initial_ms=20)
    assert got == [[20, 20, 0], [20, 20, 0], [20, 17, 4]]


def test_adaptive_window_drops_an_arrival_exactly_one_window_old() -> None:
    """window 4 ticks, 100th percentile: the age-50 arrival of tick 1 counts up to tick 4
    and is gone at tick 5 (the window holds ticks k-3..k)."""
    got = _adaptive({1: 50, 2: 10, 3: 10, 4: 10, 5: 10}, window_s=0.004, percentile=100.0,
                    margin_ms=0, step_ms=100, lead_ms=0, initial_ms=10)
    assert got == [[10, 50, 2]] * 4 + [[50, 10, 6]]


def test_adaptive_start_without_a_nominal_delay_is_five_margins() -> None:
    buf = PlayoutBuffer(PlayoutConfig(mode="adaptive"), dt=0.001, history=4000)
    assert buf.tv(0) == 100


def test_nothing_due_has_arrived_so_nothing_is_used() -> None:
    """T_v = 2: sample 1 arrives early, sample 0 never; at tick 2 (sample 0's turn) no
    sample is due, so none is used, not the newer sample 1."""
    buf = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=2), dt=0.001, history=50)
    buf.offer(1, 1, _sample(1))
    assert buf.release(1) is None
    assert buf.release(2) is None
    assert buf.release(3).k == 1


def test_when_t_v_falls_the_newest_skipped_sample_is_used() -> None:
    """Samples 1 and 3 arrive early (ages 8 and 11); the first age makes T_v fall from 20
    to 10 at tick 20 (decided at 9, 10 + 1 ticks ahead). At tick 20 the target is sample
    10, lost: the newest earlier sample that arrived is 3, although ticks 0..9 were
    never a target while T_v was 20."""
    cfg = PlayoutConfig(mode="adaptive", window_s=0.004, margin_ms=2, step_ms=50,
                        lead_ms=10, initial_ms=25, percentile=90.0, max_ms=80)
    buf = PlayoutBuffer(cfg, dt=0.001, history=20)
    used = {}
    for k in range(23):
        for s in {9: [1], 14: [3]}.get(k, []):
            buf.offer(k, s, _sample(s))
        got = buf.release(k)
        used[k] = None if got is None else got.k
    assert buf.announcement() == [20, 10, 20]
    assert all(used[k] is None for k in range(20))
    assert [used[20], used[21], used[22]] == [3, 3, 3]


def _gaps(tv: int, history: int, arrivals: dict[int, int], releases: list[int]) -> list:
    """Fixed playout released only at the given ticks (a caller that skipped ticks):
    the target jumps, and the ticks skipped over are searched like any gap."""
    buf = PlayoutBuffer(PlayoutConfig(mode="fixed", delay_ms=tv), dt=0.001, history=history)
    out = []
    for k in range(max(releases) + 1):
        if k in arrivals:
            buf.offer(k, arrivals[k], _sample(arrivals[k]))
        if k in releases:
            got = buf.release(k)
            out.append(None if got is None else got.k)
    return out


def test_a_target_jump_uses_the_newest_due_sample_of_the_ticks_skipped() -> None:
    # target 2 lost, tick 1 skipped over: sample 1 (not 0, not the early sample 3)
    assert _gaps(1, 20, {0: 0, 1: 1, 3: 3}, [0, 1, 3]) == [None, 0, 1]
    # target 4 and 3 lost, ticks 1..3 skipped over: sample 2, the newest that arrived
    assert _gaps(1, 20, {0: 0, 1: 1, 2: 2}, [0, 1, 5]) == [None, 0, 2]
    # the first release at target 2: samples 0..1 were never a target; 1 is due
    assert _gaps(0, 20, {0: 0, 1: 1}, [2]) == [1]
    # a sample older than the history is not used, even if its slot still holds it
    assert _gaps(0, 4, {0: 0}, [7]) == [None]


def test_replica_delay_follows_the_announcement() -> None:
    assert replica_delay(None, 10, 7) == 7
    assert replica_delay([3, 9, 10], 9, 7) == 3
    assert replica_delay([3, 9, 10], 10, 7) == 9


# -- PeerInput ---------------------------------------------------------------------------


def _peer_input(cfg: PlayoutConfig, max_n: int = 50) -> PeerInput:
    return PeerInput(PlayoutBuffer(cfg, 0.001, 100), LinkWatchdog(5, 20, 30, 2), dt=0.001,
                     max_n=max_n)


def test_peer_input_starts_normal_before_its_first_watch() -> None:
    pi = _peer_input(PlayoutConfig())
    st = pi.state
    assert (st.mode, st.weight, st.reason, st.silence_ticks, st.changed) == \
        ("normal", 1.0, "", 0, False)
    assert pi.watchdog.intervals == 0 and pi.announce is None and pi.events == []


def test_peer_input_off_mode_takes_the_newest_and_sets_its_age_within_bounds() -> None:
    pi = _peer_input(PlayoutConfig(), max_n=8)
    assert pi.announcement() is None and pi.n_replica(0) is None
    assert pi.release(0) is None
    pi.offer(0, _sample(0))  # the peer's first tick is a sample like any other
    assert pi.release(0).k == 0
    pi.offer(10, _sample(7))
    pi.offer(10, _sample(6))  # older: ignored
    s = pi.release(10)
    assert (s.k, s.n) == (7, 3)
    assert pi.release(30).n == 8  # 23 ticks old, held at max_n
    assert pi.release(5).n == 0  # a sample "from the future" (skewed clock): age 0
    assert pi.events == []  # no playout events when playout is off


def test_peer_input_hears_the_arrival_tick_and_the_peers_schedule() -> None:
    pi = _peer_input(PlayoutConfig())
    pi.offer(40, _sample(35, playout=[4, 6, 90]), k_arrival=38)
    assert (pi.watchdog.last_heard_k, pi.watchdog.last_fresh_k) == (38, 38)
    assert pi.announce == [4, 6, 90]
    assert pi.n_replica(89) == 4 and pi.n_replica(90) == 6
    pi.offer(41, _sample(36))  # no schedule in this one: the last one stays
    assert pi.announce == [4, 6, 90]
    pi.offer(70, _sample(45))  # 25 ticks old: heard, not fresh (max_age 20)
    assert (pi.watchdog.last_heard_k, pi.watchdog.last_fresh_k) == (70, 41)


def test_peer_input_fixed_playout_announces_once_and_releases_due_samples() -> None:
    pi = _peer_input(PlayoutConfig(mode="fixed", delay_ms=4))
    assert pi.announcement() == [4, 4, 0]
    for k in range(12):
        pi.offer(k, _sample(k - 1))
        s = pi.release(k)
        assert (None if s is None else (s.k, s.n)) == (None if k < 4 else (k - 4, 4))
    assert pi.events == [("playout", {"t": 0.0, "k": 0, "mode": "fixed", "t_v_ms": 4.0,
                                      "switch_k": 0, "late_for_playout": 0})]


def test_peer_input_playout_event_carries_the_time_of_its_tick() -> None:
    pi = _peer_input(PlayoutConfig(mode="fixed", delay_ms=2))
    pi.offer(7, _sample(5))
    assert pi.release(7).k == 5
    assert pi.events == [("playout", {"t": pytest.approx(0.007), "k": 7, "mode": "fixed",
                                      "t_v_ms": 2.0, "switch_k": 0, "late_for_playout": 0})]
    pi.release(8)
    assert len(pi.events) == 1  # the schedule did not change: no second event


def test_peer_input_safety_events_and_summary() -> None:
    pi = _peer_input(PlayoutConfig(mode="fixed", delay_ms=3))
    pi.events.clear()
    for k in range(40):
        if k < 10:
            pi.offer(k, _sample(k))
        pi.release(k)
        st = pi.watch(k, None if k < 20 else [0.5])
        assert pi.state is st
    pi.events.pop(0)  # the playout announcement at the first release
    assert pi.events == [("safety", {"t": pytest.approx(0.014), "k": 14, "mode": "safe",
                                     "reason": "silence", "silence_ms": pytest.approx(5.0)})]
    assert pi.summary(40, 12, 3) == {
        "t": pytest.approx(0.04), "guard_horizon_steps": 12, "guard_active_ticks": 3,
        "safe_intervals": 1, "playout_mode": "fixed", "late_for_playout": 0,
        "t_v_ms": pytest.approx(3.0)}
    pi.offer(40, _sample(40))
    pi.release(40)
    pi.watch(40, [0.5])
    assert pi.events[-1] == ("safety", {"t": pytest.approx(0.04), "k": 40,
                                        "mode": "resuming", "reason": "fresh",
                                        "silence_ms": 0.0, "q": [0.5]})
