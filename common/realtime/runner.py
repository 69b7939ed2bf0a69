"""The shared real-time runner: one side's 1 kHz loop, its receive path and its logs.

:class:`RealtimeRunner` drives a :class:`~common.world.side.Side` (the master with its
operator, or the slave in its environment) and a :class:`~common.control.node.TeleopNode`
on an absolute-deadline :class:`~common.realtime.rate_loop.RateLoop`, over the
:class:`~common.net.peer_link.PeerLink` that :class:`~common.realtime.program.SideProgram`
opened. Each tick k (t = k dt since the common start t0) is a sequence of named steps,
what :mod:`common.lockstep` does for both sides at once:

1. :meth:`sense`: the arm's q, qd and the external torque (tau_op or tau_env);
2. :meth:`send`: ``node.begin_tick`` -> a :class:`~common.net.wire.StateMsg` (``seq = k``,
   ``t_ns`` = CLOCK_REALTIME at the sample) published on ``teleop/<dir>/tx``;
3. :meth:`receive`: every arrival drained from the link and judged by the
   :class:`~common.net.rx_filter.RxFilter` (malformed, stale, duplicate, ... rejected and
   counted), each logged on ``/<role>/rx``; the newest accepted message is the peer sample.
   What needs only the bytes (HMAC, size, decoding, plausibility:
   :meth:`~common.net.rx_filter.RxFilter.judge_bytes`) runs in the subscriber callback's
   thread as the sample arrives while the loop sleeps (up to :data:`JUDGE_QUIET_NS`
   before its wake-up; a later arrival is judged in the tick); the tick counts and
   orders (~20 us less in the tick);
4. :meth:`watch`: the link watchdog and safe mode (:mod:`common.control.safety`, the same
   :class:`~common.control.peer_input.PeerInput` the lock-step engine uses): no fresh
   accepted message for ``[safety] silence_ms`` -> safe mode within a tick, logged on
   ``/<role>/safety``; with ``[safety] enabled = false`` only a warning once per outage;
5. :meth:`control`: ``node.finish_tick`` (``hold_tick`` and the side's safe torque in
   safe mode, see :func:`common.world.side.supervised_control`) with the peer sample
   (from the playout buffer, when ``[playout]`` is on) and its age in ticks on the
   common timeline, ``n = k - k_sample`` (both sides count ticks from the same t0 on
   synchronized clocks, so this is the measured delay quantized to ticks and immune to a
   late or catching-up loop; the wall-clock one-way delay of every message is logged);
6. :meth:`actuate`: the side commands the torque, saturated by the scenario's
   ``[limits]`` (:mod:`common.control.limits`), to its arm, and the arm's world advances
   over the period (:meth:`finish_tick`); a tick on which a limit acted is logged on
   ``/<role>/limits``;
7. :meth:`log_tick`: the tick record, Foxglove poses, contact, ``/<role>/loop``; the
   newest values to the live view (``--live``: :meth:`~common.logs.live.LiveView.offer`
   only stores them, a thread publishes at 30 Hz);
8. :meth:`report`: once a second ``/<role>/status`` in the log and one ``STATUS {json}``
   line on stdout (time, measured delay, position sync error against this side's own
   history, loop lateness), which ``teleop up`` reads.

The arm's physics step and steps 7-8 (:meth:`finish_tick`) run in the loop's wait for
the next deadline, before its spin (:data:`FINISH_LEAD_NS`), not right after step 6: the
same values in the same order, the arm stepped before the next tick senses it, but off
the time just after the hand-off to Zenoh, when on two cores both loops' ticks hold both
CPUs and the relay's transport thread waits for one (docs/benchmarks.md, *Where the
transport time goes*).

Subscriber callbacks store, and judge what needs only the bytes (step 3); everything
else happens in the loop. If the loop falls more than a period behind, the missed ticks
are run back to back, so the node's tick index always equals the wall-clock ticks since
t0 (the catch-up ticks are counted and marked ``missed`` in ``/<role>/loop``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

from common.control.node import PeerSample, TickRecord
from common.control.peer_input import PeerInput
from common.control.safety import NORMAL
from common.control.schemes import Scheme
from common.logs.arm_log import make_pose_logger
from common.logs.contact_log import ContactLog
from common.logs.topics import (
    EVENT_SCHEMAS,
    LIMITS_SCHEMA,
    LOOP_SCHEMA,
    OPERATOR_SCHEMAS,
    RX_SCHEMA,
    STATUS_SCHEMA,
    NodeLogger,
    SchemeLogger,
    loop_topic,
    status_topic,
)
from common.net.peer_link import KIND, PEER
from common.net.rx_filter import Decoded, RxFilter
from common.net.wire import StateMsg, encode
from common.realtime import say
from common.realtime.program import SideProgram
from common.realtime.rate_loop import (
    PriorityBudget,
    RateLoop,
    freeze_gc,
    lock_holder_priority,
    promote_thread,
    set_timer_slack,
    try_realtime,
)
from common.realtime.sketch import DurationSketch
from common.world.side import Side, supervised_control

#: How long before the spin the loop wakes for the rest of the last tick
#: (:meth:`RealtimeRunner.finish_tick`, ~40 us, ~100 us at p99), so that it ends before
#: the spin and the tick starts on time. Run right before the spin instead, it made the
#: ticks late: loop p99 187-317 us in four runs of ``bench net``, 25-128 us in three
#: runs with this lead.
FINISH_LEAD_NS = 150_000
#: How long before the loop's wake-up the subscriber callback stops judging arrivals
#: (decoding takes it ~20-50 us on the development machine; what arrives later is judged
#: in the tick, as before). Judging at any time, holding the interpreter lock when the
#: loop wakes, doubled the loops' missed ticks in ``bench net`` (0.41 against 0.16 %,
#: median of four interleaved runs each).
JUDGE_QUIET_NS = 100_000


class CpuSplit:
    """Where a side's CPU time goes, per tick: the loop thread's own CPU clock
    (``CLOCK_THREAD_CPUTIME_ID``, four reads a tick, ~0.5 us each) split into the tick
    (sense, send, receive, control, actuate), the physics step and the logs of
    :meth:`RealtimeRunner.finish_tick`, and the rest of the wait (the timed sleeps' system
    calls and the spin before the deadline); the process's CPU clock over the same span
    less the loop thread's is every other thread (Zenoh's, the subscriber callback's
    judging, the log sender, the URDF pose logger). ``teleop bench net`` prints it."""

    __slots__ = ("finish_in_tick_ns", "logs_ns", "physics_ns", "proc0_ns", "proc_ns",
                 "thread0_ns", "thread_ns", "tick_ns", "wait_ns")

    def __init__(self) -> None:
        self.tick_ns = self.wait_ns = self.finish_in_tick_ns = 0
        self.physics_ns = self.logs_ns = 0
        self.proc0_ns = self.thread0_ns = self.proc_ns = self.thread_ns = 0

    def start(self) -> None:
        """The span begins (the loop's first wait)."""
        self.proc0_ns, self.thread0_ns = time.process_time_ns(), time.thread_time_ns()

    def stop(self) -> None:
        """The span ends (the loop is over)."""
        self.proc_ns = time.process_time_ns() - self.proc0_ns
        self.thread_ns = time.thread_time_ns() - self.thread0_ns

    def per_tick_us(self, ticks: int) -> dict[str, float]:
        """Microseconds of CPU per tick: ``steps`` (the tick's own work), ``physics`` and
        ``logs`` (:meth:`RealtimeRunner.finish_tick`, wherever it ran), ``spin_sleep``
        (the wait less the finish work run in it), ``loop_thread``, ``other_threads``
        and ``process``."""
        n = max(1, ticks) * 1e3
        finish_in_wait = self.physics_ns + self.logs_ns - self.finish_in_tick_ns
        return {"steps": (self.tick_ns - self.finish_in_tick_ns) / n,
                "physics": self.physics_ns / n, "logs": self.logs_ns / n,
                "spin_sleep": max(0, self.wait_ns - finish_in_wait) / n,
                "loop_thread": self.thread_ns / n,
                "other_threads": max(0, self.proc_ns - self.thread_ns) / n,
                "process": self.proc_ns / n}


class RealtimeRunner:
    """One side's loop from t0 to the end of the run (see the module doc for its steps)."""

    def __init__(self, program: SideProgram, side: Side, node: Scheme) -> None:
        assert program.link is not None and program.log is not None, "program.connect() first"
        self.program = program
        self.side = side
        self.node = node
        self.role = role = program.role
        self.link = program.link
        self.log = log = program.log
        self.counters = program.counters
        self.dt = dt = program.dt
        self.n_ticks = program.n_ticks
        self.quiet = program.opts.quiet
        self.logger = NodeLogger(log, role)
        # Foxglove 3D panel, 50 Hz: the planar arm's closed form, or a URDF arm's link poses
        # (Pinocchio) computed in the logger's own thread, off the loop
        self.poses = make_pose_logger(log, role, program.scenario.raw.get("arm"),
                                      threaded=True)
        self.contact = ContactLog(log) if side.contact_info() else None
        self.ch_timing = log.channel(loop_topic(role), LOOP_SCHEMA["title"], LOOP_SCHEMA)
        self.ch_status = log.channel(status_topic(role), STATUS_SCHEMA["title"], STATUS_SCHEMA)
        self.live = program.live  # None unless --live
        self.ch_rx = log.channel(f"/{role}/rx", RX_SCHEMA["title"], RX_SCHEMA)
        self.ch_limits = log.channel(f"/{role}/limits", LIMITS_SCHEMA["title"], LIMITS_SCHEMA)
        # the scheme's wire: version 1 (paper) or 2 with its kind and declared payload
        scheme = type(node)
        self.wire_v2 = scheme.wire_version == 2
        self.scheme_name = scheme.kind if self.wire_v2 else "paper"
        self.rx_fields = scheme.sends[PEER[role]] if self.wire_v2 else ()
        self.n_joints = program.scenario.control.n_joints
        diag = scheme.diagnostic_names(role, self.n_joints)
        self.scheme_log = SchemeLogger(log, role, diag) if diag else None
        self.max_n = node.cfg.max_delay_steps
        # own joint angles by tick, for the live sync error against the peer's samples
        self.hist = self.max_n + 1
        self.q_hist: list[list[float]] = [list(program.scenario.q0[role])] * self.hist
        self.peer_timeout_ns = int((1.0 + program.nominal_rx_delay_s) * 1e9)
        self.peer_lost = False
        self.sample: PeerSample | None = None
        self.sample_msg: StateMsg | None = None
        self.msg = StateMsg(kind=KIND[role], seq=0, k=0, t_ns=0)
        # when this tick's sample was handed to the transport (encode and put), CLOCK_REALTIME
        self.handoff_ns = 0
        # the tick whose actuation and logs are still to run (finish_tick)
        self.unfinished: tuple[Any, ...] | None = None
        self.status_every = int(round(1.0 / dt))
        self.win_late_max = 0.0
        self.win_sync = float("nan")
        self.setup_end_after_t0_us = 0.0
        self.last_delay = float("nan")
        self.filter: RxFilter | None = None
        self.ticks: DurationSketch | None = None
        sc = program.scenario
        self.input = PeerInput(sc.playout_buffer(role), sc.watchdog(role), dt, self.max_n)
        self.safety_on = sc.safety.enabled
        # the clock's topic only with emulated clocks or clock sync (program.clocks)
        self.clocks = program.clocks
        self.ch_events = {name: log.channel(f"/{role}/{name}", schema["title"], schema)
                          for name, schema in EVENT_SCHEMAS.items()
                          if name != "clock" or self.clocks is not None}
        # the delay a message arriving now took, for the offset at its send time
        self.clock_delay_ns = int(program.nominal_rx_delay_s * 1e9)
        # a person's live operator (common.world.live_operator): its inputs on /operator/*
        self.operator = getattr(side, "operator", None)
        self.op_events: list[Any] | None = getattr(self.operator, "events", None)
        self.ch_operator = ({topic: log.channel(topic, str(schema["title"]), schema)
                             for topic, schema in OPERATOR_SCHEMAS.items()}
                            if self.op_events is not None else {})
        self.op_feedback = program.operator_feedback  # the operator page's view, or None
        self.cpu = CpuSplit()

    # -- the loop --------------------------------------------------------------------------

    def run(self, t0_ns: int) -> dict[str, Any]:
        """Run from t0 (CLOCK_REALTIME ns, this host's clock) to the end; the run's summary."""
        program, role, dt = self.program, self.role, self.dt
        if self.clocks is not None:  # the estimate now, at t0 (it drifted since the start-up)
            now_offset = self.clocks.rx_offset_ns(program.now_ns(), 0)
            if now_offset is not None:
                program.offset_ns = now_offset
        offset = program.offset_ns
        # a message older than the predictors' history is rejected as absurd_delay, one
        # stamped before the run began (t0, on the sender's clock) as stale, one whose tick
        # or sequence number disagrees with the common timeline as future, tick_time or
        # seq_window, one beyond the scenario's [limits] as implausible
        sc = program.scenario
        self.filter = RxFilter(expected_kind=KIND[PEER[role]], max_delay_s=self.max_n * dt,
                               negative_tolerance_ns=2_000_000, offset_ns=offset,
                               min_send_ns=t0_ns - 1_000_000 + offset, t0_ns=t0_ns,
                               dt_ns=int(round(dt * 1e9)),
                               # a stalled sender's catch-up samples are genuine: judged
                               # against the history, as delays are
                               late_ns=int(self.max_n * dt * 1e9), seq_window=self.max_n,
                               bounds=sc.limits.wire_bounds(sc.control.lam),
                               max_peer_delay_steps=self.max_n,
                               scheme=self.scheme_name, scheme_fields=self.rx_fields,
                               n_joints=self.n_joints)
        if self.op_events is not None:  # input arrival times (the host's true clock) from t0
            t0_true = t0_ns if self.clocks is None else self.clocks.true_of_local(t0_ns)
            self.operator.start(t0_true)  # type: ignore[union-attr]
        # arrivals decoded and judged in the subscriber callback, while the loop sleeps
        program.link.judge_arrivals(self.filter.judge_bytes)
        self.t0_ns = t0_ns
        self.period_ns = int(round(dt * 1e9))
        set_timer_slack(1)  # timed sleeps wake within ~40 us instead of ~90 us
        # the Zenoh callback must not wait 5 ms for the interpreter lock while the loop
        # spins or catches up: that would inflate every measured arrival time
        program.old_switch_interval = sys.getswitchinterval()  # restored by program.close
        sys.setswitchinterval(1e-4)
        if program.opts.rt_priority:
            say(role, try_realtime(program.opts.rt_priority))
            # the subscriber callback's thread above the loop, within a budget
            program.link.queue.charge = PriorityBudget(program.opts.rt_priority).charge
            # the threads that take the interpreter lock just below it (no priority
            # inversion through the lock)
            helper = lock_holder_priority(program.opts.rt_priority)
            for tid in (self.log.sender_thread_id, self.poses.thread_id):
                promote_thread(tid, helper)
        freeze_gc()
        spin_ns = int(program.opts.spin_us * 1e3)
        clocks = self.clocks
        # the loop keeps its deadlines by this side's clock (an emulated one's rate)
        loop_period = self.period_ns if clocks is None else clocks.loop_period_ns(self.period_ns)
        t0_true = t0_ns if clocks is None else clocks.true_of_local(t0_ns)
        if clocks is not None:
            clocks.start_at(t0_true)
        loop = RateLoop(period_ns=loop_period, spin_ns=spin_ns,
                        lead_ns=spin_ns + FINISH_LEAD_NS,
                        capacity=1)  # its own stats are not used
        # every tick's lateness, catch-up ticks included: what /<role>/loop logs and the
        # review reports (the RateLoop's own stats see only the ticks it returns), in a
        # fixed-size sketch: memory does not grow with the run's length
        self.ticks = DurationSketch()
        # the set-up's end against t0 (< 0: done in time for tick 0; see SETUP_LEAD_NS)
        self.setup_end_after_t0_us = (program.now_ns() - t0_ns) / 1e3
        loop.start(time.monotonic_ns() + (t0_ns - program.now_ns()))
        say(role, f"running {program.duration:g} s at {1 / dt:.0f} Hz")
        stop = program.stop
        k = 0
        n_ticks = self.n_ticks
        # the callback judges an arrival only while the loop sleeps: from the end of a
        # tick to JUDGE_QUIET_NS before the wake-up for finish_tick (a longer callback
        # then would hold the interpreter lock the loop needs)
        queue = program.link.queue
        quiet_ns = loop.lead_ns + JUDGE_QUIET_NS
        finish = self.finish_tick
        # the loop thread's CPU time, split (CpuSplit): the ticks, and the wait with the
        # finish work inside it; the process's CPU time over the same span
        cpu = self.cpu
        thread_ns = time.thread_time_ns
        cpu.start()
        t_cpu = thread_ns()
        while k < n_ticks and not stop.requested:
            # the last tick's physics step and logs run in the wait, before the spin
            k_wall = min(loop.wait(finish), n_ticks - 1)
            t_woke = thread_ns()
            cpu.wait_ns += t_woke - t_cpu
            queue.prepare_until_ns = 0
            while k <= k_wall:
                if self.unfinished is not None:  # the wait had no time for it (late)
                    finished = cpu.physics_ns + cpu.logs_ns
                    finish()  # times itself: its share counted as the tick's
                    cpu.finish_in_tick_ns += cpu.physics_ns + cpu.logs_ns - finished
                self.step(k, catchup=k < k_wall, lateness_ns=time.monotonic_ns()
                          - loop.deadline_ns(k))
                k += 1
            t_cpu = thread_ns()
            cpu.tick_ns += t_cpu - t_woke
            queue.prepare_until_ns = t0_true + k * loop_period - quiet_ns
        finish()
        return self.summary(k)

    def step(self, k: int, catchup: bool, lateness_ns: int) -> TickRecord:
        """One tick up to the torque commanded to the arm: the named steps in order. The
        rest, :meth:`finish_tick`, runs before the next tick."""
        t_ns = time.time_ns()
        self.ticks.record(lateness_ns)  # type: ignore[union-attr]
        t = k * self.dt
        if self.clocks is not None:
            self.clock_tick(k, t_ns)
        q, qd, tau_ext = self.sense(k, t)
        self.send(k, t_ns, tau_ext, q, qd)
        if self.clocks is not None:
            self.receive_clocked(k, t)
        else:
            self.receive(k, t)
        self.watch(t, t_ns, k, q)
        rec = self.control(k, q, qd, tau_ext)
        self.actuate(rec, tau_ext, t, t_ns)
        self.unfinished = (rec, k, t, t_ns, q, lateness_ns / 1e3, catchup)
        return rec

    def finish_tick(self) -> None:
        """The rest of the last tick, if not done yet: the arm's world advances over the
        period under the commanded torque (``side.advance``, PyBullet's step) and
        :meth:`log_tick`. The loop runs it in its wait for the next deadline, before the
        spin, instead of right after the tick's hand-off to Zenoh: on two cores both
        loops' ticks then hold both CPUs, and the relay's transport thread, woken by the
        hand-off, waits for one of them to finish (docs/benchmarks.md, *Where the
        transport time goes*). The torque is commanded in the tick; the arm's state sensed
        at the next tick, every value and every log message are the same; a late or
        catch-up tick runs it first."""
        unfinished = self.unfinished
        if unfinished is None:
            return
        t_cpu = time.thread_time_ns()
        self.unfinished = None
        rec, k, t, t_ns, q, lateness_us, catchup = unfinished
        self.side.advance()
        t_logs = time.thread_time_ns()
        self.log_tick(rec, k, t, t_ns, q, lateness_us, catchup)
        if (k + 1) % self.status_every == 0:
            self.report(k, t, t_ns)
        cpu = self.cpu
        cpu.physics_ns += t_logs - t_cpu
        cpu.logs_ns += time.thread_time_ns() - t_logs

    # -- the steps -------------------------------------------------------------------------

    def sense(self, k: int, t: float) -> tuple[list[float], list[float], list[float]]:
        """The arm's state and the external torque at tick k."""
        q, qd = self.side.sense()
        self.q_hist[k % self.hist] = q
        return q, qd, self.side.external_torque(t, q, qd)

    def send(self, k: int, t_ns: int, tau_ext: list[float], q: list[float],
             qd: list[float]) -> None:
        """Begin the node's tick and publish its sample."""
        out = self.node.begin_tick(tau_ext)
        msg = self.msg
        msg.seq = msg.k = k
        msg.t_ns = t_ns if self.clocks is None else self.clocks.local(t_ns)  # our clock
        msg.r, msg.q_d, msg.qd_d, msg.tau = out.r, out.q_d, out.qd_d, out.tau
        msg.q, msg.qd = q, qd
        if self.wire_v2:  # a scheme's message: its kind and payload (wire version 2)
            msg.v, msg.scheme, msg.x = 2, self.scheme_name, out.x
        msg.peer_delay_steps = out.peer_delay_steps
        msg.peer_seq = self.sample_msg.seq if self.sample_msg is not None else -1
        msg.playout = self.input.announcement()
        self.handoff_ns = time.time_ns()  # where a bare publisher stamps (the transport floor)
        self.link.put(encode(msg))

    def receive(self, k: int, t: float) -> PeerSample | None:
        """Judge every arrival since the last tick; keep the newest accepted as the sample."""
        filt, write, ch_rx = self.filter, self.log.write, self.ch_rx
        assert filt is not None
        for item, t_recv in self.link.drain():
            m = filt.offer_judged(item, t_recv)
            if m is not None:
                delay = filt.last_delay_ns * 1e-9
                write(ch_rx, t_recv, {"t": t, "seq": m.seq, "k": m.k, "t_send_ns": m.t_ns,
                                      "t_recv_ns": t_recv, "delay_s": delay,
                                      "accepted": True, "reason": ""})
                self._accept(m, k, delay, t_recv)
                continue
            self._log_rejected(t, t_recv, t_recv)
        # the sample to use (the newest, or the playout buffer's) and its age on the
        # common tick timeline (t0 + k dt on both hosts' synchronized clocks): immune to
        # this loop's own lateness and catch-up ticks
        self.sample = self.input.release(k)
        return self.sample

    def _log_rejected(self, t: float, t_log_ns: int, t_recv_ns: int) -> None:
        """The ``/<role>/rx`` record of the arrival the filter just refused (its message if
        it was decoded before the refusal); ``t_recv_ns`` on the receiver's clock."""
        filt = self.filter
        assert filt is not None
        r = filt.last_msg
        self.log.write(self.ch_rx, t_log_ns, {
            "t": t, "seq": -1 if r is None else r.seq, "k": -1 if r is None else r.k,
            "t_send_ns": 0 if r is None else r.t_ns, "t_recv_ns": t_recv_ns,
            "delay_s": None if r is None else filt.last_delay_ns * 1e-9,
            "accepted": False, "reason": filt.last_reason})

    def _accept(self, m: StateMsg, k: int, delay: float, t_recv_ns: int,
                k_sample: int | None = None) -> None:
        """``k_sample``: the sample's tick on our timeline, when it is not the peer's own
        (clocks that disagree: :meth:`receive_clocked`)."""
        self.sample_msg = m
        self.last_delay = delay
        # the tick at which it arrived (not the one that drains it: after a stall of this
        # loop the catch-up ticks must not count the stall as the peer's silence)
        k_arrival = (t_recv_ns - self.t0_ns) // self.period_ns
        ks = m.k if k_sample is None else k_sample
        self.input.offer(k, PeerSample(ks, m.r, m.tau, 0, m.peer_delay_steps, m.playout,
                                       m.x), k_arrival=k_arrival)
        if 0 <= ks < k:
            qo = self.q_hist[ks % self.hist]
            self.win_sync = math.sqrt(sum((qo[j] - m.q[j]) ** 2 for j in range(self.n_joints)))

    def clock_tick(self, k: int, t_ns: int) -> None:
        """Clocks that disagree: our own clock's step (our tick times on it move with it),
        and one in a hundred ticks the estimate against the truth."""
        clocks = self.clocks
        jump = clocks.look_for_step(t_ns, k)
        if jump:
            self.t0_ns += jump
            say(self.role, f"own clock stepped by {jump / 1e6:+.3f} ms: clock sync reset")
        if k % 100 == 0:
            clocks.record(t_ns)

    def receive_clocked(self, k: int, t: float) -> PeerSample | None:
        """:meth:`receive` with clocks that disagree (``[clock]`` or ``--clock-sync``): the
        receive filter converts with the current estimate of the peer's offset and rate,
        at each message's send time; arrivals are held while the estimate is untrusted
        (the watchdog then sees silence), the peer's messages of ticks before its
        announced clock step are dropped; a sample's age is its measured delay in ticks
        on *our* timeline (``k - k_sample`` on the common tick count would be wrong by the
        rate difference of the loops' clocks: 72 ticks after 10 minutes at 120 ppm)."""
        filt, clocks, write, ch_rx = self.filter, self.clocks, self.log.write, self.ch_rx
        assert filt is not None
        step = clocks.take_peer_step() if clocks.peer_step is not None else None
        if step is not None:  # the peer's stamps are of its new clock from its tick step[0]
            if filt.t0_send_ns is not None:
                filt.t0_send_ns += step[1]
            if filt.min_send_ns is not None:
                filt.min_send_ns += step[1]
            filt.newest = None  # the order starts again (earlier ticks are dropped)
            say(self.role, f"the {PEER[self.role]}'s clock stepped by {step[1] / 1e6:+.3f} "
                           "ms: clock sync reset")
        offset = clocks.rx_offset_ns(clocks.now(), self.clock_delay_ns)
        if offset is not None:
            filt.offset_ns = offset
        else:
            clocks.untrusted_ticks += 1
        period, t0 = self.period_ns, self.t0_ns
        for item, t_recv in self.link.drain():
            if offset is None:
                clocks.held += 1
                continue
            if type(item) is bytes:
                item = filt.judge_bytes(item)
            if type(item) is Decoded and item.msg.k < clocks.drop_below_k:
                clocks.dropped_pre_step += 1
                continue
            t_local = clocks.local(t_recv)
            m = filt.offer_judged(item, t_local)
            if m is not None:
                delay_ns = filt.last_delay_ns
                self.clock_delay_ns = delay_ns
                write(ch_rx, t_recv, {"t": t, "seq": m.seq, "k": m.k, "t_send_ns": m.t_ns,
                                      "t_recv_ns": t_local, "delay_s": delay_ns * 1e-9,
                                      "accepted": True, "reason": ""})
                true_delay = clocks.true_delay_ns(m.t_ns, t_recv)
                if true_delay is not None:
                    clocks.err_t.append((t_recv - clocks.zero_ns) * 1e-9)
                    clocks.err_ns.append(delay_ns - true_delay)
                k_sample = (t_local - delay_ns - t0 + period // 2) // period
                self._accept(m, k, delay_ns * 1e-9, t_local, k_sample)
                continue
            self._log_rejected(t, t_recv, t_local)
        self.sample = self.input.release(k)
        return self.sample

    def watch(self, t: float, t_ns: int, k: int = -1, q: list[float] | None = None) -> None:
        """The link watchdog: safe mode on silence (or, with safety off, a warning)."""
        if self.safety_on:
            st = self.input.watch(k, q)
            if st.changed:
                self.peer_lost = st.mode != NORMAL
                if st.mode == "safe":
                    self.counters["peer_lost_events"] += 1
                    fresh = "" if st.reason == "silence" else "fresh "
                    say(self.role, f"safe mode ({st.reason}): no {fresh}message from the "
                                   f"{PEER[self.role]} for {st.silence_ticks * self.dt * 1e3:.0f}"
                                   " ms")
                elif st.mode == "resuming":
                    say(self.role, f"the {PEER[self.role]} is back: resuming")
            return
        filt = self.filter
        assert filt is not None
        if self.sample_msg is not None:
            silent = t_ns - filt.newest_recv_ns > self.peer_timeout_ns
        else:
            silent = t > 1.0 + self.program.nominal_rx_delay_s
        if silent and not self.peer_lost:
            self.peer_lost = True
            self.counters["peer_lost_events"] += 1
            say(self.role, f"warning: no message from the {PEER[self.role]} for more than "
                           f"{self.peer_timeout_ns / 1e9:.2f} s; continuing on the last sample")
        elif self.peer_lost and not silent:
            self.peer_lost = False
            say(self.role, f"the {PEER[self.role]} is back")

    def control(self, k: int, q: list[float], qd: list[float],
                tau_ext: list[float]) -> TickRecord:
        """Predict, generate and control (7)-(18) with the current peer sample."""
        return supervised_control(self.side, self.node, self.input.state, q, qd, tau_ext,
                                  self.sample, self.input.n_replica(k))

    def actuate(self, rec: TickRecord, tau_ext: list[float], t: float, t_ns: int) -> None:
        """The side commands the controller's torque to its arm, within its limits (the
        arm's world advances over the period in :meth:`finish_tick`)."""
        applied = self.side.command(rec.tau_cmd, tau_ext)
        lim = self.side.limiter
        if lim.active:
            self.log.write(self.ch_limits, t_ns, {
                "t": t, "k": rec.k, "tau_cmd": rec.tau_cmd, "tau_applied": applied,
                "saturated_ticks": lim.saturated_ticks,
                "speed_limited_ticks": lim.speed_limited_ticks})

    def log_tick(self, rec: TickRecord, k: int, t: float, t_ns: int, q: list[float],
                 lateness_us: float, catchup: bool) -> None:
        """Everything logged once per tick, and the newest values to the live view."""
        self.logger.write(rec, t, t_ns)
        if self.scheme_log is not None:
            self.scheme_log.write(k, t, t_ns, self.node.diagnostic_values())
        self.poses.write(t_ns, q, rec.qd, rec.tau_cmd)
        if self.contact is not None:
            self.contact.write(k, t, t_ns, self.side.contact_info())
        self.log.write(self.ch_timing, t_ns, {"t": t, "k": k, "lateness_us": lateness_us,
                                              "missed": catchup,
                                              "send_us": (self.handoff_ns - t_ns) / 1e3})
        if self.input.events:
            self._write_events(t_ns)
        if self.op_events:
            self._write_operator_events()
        if self.op_feedback is not None:  # the page's view: one tuple stored
            sm = self.sample_msg
            self.op_feedback.offer(t, q, rec.tau_cmd, rec.tau_ext, None if sm is None else sm.q,
                                   self.last_delay, self.input.state.mode if self.safety_on
                                   else ("peer lost" if self.peer_lost else "normal"))
        if catchup:
            self.counters["catchup_ticks"] += 1
        if lateness_us > self.win_late_max:
            self.win_late_max = lateness_us
        if self.live is not None:  # stores the newest values; published off the loop
            self.live.offer(t_ns, t, rec, lateness_us, self.last_delay, self.win_sync,
                            self.counters["catchup_ticks"], self.peer_lost)

    def _write_events(self, t_ns: int) -> None:
        for topic, msg in self.input.events:
            self.log.write(self.ch_events[topic], t_ns, msg)
        self.input.events.clear()

    def _write_operator_events(self) -> None:
        events = self.op_events
        assert events is not None
        for topic, t_ns, msg in events:
            self.log.write(self.ch_operator[topic], t_ns, msg)
        events.clear()

    def report(self, k: int, t: float, t_ns: int) -> None:
        """Once a second: ``/<role>/status`` and the STATUS line (``teleop up`` shows it as
        its status line)."""
        filt = self.filter
        assert filt is not None
        delay_ms = self.last_delay * 1e3
        self.log.write(self.ch_status, t_ns, {
            "t": t, "k": k, "delay_ms": delay_ms, "sync_err": self.win_sync,
            "late_max_us": self.win_late_max, "missed": self.counters["catchup_ticks"],
            "peer_lost": self.peer_lost, "rx": filt.accepted, "rejected": filt.rejected})
        if not self.quiet:
            print("STATUS " + json.dumps({
                "role": self.role, "t": round(t, 3), "delay_ms": round(delay_ms, 3),
                "sync_err": self.win_sync, "late_max_us": round(self.win_late_max, 1),
                "missed": self.counters["catchup_ticks"], "rx": filt.accepted,
                "rejected": filt.rejected, "peer_lost": self.peer_lost}), flush=True)
        self.win_late_max = 0.0

    # -- the end ---------------------------------------------------------------------------

    def summary(self, k: int) -> dict[str, Any]:
        """The run's summary: ticks, loop lateness, receive counts, log and clock."""
        filt, ticks, program = self.filter, self.ticks, self.program
        assert filt is not None and ticks is not None
        stats = ticks.summary()
        catchups = self.counters["catchup_ticks"]
        stats.update(missed=catchups, missed_frac=catchups / max(1, ticks.count))
        self.cpu.stop()
        self.counters["sent"] = k
        self.poses.close()  # a URDF arm's logger thread, if it has one
        node = self.node
        if self.op_events is not None:  # the person's input counters at the end
            self.operator.emit_status(k * self.dt)  # type: ignore[union-attr]
            self._write_operator_events()
        self.log.write(self.ch_events["safeguards"], time.time_ns(), self.input.summary(
            k, node.cfg.guard_horizon_steps, node.guard.active_ticks if node.guard else 0))
        if self.clocks is not None:
            if self.filter is not None:
                self.clocks.negative_delay = self.filter.counts["negative_delay"]
            self.log.write(self.ch_events["clock"], time.time_ns(), self.clocks.summary())
        return {
            "ticks": k, "n_ticks": self.n_ticks, "stopped_by": program.stop.signal or "duration",
            "loop": stats, "rx": {"received": filt.received, "accepted": filt.accepted,
                                  "rejected": filt.rejected, "gaps": filt.gaps,
                                  "reasons": {r: c for r, c in filt.counts.items() if c}},
            "queue_overflowed": self.link.overflowed, "log": self.log.stats,
            "counters": dict(self.counters), "clock": program.clock,
            **({"live": self.live.stats} if self.live is not None else {}),
            "limits": self.side.limiter.counts(),
            **({"operator": self.operator.mailbox.counts()}  # type: ignore[union-attr]
               if self.op_events is not None else {}),
            "setup_end_after_t0_us": self.setup_end_after_t0_us,
            "cpu_us_per_tick": self.cpu.per_tick_us(k),
        }
