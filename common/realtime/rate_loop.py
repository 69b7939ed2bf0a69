"""Fixed-rate loop timing for the 1 kHz master and slave loops.

- :class:`RateLoop` wakes on absolute deadlines ``t0 + k * period`` (sleep until about
  ``spin_ns`` before the deadline, then busy-spin on CLOCK_MONOTONIC), so it never drifts;
  it records each tick's lateness and counts missed ticks.
- :class:`LatenessStats` stores lateness samples in a preallocated array (one store per
  tick) and computes percentiles only when asked.
- :func:`try_realtime` asks for SCHED_FIFO and degrades gracefully where not permitted.
- :func:`freeze_gc` collects and freezes the heap once long-lived state is built.
- :func:`cpu_times` / :func:`steal_time_fraction` read hypervisor steal time from
  ``/proc/stat`` before and after a run, to report (not hide) what the host took.
"""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import os
import signal
import sys
import time
from collections.abc import Callable

import numpy as np

_now = time.monotonic_ns  # CLOCK_MONOTONIC, system-wide on Linux


class LatenessStats:
    """Accumulator of per-tick lateness (ns) plus the number of missed ticks.

    ``record`` is one array store; when more than ``capacity`` ticks are recorded the
    oldest samples are overwritten (ring) but ``count`` and ``max_ns`` stay exact.
    """

    def __init__(self, capacity: int = 600_000) -> None:
        self._buf = np.zeros(max(1, int(capacity)), dtype=np.int64)
        self.count = 0
        self.missed = 0
        self.max_ns = 0

    def record(self, lateness_ns: int) -> None:
        """Store one tick's lateness in ns."""
        self._buf[self.count % self._buf.shape[0]] = lateness_ns
        self.count += 1
        if lateness_ns > self.max_ns:
            self.max_ns = lateness_ns

    def add_missed(self, n: int) -> None:
        """Count ``n`` ticks that were skipped."""
        self.missed += n

    def samples_ns(self) -> np.ndarray:
        """The stored lateness samples (the newest ``capacity`` of them), unordered."""
        return self._buf[: min(self.count, self._buf.shape[0])].copy()

    def summary(self) -> dict[str, float | int]:
        """Lateness percentiles in microseconds, max, missed ticks and their fraction."""
        s = self.samples_ns()
        total = self.count + self.missed
        out: dict[str, float | int] = {
            "ticks": self.count,
            "missed": self.missed,
            "missed_frac": self.missed / total if total else 0.0,
            "max_us": self.max_ns / 1e3,
        }
        if s.size:
            p50, p99, p999 = np.percentile(s, [50.0, 99.0, 99.9])
            out.update(p50_us=float(p50) / 1e3, p99_us=float(p99) / 1e3, p999_us=float(p999) / 1e3)
        else:
            out.update(p50_us=0.0, p99_us=0.0, p999_us=0.0)
        return out


class RateLoop:
    """Absolute-deadline rate loop.

    Tick ``k`` is due at ``t0 + k * period_ns``. :meth:`wait` sleeps until
    ``deadline - spin_ns``, spins to the deadline, records ``now - deadline`` and returns
    ``k``. If the caller comes back later than one full period past a deadline, the
    ticks whose deadlines have passed are skipped (counted in ``missed``) and the newest
    passed one is returned at once, so ``k`` always tracks wall time:
    ``t0 + k * period <= now < t0 + (k + 1) * period`` right after a late tick.
    Callers see skipped ticks as jumps in ``k``.

    Usage::

        loop = RateLoop()
        loop.start()
        while running:
            k = loop.wait()
            step(k)
        print(loop.stats.summary())
    """

    def __init__(
        self, period_ns: int = 1_000_000, spin_ns: int = 200_000, capacity: int = 600_000,
        lead_ns: int = 0,
    ) -> None:
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, int(spin_ns))
        #: how long before a deadline :meth:`wait` runs its ``before_spin`` work (at
        #: least the spin; the real-time runner wakes 150 us before the spin, so that
        #: the work ends before it)
        self.lead_ns = max(self.spin_ns, int(lead_ns))
        self.stats = LatenessStats(capacity)
        self.t0_ns = 0
        self.k = -1
        self._started = False

    @property
    def missed(self) -> int:
        """Number of skipped ticks so far."""
        return self.stats.missed

    def start(self, t0_ns: int | None = None) -> None:
        """Set tick 0's deadline (default: now); the first :meth:`wait` returns tick 0."""
        self.t0_ns = _now() if t0_ns is None else int(t0_ns)
        self.k = -1
        self._started = True

    def deadline_ns(self, k: int) -> int:
        """CLOCK_MONOTONIC deadline of tick ``k``."""
        return self.t0_ns + k * self.period_ns

    def wait(self, before_spin: Callable[[], object] | None = None) -> int:
        """Block until the next tick is due and return its index. ``before_spin``, if
        given, is called ``lead_ns`` before the deadline, then the wait goes on (sleep,
        spin) as without it; not when the deadline has passed already (a late tick)."""
        if not self._started:
            self.start()
        period = self.period_ns
        k = self.k + 1
        deadline = self.t0_ns + k * period
        now = _now()
        late = now - deadline
        if late >= period:  # more than one period late: skip to the newest passed deadline
            skip = late // period
            self.stats.add_missed(skip)
            k += skip
            deadline += skip * period
        elif late < 0:
            if before_spin is not None:
                early = deadline - self.lead_ns - now
                if early > 0:
                    time.sleep(early * 1e-9)
                if _now() < deadline:
                    before_spin()
                now = _now()
            coarse = deadline - self.spin_ns - now
            if coarse > 0:
                time.sleep(coarse * 1e-9)
            while (now := _now()) < deadline:
                pass
        self.stats.record(now - deadline)
        self.k = k
        return k


def set_timer_slack(ns: int = 1) -> bool:
    """Set this thread's timer slack (Linux ``PR_SET_TIMERSLACK``; default 50 us) so timed
    waits wake closer to their deadline. Returns False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, ctypes.c_ulong(ns), 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


def try_realtime(priority: int = 50) -> str:
    """Try to switch this process to SCHED_FIFO at ``priority``; never raises.

    Returns a one-line message saying what happened. Where the call is not permitted
    (no root / CAP_SYS_NICE, or an RT budget of 0 in a container) the process keeps its
    normal scheduler and the message says so.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO unavailable on this platform; running with the default scheduler"
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= priority <= hi:
            return (
                f"SCHED_FIFO priority {priority} outside [{lo}, {hi}]; "
                "running with the default scheduler"
            )
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        return f"SCHED_FIFO not permitted ({e.strerror}); running with the default scheduler"
    return f"SCHED_FIFO priority {priority} enabled"


def io_priority(loop_priority: int) -> int:
    """SCHED_FIFO priority of a program's subscriber-callback threads: one above its loop's.

    zenoh-python runs a subscriber callback in a Python thread of its own, started under
    the normal scheduler. On a 2-core machine where the master and slave loops run
    SCHED_FIFO, a message then waited in that thread for a loop to finish its tick or
    sleep (``teleop bench net``: the relay's hand-off and both hops). At the loops' own
    priority it would still wait (SCHED_FIFO does not preempt an equal priority). A
    callback runs for microseconds, and :class:`PriorityBudget` bounds how many run at
    this priority. Zenoh's transport threads (``rx-*``, ``tx-*``) are left under the
    normal scheduler on purpose: they reassemble whatever arrives, a 1 MB junk message
    included, before any check of ours, so above the loops they would give a flood CPU
    time ahead of the control (moving them too measured transport p50 ~6 % lower).
    """
    top = os.sched_get_priority_max(os.SCHED_FIFO) if hasattr(os, "SCHED_FIFO") else 99
    return min(loop_priority + 1, top)


def lock_holder_priority(loop_priority: int) -> int:
    """SCHED_FIFO priority of a real-time program's helper threads that take the
    interpreter lock (the log sender, a URDF arm's pose logger): one below its loop's.

    Under the normal scheduler such a thread could be preempted by any other process
    while it held the interpreter lock, and the loop, which needs the lock for every
    tick, waited until the scheduler gave the thread its turn again: a priority
    inversion of several milliseconds on a busy machine (docs/arm-performance.md,
    "The interpreter lock"). One below the loop, the loop still preempts it, but
    nothing of the normal scheduler does, so it gives the lock back within the switch
    interval. Its work is bounded (a batch of log records every 100 ms, a pose sample
    at 50 Hz)."""
    lo = os.sched_get_priority_min(os.SCHED_FIFO) if hasattr(os, "SCHED_FIFO") else 1
    return max(lo, loop_priority - 1)


def promote_thread(native_id: int | None, priority: int) -> bool:
    """Put the thread ``native_id`` (``threading.Thread.native_id``; 0: the calling
    thread) under SCHED_FIFO ``priority``; False where not permitted or there is no such
    thread. Never raises."""
    if native_id is None or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:
        return False
    return True


def promote_calling_thread(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO ``priority``; False where not permitted.
    Never raises."""
    return promote_thread(0, priority)  # 0: the calling thread


class PriorityBudget:
    """SCHED_FIFO one above the loops for a subscriber callback's thread, within a budget.

    :meth:`charge` is called by the callback once per message, in its own thread. A
    token bucket (``rate_hz`` tokens a second, at most ``burst``) pays for each message;
    while tokens last the thread runs at :func:`io_priority` of ``loop_priority``, above
    the loops; a message that finds the bucket empty moves it to ``loop_priority``
    itself (it no longer preempts the loops, and the genuine messages queued behind the
    flood in the same thread still go ahead of everything under the normal scheduler)
    until tokens are back. Genuine traffic (one message a tick) never runs out, and a
    flood gets at most ``rate_hz`` messages a second ahead of the control loops.
    ``over`` counts the messages handled at the loops' priority.

    ``priority`` and ``fallback`` change the two levels (defaults: one above the loops,
    and the loops' own); a ``fallback`` of 0 is the normal scheduler.
    """

    __slots__ = ("burst", "fallback", "high", "over", "priority", "rate_per_ns", "t_ns",
                 "tokens")

    def __init__(self, loop_priority: int, rate_hz: float = 2000.0,
                 burst: float = 20.0, priority: int | None = None,
                 fallback: int | None = None) -> None:
        self.priority = io_priority(loop_priority) if priority is None else priority
        self.fallback = loop_priority if fallback is None else fallback
        self.rate_per_ns = rate_hz * 1e-9
        self.burst = burst
        self.tokens = burst
        self.t_ns = 0
        self.high = False
        self.over = 0

    def charge(self, now_ns: int) -> None:
        """Pay for one message arriving at ``now_ns`` (CLOCK_REALTIME or MONOTONIC ns)."""
        tokens = self.burst
        if self.t_ns:
            tokens = min(tokens, self.tokens + (now_ns - self.t_ns) * self.rate_per_ns)
        self.t_ns = now_ns
        if tokens >= 1.0:
            self.tokens = tokens - 1.0
            if not self.high:
                self.high = promote_calling_thread(self.priority)
        else:
            self.tokens = tokens
            self.over += 1
            if self.high:
                if self.fallback:
                    promote_calling_thread(self.fallback)
                else:
                    demote_calling_thread()
                self.high = False

    def release(self) -> None:
        """Back under the normal scheduler, the bounded work done (the tokens stay)."""
        if self.high:
            demote_calling_thread()
            self.high = False


def demote_calling_thread() -> bool:
    """Put the calling thread back under the normal scheduler (undo
    :func:`promote_calling_thread`); False where not permitted. Never raises."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        return False
    return True


def reset_scheduler() -> None:
    """Return this process to SCHED_OTHER (undo :func:`try_realtime`)."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def dump_stacks_on_request() -> None:
    """On SIGUSR1, print every thread's Python stack to stderr and go on running: how to see
    where a program that does not stop is waiting (``kill -USR1 PID``; the tests use it
    before they kill a program that outlived its stop). Nothing where stderr is not a file
    (a program run inside another whose stderr is captured)."""
    if hasattr(signal, "SIGUSR1"):
        with contextlib.suppress(AttributeError, OSError, ValueError):  # no fileno()
            faulthandler.register(signal.SIGUSR1, all_threads=True)


def freeze_gc(disable: bool = False) -> None:
    """Collect garbage and freeze the surviving objects out of future collections.

    Call once long-lived state (models, buffers, sessions) is built, just before the loop.
    ``disable=True`` also turns automatic collection off for the loop's lifetime.
    """
    gc.collect()
    gc.freeze()
    if disable:
        gc.disable()


def cpu_times(path: str = "/proc/stat") -> tuple[int, ...] | None:
    """The aggregate ``cpu`` line of ``/proc/stat`` as integers (jiffies), or None."""
    try:
        with open(path) as f:
            line = f.readline()
    except OSError:
        return None
    parts = line.split()
    if not parts or parts[0] != "cpu":
        return None
    return tuple(int(x) for x in parts[1:])


def steal_time_fraction(
    before: tuple[int, ...] | None, after: tuple[int, ...] | None = None
) -> float | None:
    """Fraction of all CPU time stolen by the hypervisor between two :func:`cpu_times`.

    ``after`` defaults to now. Returns None where ``/proc/stat`` is unavailable or no
    time elapsed. Guest time (fields 9, 10) is already inside user/nice and is excluded.
    """
    if after is None:
        after = cpu_times()
    if before is None or after is None or len(before) < 8 or len(after) < 8:
        return None
    d = [a - b for a, b in zip(after[:8], before[:8], strict=True)]
    total = sum(d)
    return d[7] / total if total > 0 else None
