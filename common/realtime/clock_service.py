"""One real-time side's clock: what it reads, and its continuous synchronization.

With a ``[clock]`` table or ``--clock-sync`` (:attr:`ClockSetup.active
<common.world.clocks.ClockSetup.active>`), a side program builds a :class:`ClockService`:

* **what it reads**: with an emulated clock (``[clock.<role>]``), every stamp it puts on
  the wire, every arrival time it measures a delay from, its hellos and its t0 are
  ``EmulatedClock.wall_ns`` of the host's CLOCK_REALTIME (the true time, which the relay
  and the logs keep); its 1 kHz loop keeps its deadlines by the clock's rate
  (:meth:`loop_period_ns`). Without one, the host's own clocks;
* **synchronization** on the direct session (not through the relay): each side serves
  ``teleop/clock/sync/<role>`` and queries the peer's every ``interval_ms`` (10 ms while
  its estimate is untrusted, 200 ms until it has a rate), with the
  :mod:`common.net.clock_sync` request/reply (signed with ``--auth-key``; a forged,
  replayed or malformed reply is counted and dropped), into a
  :class:`~common.control.clock_filter.SkewFilter`, on the schedule of
  :class:`~common.control.clock_filter.SyncSchedule` (a regular exchange: the quickest of
  :data:`PROBES` requests). The server's callback and the client's thread from t1 to t4
  run one SCHED_FIFO priority above the loops, within a budget, so that the stamps do
  not wait for a loop's tick. The loop reads the estimate as one tuple
  (:attr:`snapshot`) the exchange thread replaces: no lock on the hot path;
* **steps**: the loop looks at its own ``wall - mono`` every tick
  (:class:`~common.control.clock_filter.StepWatch`); a step resets the filter and is
  announced (epoch, tick, size) in the next exchange at once; a peer's announced step
  resets ours and marks the peer's messages of earlier ticks for dropping.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

from common.control.clock_filter import (
    VERDICTS,
    SkewFilter,
    StepWatch,
    SyncSchedule,
    exchange_terms,
)
from common.net.clock_sync import ReplyChecker, decode_request, encode_reply
from common.realtime.rate_loop import PriorityBudget
from common.world.clocks import EmulatedClock, make_clocks

PEER = {"master": "slave", "slave": "master"}
KEY = "teleop/clock/sync/{role}"
#: requests per regular exchange, the quickest of which reaches the filter (SyncSchedule)
PROBES = 4
#: One in this many ticks the estimate's error (against the emulated truth) is recorded.
RECORD_EVERY = 100
#: the largest clock step announcement accepted: a tick within a day at 1 kHz, a step of
#: at most an hour (a larger one is no emulated clock's: counted and ignored)
MAX_STEP_TICK = 86_400_000
MAX_STEP_NS = 3_600 * 10**9
#: the exchange's threads above the loops for at most this many messages a second (the
#: schedule needs at most 100: the bursts 10 ms apart), this many in a row
SYNC_BUDGET_HZ = 200.0
SYNC_BUDGET_BURST = 20.0



class ClockService:
    """One side's clock and synchronization (module doc)."""

    def __init__(self, role: str, scenario: Any, signer: Any = None,
                 origin_ns: int | None = None, rt_priority: int = 0) -> None:
        setup = scenario.clock
        self.role = role
        self.setup = setup
        self.emulated = setup.emulated
        self.origin_ns = time.time_ns() if origin_ns is None else int(origin_ns)
        #: the true time the recorded series count from (the runner sets the run's t0)
        self.zero_ns = self.origin_ns
        clocks = make_clocks(setup, scenario.seed, self.origin_ns) if self.emulated else None
        for clock in (clocks or {}).values():
            clock.start_at(1 << 62)  # a scenario's step waits for the run (start_at)
        self.own: EmulatedClock | None = clocks[role] if clocks else None
        self.peer: EmulatedClock | None = clocks[PEER[role]] if clocks else None
        self.sync_on = setup.sync_on(forced=True)
        self.interval_s = setup.sync.interval_ms * 1e-3
        self.filter = SkewFilter(window=setup.sync.window, fit_rate=self.sync_on)
        self.schedule = SyncSchedule(int(round(self.interval_s * 1e9)), self.sync_on,
                                     probes=PROBES)
        self.checker = ReplyChecker(signer)
        self.signer = signer
        self.watch = StepWatch()
        self.epoch, self.step_k, self.step_ns = 0, -1, 0  # our own clock's steps
        self.peer_epoch = 0
        #: the peer's announced step not yet applied by the loop: (tick, size ns)
        self.peer_step: tuple[int, int] | None = None
        self.drop_below_k = -1  # the peer's messages of earlier ticks are of its old clock
        self.bad_requests = 0
        self.held = 0
        self.dropped_pre_step = 0
        self.untrusted_ticks = 0  # ticks whose arrivals were held (no trusted estimate)
        self.negative_delay = 0  # arrivals the receive filter refused as from the future
        self.steps_s: list[float] = []
        # the loop's tick k falls at true time zero_ns + k tick_period_true_ns (start_at,
        # loop_period_ns): in the summary, for the review to pair the sides
        self.tick_period_true_ns = 0
        self.snapshot: tuple[float, float, int, bool] = (0.0, 0.0, 0, False)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queryable: Any = None
        self._session: Any = None
        # with the loops under SCHED_FIFO, the exchange's threads run one above them
        # (bounded: a flood of queries or forged replies falls back to the loops' level)
        self._server_budget = PriorityBudget(rt_priority, rate_hz=SYNC_BUDGET_HZ,
                                             burst=SYNC_BUDGET_BURST) if rt_priority else None
        self._client_budget = PriorityBudget(rt_priority, rate_hz=SYNC_BUDGET_HZ,
                                             burst=SYNC_BUDGET_BURST) if rt_priority else None
        self.ex: dict[str, list[float]] = {k: [] for k in (
            "ex_t", "ex_rtt_ns", "ex_err_ns", "ex_verdict")}
        self.err_t: list[float] = []
        self.err_ns: list[int] = []
        self.rec: dict[str, list[float]] = {k: [] for k in (
            "rec_t", "offset_true_ns", "offset_est_ns", "rate_est_ppm", "rate_true_ppm",
            "trusted")}

    # -- what this side reads --------------------------------------------------------------

    def local(self, true_ns: int) -> int:
        """This side's wall clock at the host's true time ``true_ns``."""
        own = self.own
        return true_ns if own is None else own.wall_ns(true_ns)

    def now(self) -> int:
        """This side's wall clock now."""
        return self.local(time.time_ns())

    def true_of_local(self, local_ns: int) -> int:
        own = self.own
        return local_ns if own is None else own.true_of_wall(local_ns)

    def start_at(self, t0_true_ns: int) -> None:
        """The run starts at the true time ``t0_true_ns``: the recorded series count from
        it, and so does a scenario's clock step (``step_at_s``) on both clocks."""
        self.zero_ns = int(t0_true_ns)
        for clock in (self.own, self.peer):
            if clock is not None:
                clock.start_at(t0_true_ns)

    def loop_period_ns(self, period_ns: int) -> int:
        """The true length of one period of this side's loop: its clock's rate (drift;
        the wander is not followed by the loop)."""
        own = self.own
        self.tick_period_true_ns = period_ns if own is None else \
            int(round(period_ns / (1.0 + own.drift)))
        return self.tick_period_true_ns

    def look_for_step(self, true_ns: int, k: int) -> int:
        """Called by the loop every tick: a step of our own wall clock (ns, 0: none)."""
        own = self.own
        if own is None:
            m1 = time.monotonic_ns()
            wall = time.time_ns()
            if time.monotonic_ns() - m1 > 50_000:
                return 0  # preempted between the two readings: no verdict this tick
            jump = self.watch.look(wall, m1)
        else:
            jump = self.watch.look(own.wall_ns(true_ns), own.mono_ns(true_ns))
        if jump:
            with self._lock:
                self.filter.reset()
                self.epoch += 1
                self.step_k, self.step_ns = k, jump
                self._publish()
            self.steps_s.append((true_ns - self.zero_ns) * 1e-9)
            self._wake.set()  # tell the peer at once
        return jump

    # -- the estimate ------------------------------------------------------------------------

    def _publish(self) -> None:
        f = self.filter
        self.snapshot = (f.a, f.b, f.t_ref, f.trusted)

    def rx_offset_ns(self, local_now: int, delay_ns: int) -> int | None:
        """The offset (peer minus us) to convert a message that arrived now after about
        ``delay_ns`` (taken at its send time), or None while the estimate is untrusted."""
        a, b, t_ref, trusted = self.snapshot
        if not trusted:
            return None
        return int(round(a + b * (local_now - t_ref - delay_ns)))

    def record(self, true_ns: int) -> None:
        """The estimate against the emulated truth (every RECORD_EVERY ticks)."""
        own, peer = self.own, self.peer
        a, b, t_ref, trusted = self.snapshot
        if own is None or peer is None or not self.filter.n:
            return
        local = own.wall_ns(true_ns)
        r = self.rec
        r["rec_t"].append((true_ns - self.zero_ns) * 1e-9)
        r["offset_true_ns"].append(float(peer.wall_ns(true_ns) - local))
        r["offset_est_ns"].append(a + b * (local - t_ref))
        r["rate_est_ppm"].append(b * 1e6)
        r["rate_true_ppm"].append(peer.rate_ppm(true_ns) - own.rate_ppm(true_ns))
        r["trusted"].append(float(trusted))

    def true_delay_ns(self, stamp: int, t_recv_true: int) -> int | None:
        """The true one-way delay of a message the peer stamped ``stamp`` (emulated)."""
        return None if self.peer is None else t_recv_true - self.peer.true_of_wall(stamp)

    # -- the exchange ------------------------------------------------------------------------

    def start(self, session: Any) -> None:
        """Serve our key and query the peer's from a thread, on the direct ``session``."""
        self._session = session
        self._queryable = session.declare_queryable(KEY.format(role=self.role),
                                                    self._on_query)
        self._thread = threading.Thread(target=self._client, name="clock-sync", daemon=True)
        self._thread.start()

    def take_peer_step(self) -> tuple[int, int] | None:
        """The peer's announced clock step not yet applied to the receive filter (then
        cleared), under the lock: a step announced meanwhile is not lost."""
        with self._lock:
            step, self.peer_step = self.peer_step, None
        return step

    def _on_query(self, query: Any) -> None:
        budget = self._server_budget
        if budget is not None:  # this callback's thread above the loops, within a budget
            budget.charge(time.monotonic_ns())
        t2 = self.now()
        try:
            payload = query.payload
            req = decode_request(payload.to_bytes(), self.signer) if payload is not None \
                else None
            if req is None:
                self.bad_requests += 1
                return
            if req[3] > self.peer_epoch:  # a newer step only: an old epoch is a replay or late
                self._peer_stepped(req[3], req[4], req[5])
            t3 = self.now()
            query.reply(KEY.format(role=self.role),
                        encode_reply(req, t2, t3, self.epoch, self.step_k, self.step_ns,
                                     self.signer))
        finally:
            # finalized now, not when the garbage collector gets to it: the querier's
            # exchange ends with the reply instead of waiting for its timeout
            with contextlib.suppress(Exception):
                query.drop()

    def _peer_stepped(self, epoch: int, step_k: int, step_ns: int) -> None:
        """The peer announced its clock's step number ``epoch`` (at its tick ``step_k``, by
        ``step_ns``): reset the filter and drop its older ticks. Only a newer epoch counts
        (a late or replayed announcement of an old step would undo it), and an implausible
        announcement (a tick beyond the longest run, a step over an hour) is counted and
        ignored."""
        if not (0 <= step_k <= MAX_STEP_TICK and abs(step_ns) <= MAX_STEP_NS):
            self.bad_requests += 1
            return
        with self._lock:
            if epoch <= self.peer_epoch:
                return
            self.peer_epoch = epoch
            self.filter.reset()
            self.drop_below_k = step_k
            self.peer_step = (step_k, step_ns)
            self._publish()
        self._wake.set()

    def exchange(self, timeout_s: float = 1.0, probes: int = 1) -> str | None:
        """One exchange with the peer's server: ``probes`` requests
        (:attr:`SyncSchedule.probe_gap_ns <common.control.clock_filter.SyncSchedule>`
        apart), the one with the smallest round trip to the filter; its verdict (None: no
        genuine reply)."""
        replies: list[tuple[int, int, int, int]] = []
        gap_s = self.schedule.probe_gap_ns * 1e-9
        epochs = (self.epoch, self.peer_epoch)
        for i in range(max(1, probes)):
            if i:
                time.sleep(gap_s)
            got = self._probe(timeout_s)
            if (self.epoch, self.peer_epoch) != epochs:  # a step: the earlier probes are
                epochs = (self.epoch, self.peer_epoch)  # of the old clock
                replies.clear()
            if got is not None:
                replies.append(got)
        if not replies:
            return None
        best = min(replies, key=lambda stamps: exchange_terms(*stamps)[0])
        with self._lock:
            verdict = self.filter.add(*best)
            self._publish()
        self._log_exchange(*best, verdict)
        return verdict

    def _probe(self, timeout_s: float) -> tuple[int, int, int, int] | None:
        """One request and its genuine reply's four stamps (None: none). The replies are
        read in this thread, which blocks (without the interpreter lock) until the reply
        or the query's end: at once when no server is reachable yet (a peer still
        starting), ``timeout_s`` at most. With ``rt_priority`` the thread runs one above
        the loops from t1 to t4 (as the subscriber callback's does,
        :func:`~common.realtime.rate_loop.io_priority`), so that neither stamp waits for a
        loop's tick, and under the normal scheduler otherwise."""
        budget = self._client_budget
        if budget is not None:
            budget.charge(time.monotonic_ns())
        with self._lock:
            epoch, step_k, step_ns = self.epoch, self.step_k, self.step_ns
            t1 = self.now()
            req = self.checker.request(t1, epoch, step_k, step_ns)
        got: tuple[int, int, int, int, int, int] | None = None
        t4 = 0
        for reply in self._session.get(KEY.format(role=PEER[self.role]), payload=req,
                                       timeout=timeout_s):
            t4 = self.now()
            sample = reply.ok
            if sample is None:
                continue
            got = self.checker.check(sample.payload.to_bytes())
            if got is not None:
                break  # the one genuine reply to this request (any other is a replay)
            if budget is not None:  # a flood of forged replies: within the budget only
                budget.charge(time.monotonic_ns())
        if budget is not None:
            budget.release()
        if got is None:
            return None
        t1, t2, t3, peer_epoch, peer_k, peer_ns = got
        if peer_epoch > self.peer_epoch:
            self._peer_stepped(peer_epoch, peer_k, peer_ns)
        return t1, t2, t3, t4

    def _log_exchange(self, t1: int, t2: int, t3: int, t4: int, verdict: str) -> None:
        """Every exchange's round trip and verdict; with emulated clocks also its offset
        against the truth at its midpoint (the review's view of the stamps' quality)."""
        ex = self.ex
        rtt, theta, tm = exchange_terms(t1, t2, t3, t4)
        own, peer = self.own, self.peer
        true_tm = self.true_of_local(tm)
        ex["ex_t"].append((true_tm - self.zero_ns) * 1e-9)
        ex["ex_rtt_ns"].append(float(rtt))
        if own is not None and peer is not None:
            ex["ex_err_ns"].append(theta - (peer.wall_ns(true_tm) - own.wall_ns(true_tm)))
        ex["ex_verdict"].append(float(VERDICTS.index(verdict)))

    def _client(self) -> None:
        done = 0  # exchanges with a genuine reply
        schedule = self.schedule
        while not self._stop.is_set():
            verdict = self.exchange(probes=schedule.probes_for(self.filter, done))
            wait_ns = schedule.due_in_ns(self.filter, done, verdict)
            done += verdict is not None
            self._wake.wait(3600.0 if wait_ns is None else wait_ns * 1e-9)
            self._wake.clear()

    def wait_ready(self, timeout_s: float, stop: Any = None) -> bool:
        """Wait for the start-up exchanges (True once the estimate is trusted)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not (stop is not None and stop.requested):
            if self.snapshot[3]:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._queryable is not None:
            with contextlib.suppress(Exception):  # the session may be gone already
                self._queryable.undeclare()
            self._queryable = None

    def summary(self) -> dict[str, Any]:
        """The end-of-run ``/<role>/clock`` message (schema ``CLOCK_SCHEMA``)."""
        return {"t": 0.0, "mode": "realtime-emulated" if self.emulated else "realtime",
                "sync": self.sync_on, "clock": self.setup.summary()[self.role],
                "rx": "s2m" if self.role == "master" else "m2s",
                "filter": {**self.filter.summary(), **{f"reply_{k}": v for k, v in
                                                       self.checker.counts.items()},
                           "bad_requests": self.bad_requests},
                "steps_s": self.steps_s, "held": self.held,
                "dropped_pre_step": self.dropped_pre_step,
                "negative_delay": self.negative_delay, "untrusted_ticks": self.untrusted_ticks,
                "err_t": self.err_t, "err_ns": self.err_ns,
                "tick0_true_ns": self.zero_ns,
                "tick_period_true_ns": self.tick_period_true_ns,
                **self.rec, **self.ex}
