"""Emulated clocks in the lock-step engine: tick times, stamps, synchronization, delays.

With a ``[clock]`` table (:mod:`common.world.clocks`) each role reads its own
:class:`~common.world.clocks.EmulatedClock`, and :class:`ClockedPair` does, on the
engine's true time (integer ns):

* **tick times**: each role's 1 kHz loop keeps time by its monotonic clock (drift and
  wander; a step of the wall clock does not move it), as the real-time runner's loop
  does: its tick k is due at the true time ``T_r(k) = true_of_mono(mono(0) + k dt)``
  (:meth:`ClockedPair.tick_ns`). The engine (``common.lockstep``) runs the two roles'
  ticks in the order of these times, so the two tick counters drift apart as the
  clocks do (48 ticks after 10 minutes at 80 ppm against the true time);
* **stamps**: every message a role sends carries its wall clock at the tick's true time
  (:meth:`ClockedPair.stamp`);
* **synchronization** over the direct master-slave path (``[clock.sync]`` path keys, not
  the relay's link): each role is the client of the other's server, every
  ``interval_ms`` of its own clock (every 10 ms while its estimate is untrusted), and
  feeds its :class:`~common.control.clock_filter.SkewFilter` with the four time stamps
  (the server's stamps are its wall clock at the true times the request and reply pass
  it, outside its loop, as a real server's callback). An exchange starts at the
  client's first tick at or after it is due, its reply is taken at the client's first
  tick at or after it arrives. With ``[clock.sync] enabled = false`` only the start-up
  burst runs (an offset once, as ``--clock-sync`` did before this filter existed);
* **a step of a role's own clock**, seen by its :class:`~common.control.clock_filter.StepWatch`
  at its next tick: its filter resets, and its next exchange (at once) tells the peer
  the tick of the step; the peer resets too and drops the messages sent before it (their
  stamps are of the old clock). Until re-synchronized, a role's arrivals are *held*
  (not used, counted): the link watchdog sees silence and puts the side in safe mode
  (:mod:`common.control.safety`), and it resumes when measured delays are trusted again;
* **delay measurement** (:meth:`ClockedPair.measure`): ``t_recv - t_send + offset
  estimate``, on the receiver's clock at its tick, against the true delay the engine
  knows (the receiver's tick's true time minus the sender's).

Everything is recorded for the review's ``clock.<role>`` and ``delay_meas_err`` metrics
(:meth:`summary`).
"""

from __future__ import annotations

import random
from typing import Any

from common.control.clock_filter import SkewFilter, StepWatch, SyncSchedule
from common.world.clocks import ROLES, ClockSetup, make_clocks

PEER = {"master": "slave", "slave": "master"}
#: One in this many ticks, the estimate's error against the truth is recorded.
RECORD_EVERY = 100


class ClockedPair:
    """Both roles' clocks, their exchanges and delay measurements (module doc)."""

    def __init__(self, setup: ClockSetup, seed: int, dt_ns: int, sync_on: bool) -> None:
        self.setup = setup
        self.dt_ns = int(dt_ns)
        self.clocks = make_clocks(setup, seed)
        self.sync_on = sync_on
        s = setup.sync
        self.interval_ns = int(round(s.interval_ms * 1e6))
        self.path_ns = int(round(s.path_delay_ms * 1e6))
        self.asym_ns = int(round(s.path_asymmetry_ms * 1e6))
        self.jitter_ns = s.path_jitter_ms * 1e6
        self._rng = random.Random(seed * 7919 + 17)
        # the same policy as the real-time service's; one probe: the modelled path has no
        # waits for a CPU to filter out
        self.schedule = SyncSchedule(self.interval_ns, sync_on, probes=1)
        # each role's estimate of the peer's clock minus its own (sync off: an offset only)
        self.filters = {r: SkewFilter(window=s.window, fit_rate=sync_on) for r in ROLES}
        self.watch = {r: StepWatch() for r in ROLES}
        self._next = dict.fromkeys(ROLES, 0)  # true time of each role's next exchange
        self._exchanges = dict.fromkeys(ROLES, 0)  # exchanges run so far (start-up ones too)
        self._inflight: dict[str, list[tuple[int, tuple[int, int, int, int]]]] = \
            {r: [] for r in ROLES}
        self.drop_below_k = dict.fromkeys(ROLES, -1)  # the peer's tick of its clock step
        self.held = dict.fromkeys(ROLES, 0)
        self.dropped_pre_step = dict.fromkeys(ROLES, 0)
        self.negative = dict.fromkeys(ROLES, 0)
        self.untrusted_ticks = dict.fromkeys(ROLES, 0)
        self.steps: dict[str, list[float]] = {r: [] for r in ROLES}
        # per receiving role: each used message's true receive time (s) and error (ns)
        self.err_t: dict[str, list[float]] = {r: [] for r in ROLES}
        self.err_ns: dict[str, list[int]] = {r: [] for r in ROLES}
        # per role, every RECORD_EVERY ticks: time, true and estimated offset, rate
        self.rec: dict[str, dict[str, list[float]]] = {
            r: {"rec_t": [], "offset_true_ns": [], "offset_est_ns": [], "rate_est_ppm": [],
                "rate_true_ppm": [], "trusted": []} for r in ROLES}
        # per role: its last two tick times (the next one's first guess) and, from its
        # tick, the true time and its wall clock then (stamps and arrivals of that tick)
        self._last_ticks = {r: [0, 0] for r in ROLES}
        self._wall_at = {r: [-1, 0] for r in ROLES}

    # -- per tick of a role ----------------------------------------------------------------

    def tick_ns(self, role: str, k: int) -> int:
        """The true time (ns) at which ``role``'s loop runs its tick k: its monotonic clock
        reads ``k dt`` then (both loops start at true time 0, where every monotonic
        clock reads 0). Called for k = 0, 1, 2, ... in turn: the first guess is the last
        tick time plus the last interval, and the fixed point of
        ``t = k dt - (mono(t) - t)`` is usually there at once (each pass gains three
        digits: the rate error is < 1e-3)."""
        last = self._last_ticks[role]
        if k == 0:
            return 0
        mono = self.clocks[role].mono_ns
        target = k * self.dt_ns
        t = 2 * last[1] - last[0] if k > 1 else target
        t_next = target - (mono(t) - t)
        for _ in range(4):
            if t_next == t:
                break
            t = t_next
            t_next = target - (mono(t) - t)
        last[0], last[1] = last[1], t
        return t

    def stamp(self, role: str, t_ns: int) -> int:
        """The send stamp of ``role``'s message of the tick at true time ``t_ns`` (its
        wall clock)."""
        at = self._wall_at[role]
        return at[1] if at[0] == t_ns else self.clocks[role].wall_ns(t_ns)

    def tick(self, role: str, k: int, t: int) -> None:
        """``role``'s tick k at true time ``t``: its step detection, the replies arrived
        and the exchange due by then, and one in RECORD_EVERY ticks the records."""
        clock, filt = self.clocks[role], self.filters[role]
        wall = clock.wall_ns(t)
        at = self._wall_at[role]
        at[0], at[1] = t, wall
        # the loop's clock reads k dt at its tick k (tick_ns)
        jump = self.watch[role].look(wall, k * self.dt_ns)
        if jump:
            self.steps[role].append(t * 1e-9)
            filt.reset()
            # the next exchange tells the peer: it resets and drops our older messages
            peer = PEER[role]
            self.filters[peer].reset()
            self.drop_below_k[peer] = k
            self._next[role] = self._next[peer] = t
        inflight = self._inflight[role]
        while inflight and inflight[0][0] <= t:
            if filt.add(*inflight.pop(0)[1]) != "ok":  # confirm (or not) at once
                self._next[role] = min(self._next[role], t + self.schedule.burst_ns)
        if t >= self._next[role]:
            self._exchange(role, t)
        if not filt.trusted:
            self.untrusted_ticks[role] += 1
        if k % RECORD_EVERY == 0:
            self._record(role, t)

    def _exchange(self, role: str, t: int) -> None:
        """One exchange of ``role`` (client) with its peer's server, starting at true t."""
        cc, cs = self.clocks[role], self.clocks[PEER[role]]
        jitter = self.jitter_ns
        rng = self._rng
        d_fwd = self.path_ns + self.asym_ns // 2 + int(rng.expovariate(1.0 / jitter)
                                                     if jitter else 0)
        d_back = self.path_ns - self.asym_ns // 2 + int(rng.expovariate(1.0 / jitter)
                                                      if jitter else 0)
        t2_true = t + d_fwd
        t3_true = t2_true + 5_000  # the server's turnaround
        t4_true = t3_true + d_back
        stamps = (cc.wall_ns(t), cs.wall_ns(t2_true), cs.wall_ns(t3_true), cc.wall_ns(t4_true))
        self._inflight[role].append((t4_true, stamps))
        done = self._exchanges[role]
        self._exchanges[role] = done + 1
        # every interval of the client's own clock (its rate error is < 1e-3); sync off:
        # the start-up estimate only
        wait = self.schedule.due_in_ns(self.filters[role], done)
        self._next[role] = 1 << 62 if wait is None else t + wait

    def _record(self, role: str, t: int) -> None:
        """``role``'s estimate of the peer's clock against the truth at true time t."""
        filt, rec = self.filters[role], self.rec[role]
        if not filt.n:
            return  # no estimate yet
        cc, cs = self.clocks[role], self.clocks[PEER[role]]
        local = cc.wall_ns(t)
        rec["rec_t"].append(t * 1e-9)
        rec["offset_true_ns"].append(float(cs.wall_ns(t) - local))
        rec["offset_est_ns"].append(filt.offset_at(local))
        rec["rate_est_ppm"].append(filt.rate_ppm)
        rec["rate_true_ppm"].append(cs.rate_ppm(t) - cc.rate_ppm(t))
        rec["trusted"].append(float(filt.trusted))

    # -- the receivers ---------------------------------------------------------------------

    def measure(self, role: str, t_recv: int, stamp: int, t_send: int,
                k_sent: int) -> int | None:
        """The delay ``role`` measures at its tick at true time ``t_recv`` for a message
        stamped ``stamp`` at the peer's tick ``k_sent`` (true time ``t_send``), in ns, or
        None: held (estimate untrusted, or sent before the peer's clock step) or
        negative; recorded against the true delay ``t_recv - t_send``."""
        if k_sent < self.drop_below_k[role]:
            self.dropped_pre_step[role] += 1
            return None
        filt = self.filters[role]
        if not filt.trusted:
            self.held[role] += 1
            return None
        at = self._wall_at[role]
        local = at[1] if at[0] == t_recv else self.clocks[role].wall_ns(t_recv)
        measured = int(round(filt.delay_ns(local, stamp)))
        if measured < -self.dt_ns:
            self.negative[role] += 1
            return None
        self.err_t[role].append(t_recv * 1e-9)
        self.err_ns[role].append(measured - (t_recv - t_send))
        return measured

    def summary(self, role: str) -> dict[str, Any]:
        """The end-of-run ``/<role>/clock`` message of the receiving ``role``."""
        rx = "s2m" if role == "master" else "m2s"
        filt = self.filters[role]
        return {"t": 0.0, "mode": "lockstep-emulated", "sync": self.sync_on,
                "clock": self.setup.summary()[role], "rx": rx,
                "filter": filt.summary(), "steps_s": self.steps[role],
                "held": self.held[role], "dropped_pre_step": self.dropped_pre_step[role],
                "negative_delay": self.negative[role],
                "untrusted_ticks": self.untrusted_ticks[role],
                "err_t": self.err_t[role], "err_ns": self.err_ns[role],
                **self.rec[role]}
