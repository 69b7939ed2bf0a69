"""Lock-step simulation: master, slave and channel in one process on simulated time.

Both sides (``master_app.side.MasterSide`` with its operator, ``slave_app.side.SlaveSide``
in its environment: the same objects the real-time programs drive), both sides of the
scenario's scheme (``paper``: the ``TeleopNode``s; see ``common.control.schemes``) and the
in-memory channel advance together, one 1 ms tick at a time;
the channel delays each direction with the same ``netem`` link models the relay uses.
Seeded and deterministic. Each side writes its own MCAP log (``master.mcap``,
``slave.mcap``) exactly as the real-time programs do, and the metrics are then
computed from those files by ``common.review.report``.

With emulated clocks (a ``[clock]`` table, docs/clocks.md) each side's loop keeps time
by its own clock instead (:func:`_run_clocked`): an event schedule in true time merges
the two sides' tick times, the channel runs on true ns (:class:`TrueTimeChannel`), a
sample's age is its measured delay, and the logs are stamped with each tick's true
time. Without one, the shared-clock loop of :func:`run_lockstep` runs as it always has.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.compiled import build_info
from common.control.node import Outgoing, PeerSample, TickRecord
from common.control.peer_input import PeerInput
from common.logs.lockstep_log import LockstepLogSink, split_cpus, start_writers
from common.net.lockstep_channel import LockstepChannel, TrueTimeChannel
from common.review.run_scenario import SCENARIO_TOML_KEY, scenario_toml, scheme_metadata
from common.scenario import Scenario
from common.world.lockstep_clock import ClockedPair
from common.world.side import Side, supervised_control
from master_app.side import MasterSide
from netem import LinkConfig, build_link, link_seeds
from slave_app.side import SlaveSide


@dataclass
class LockstepResult:
    out_dir: Path | None
    wall_s: float
    sim_s: float
    ticks: int
    sent: dict[str, int]
    lost: dict[str, int]
    limits: dict[str, dict[str, int]] | None = None  # actuator-limit counters per side
    #: of ``wall_s``, the time the engine waited for its log writers (LockstepLogSink)
    log_wait_s: float = 0.0

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


class _Receiver:
    """Accepts messages newer (by send tick) than every earlier one, as the real-time
    receive filter does (late, reordered ones are counted stale), into a PeerInput."""

    def __init__(self, peer_input: PeerInput) -> None:
        self.input = peer_input
        self.newest_k = -1
        self.stale = 0

    def update(self, arrived: list[Outgoing], k: int) -> PeerSample | None:
        pi = self.input
        for msg in arrived:
            if msg.k > self.newest_k:
                self.newest_k = msg.k
                pi.offer(k, PeerSample(msg.k, msg.r, msg.tau, 0, msg.peer_delay_steps,
                                       msg.playout, msg.x))
            else:
                self.stale += 1
        return pi.release(k)


class _ClockedReceiver:
    """A receiver whose clock is emulated (``[clock]``): messages arrive as (true send
    time, stamp, message), and a sample's age is the delay it measures from its own
    clock and its synchronization (:meth:`ClockedPair.measure`), not a tick count shared
    with the sender (the two loops' counters drift apart as their clocks do): the sample
    enters the playout buffer and the watchdog at the receiver's tick
    ``k - round(delay / dt)``, as the real-time runner's ``receive_clocked`` places it.
    Newer by send tick than every earlier one, as :class:`_Receiver`; held messages
    (estimate untrusted) are not used."""

    def __init__(self, peer_input: PeerInput, pair: ClockedPair, role: str) -> None:
        self.input = peer_input
        self.pair = pair
        self.role = role
        self.newest_k = -1
        self.stale = 0

    def update(self, arrived: list[Any], k: int, t_ns: int) -> PeerSample | None:
        """Take ``arrived`` at tick k (true time ``t_ns``); the sample to use now."""
        pi, pair, dt_ns, role = self.input, self.pair, self.pair.dt_ns, self.role
        for t_send, stamp, msg in arrived:
            if msg.k <= self.newest_k:
                self.stale += 1
                continue
            measured = pair.measure(role, t_ns, stamp, t_send, msg.k)
            if measured is None:
                continue
            self.newest_k = msg.k
            n = max(0, (measured + dt_ns // 2) // dt_ns)
            pi.offer(k, PeerSample(k - n, msg.r, msg.tau, 0, msg.peer_delay_steps,
                                   msg.playout, msg.x))
        return pi.release(k)


class _ClockedSide:
    """One side of a run with emulated clocks: its arm and world, scheme node, peer input
    and receiver, the channel it sends on and the one it receives from, ticking at its
    own clock's times (:meth:`ClockedPair.tick_ns`).

    A tick is split in two halves, :meth:`begin` (the clocks' tick, sense, external
    torque, ``begin_tick``, send) and :meth:`finish` (receive, control, actuate: the
    physics step), so that when both sides' ticks fall at the same true instant both
    send before either receives, as in the shared-clock loop. The world advances by
    ``dt`` per tick and the side's time ``k dt`` (its operator's or environment's) runs
    on its own clock, as in real time."""

    def __init__(self, role: str, side: Side, node: Any, peer_input: PeerInput,
                 pair: ClockedPair, tx: TrueTimeChannel, rx: TrueTimeChannel, dt: float,
                 playout_on: bool) -> None:
        self.role = role
        self.side = side
        self.node = node
        self.input = peer_input
        self.receiver = _ClockedReceiver(peer_input, pair, role)
        self.pair = pair
        self.tx = tx
        self.rx = rx
        self.dt = dt
        self.playout_on = playout_on
        self.k = 0
        self.t_ns = pair.tick_ns(role, 0)  # the true time of tick k
        self._q: list[float] = []
        self._qd: list[float] = []
        self._tau: list[float] = []

    def begin(self) -> None:
        """The first half of tick k: up to the message sent."""
        k, t, role, pair = self.k, self.t_ns, self.role, self.pair
        pair.tick(role, k, t)
        q, qd = self.side.sense()
        tau = self.side.external_torque(k * self.dt, q, qd)
        out = self.node.begin_tick(tau)
        if self.playout_on:
            out.playout = self.input.announcement()
        self.tx.send(t, (t, pair.stamp(role, t), out))
        self._q, self._qd, self._tau = q, qd, tau

    def finish(self) -> TickRecord:
        """The second half of tick k: receive, control, actuate; on to tick k + 1."""
        k, t, pi = self.k, self.t_ns, self.input
        peer = self.receiver.update(self.rx.deliver(t), k, t)
        q, tau = self._q, self._tau
        rec = supervised_control(self.side, self.node, pi.watch(k, q), q, self._qd, tau,
                                 peer, pi.n_replica(k))
        self.side.actuate(rec.tau_cmd, tau)
        rec.theta_hat = list(rec.theta_hat)  # it may wait for the peer's tick k (logs)
        self.k = k + 1
        self.t_ns = self.pair.tick_ns(self.role, k + 1)
        return rec


def _log_operator_events(sink: Any, events: list[Any]) -> None:
    """The person's inputs and status since the last call, onto the master's log."""
    for topic, t_ns, msg in events:
        sink.event("master", topic, t_ns, msg)
    events.clear()


def run_lockstep(scenario: Scenario, predictor: str, out_dir: Path | None,
                 progress: bool = False,
                 on_tick: Callable[[TickRecord, TickRecord], None] | None = None
                 ) -> LockstepResult:
    """Run a scenario in lock-step; write MCAP logs into ``out_dir`` (None: no logs).

    ``on_tick(master_record, slave_record)``, if given, sees both sides' records of every
    tick (what the logs hold), e.g. for a test without logs."""
    if out_dir is not None:
        start_writers()  # they start up while the arms and nodes are built
    p = scenario.control
    dt = p.dt
    n_ticks = scenario.n_ticks
    master, slave = MasterSide.from_scenario(scenario), SlaveSide.from_scenario(scenario)
    # the [scheme]'s two sides; kind "paper" (the default) is the TeleopNode with `predictor`
    nodes = {role: scenario.make_scheme(role, predictor) for role in ("master", "slave")}
    scheme = type(nodes["master"])
    seeds = link_seeds(scenario.seed)  # the relay's seeds: the same decisions
    # emulated clocks ([clock]): each side ticks by its own clock (_run_clocked); none by
    # default: the shared clock's loop below is then the same, step for step
    clocked = scenario.clock.active
    models = {d: build_link(LinkConfig.from_dict(scenario.link.get(d, {})), seed=seeds[d])
              for d in ("m2s", "s2m")}
    links = {d: LockstepChannel(models[d], dt) for d in ("m2s", "s2m")}
    true_links = {d: TrueTimeChannel(models[d], dt) for d in ("m2s", "s2m")} if clocked \
        else None
    # the channels the run uses (their counters for the summaries)
    used: dict[str, Any] = links if true_links is None else true_links
    sink: LockstepLogSink | None = None
    contact_keys = tuple(slave.contact_info())  # empty unless the environment has contact
    # whether each side logs per-tick scheme diagnostics (the paper's scheme has none)
    n_joints = scenario.control.n_joints
    diag_names = {role: scheme.diagnostic_names(role, n_joints) for role in ("master", "slave")}
    diag_m, diag_s = (bool(diag_names[role]) for role in ("master", "slave"))
    # with logs: the engine keeps its CPU for the run, the log writers get the others
    cpus = split_cpus() if out_dir is not None else None
    affinity = os.sched_getaffinity(0) if cpus is not None else None  # restored at the end
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        sink = LockstepLogSink(out_dir, {role: {
            "program": role, "mode": "lockstep", "scenario": scenario.name,
            "predictor": predictor, "dt": repr(dt), "seed": str(scenario.seed),
            "duration_s": repr(scenario.duration_s),
            SCENARIO_TOML_KEY: scenario_toml(scenario.raw), **scheme_metadata(scenario),
            **build_info()}
            for role in ("master", "slave")}, dt, contact_keys,
            scheme_keys=diag_names,
            writer_cpus=None if cpus is None else cpus[1], true_times=clocked)
    node_m, node_s = nodes["master"], nodes["slave"]
    m2s, s2m = links["m2s"], links["s2m"]
    inputs = {role: PeerInput(scenario.playout_buffer(role), scenario.watchdog(role), dt,
                              scenario.max_delay_steps) for role in ("master", "slave")}
    in_m, in_s = inputs["master"], inputs["slave"]
    pair = ClockedPair(scenario.clock, scenario.seed, int(round(dt * 1e9)),
                       scenario.clock.sync_on()) if clocked else None
    at_slave, at_master = _Receiver(in_s), _Receiver(in_m)
    playout_on = in_m.playout.enabled or in_s.playout.enabled
    report_every = int(round(1.0 / dt))
    # a live or scripted person's inputs, logged on /operator/* (None for a model operator)
    op_events: list | None = getattr(master.operator, "events", None)
    op_status = getattr(master.operator, "emit_status", None)  # its counters, at the end
    # a progress bar on a terminal; one line per update into a file or a pipe
    cr, end = ("\r", "") if progress and sys.stderr.isatty() else ("", "\n")
    if cpus is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus[0])
    t0 = time.perf_counter()
    t_end = {role: int(round(n_ticks * dt * 1e9)) for role in ("master", "slave")}
    try:
        if pair is not None:
            assert true_links is not None
            t_end = _run_clocked(scenario, pair, {"master": master, "slave": slave}, nodes,
                                 inputs, true_links, sink, (diag_m, diag_s),
                                 bool(contact_keys), op_events, on_tick, progress)
        else:  # shared clocks: both sides on one grid of true time, tick k at k dt
            for k in range(n_ticks):
                t = k * dt
                qm, qdm = master.sense()
                qs, qds = slave.sense()
                tau_op = master.external_torque(t, qm, qdm)
                tau_env = slave.external_torque(t, qs, qds)
                out_m, out_s = node_m.begin_tick(tau_op), node_s.begin_tick(tau_env)
                if playout_on:
                    out_m.playout, out_s.playout = in_m.announcement(), in_s.announcement()
                m2s.send(k, out_m)
                s2m.send(k, out_s)
                peer_of_slave = at_slave.update(m2s.deliver(k), k)
                peer_of_master = at_master.update(s2m.deliver(k), k)
                rec_m = supervised_control(master, node_m, in_m.watch(k, qm), qm, qdm, tau_op,
                                           peer_of_master, in_m.n_replica(k))
                rec_s = supervised_control(slave, node_s, in_s.watch(k, qs), qs, qds, tau_env,
                                           peer_of_slave, in_s.n_replica(k))
                master.actuate(rec_m.tau_cmd, tau_op)
                slave.actuate(rec_s.tau_cmd, tau_env)
                if on_tick is not None:
                    on_tick(rec_m, rec_s)
                if sink is not None:
                    sink.add(rec_m, rec_s, slave.contact_info() if contact_keys else None,
                             node_m.diagnostic_values() if diag_m else None,
                             node_s.diagnostic_values() if diag_s else None)
                    if in_m.events or in_s.events:
                        for role, pi in inputs.items():
                            for topic, msg in pi.events:
                                sink.event(role, topic, int(round(k * dt * 1e9)), msg)
                            pi.events.clear()
                    if op_events:
                        _log_operator_events(sink, op_events)
                else:
                    if in_m.events or in_s.events:
                        in_m.events.clear()
                        in_s.events.clear()
                    if op_events:
                        op_events.clear()
                if progress and k % report_every == 0:
                    print(f"{cr}  lock-step {t:6.1f} / {scenario.duration_s:.1f} s", end=end,
                          file=sys.stderr, flush=True)
        if sink is not None:
            for role, rx in (("master", "s2m"), ("slave", "m2s")):
                node = nodes[role]
                msg = inputs[role].summary(n_ticks, node.cfg.guard_horizon_steps,
                                           node.guard.active_ticks if node.guard else 0)
                msg["delays_ticks"] = used[rx].delays_ticks
                sink.event(role, "safeguards", t_end[role], msg)
                if pair is not None:
                    sink.event(role, "clock", t_end[role], pair.summary(role))
            if op_events is not None and op_status is not None:
                op_status(n_ticks * dt)  # the person's input counters at the end
                _log_operator_events(sink, op_events)
    finally:
        if sink is not None:
            sink.close()
        if affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, affinity)
        master.close()
        slave.close()
    wall = time.perf_counter() - t0
    log_wait = sink.waited_s if sink is not None else 0.0
    if progress:
        print(f"{cr}  lock-step {scenario.duration_s:6.1f} s simulated in {wall:.2f} s wall",
              file=sys.stderr)
    return LockstepResult(out_dir, wall, n_ticks * dt, n_ticks,
                          sent={d: c.sent for d, c in used.items()},
                          lost={d: c.lost for d, c in used.items()},
                          limits={"master": master.limiter.counts(),
                                  "slave": slave.limiter.counts()}, log_wait_s=log_wait)


def _run_clocked(scenario: Scenario, pair: ClockedPair, sides: dict[str, Any],
                 nodes: dict[str, Any], inputs: dict[str, PeerInput],
                 links: dict[str, TrueTimeChannel], sink: LockstepLogSink | None,
                 diag: tuple[bool, bool], contact: bool, op_events: list | None,
                 on_tick: Callable[[TickRecord, TickRecord], None] | None,
                 progress: bool) -> dict[str, int]:
    """The ticks of a run with emulated clocks (docs/clocks.md): each side's loop keeps
    time by its own monotonic clock, so its tick k is due at the true time
    ``pair.tick_ns(role, k)``; a two-way merge of the two sequences runs, at each step,
    the side whose tick is due first (at equal true times both, sending before either
    receives), until each side has run the scenario's ticks. The channel releases each
    message at its true time and the receiver takes it at its first tick at or after it.

    Both sides' records of a tick index are logged together (the log's rows pair them,
    each stamped with its own tick's true time, by which the review aligns the two sides)
    and given to ``on_tick``; a side ahead of the other waits in a queue (the counters
    are apart by the clocks' drift: 48 ticks after 10 minutes at 80 ppm). Returns each
    side's true end time (ns: its tick ``n_ticks``)."""
    dt = scenario.control.dt
    n_ticks = scenario.n_ticks
    playout_on = inputs["master"].playout.enabled or inputs["slave"].playout.enabled
    sm = _ClockedSide("master", sides["master"], nodes["master"], inputs["master"], pair,
                      links["m2s"], links["s2m"], dt, playout_on)
    ss = _ClockedSide("slave", sides["slave"], nodes["slave"], inputs["slave"], pair,
                      links["s2m"], links["m2s"], dt, playout_on)
    slave_side = sides["slave"]
    node_m, node_s = nodes["master"], nodes["slave"]
    in_m, in_s = inputs["master"], inputs["slave"]
    diag_m, diag_s = diag
    # each side's records not yet logged: (record, its tick's true time, diagnostics,
    # contact values)
    wait_m: deque[tuple[TickRecord, int, Any, Any]] = deque()
    wait_s: deque[tuple[TickRecord, int, Any, Any]] = deque()
    report_every = int(round(1.0 / dt))
    cr, end = ("\r", "") if progress and sys.stderr.isatty() else ("", "\n")
    never = 1 << 62
    while True:
        tm = sm.t_ns if sm.k < n_ticks else never
        ts = ss.t_ns if ss.k < n_ticks else never
        if tm == never and ts == never:
            break
        run_m, run_s = tm <= ts, ts <= tm
        if run_m:
            sm.begin()
        if run_s:
            ss.begin()
        if run_m:
            k = sm.k
            rec = sm.finish()
            wait_m.append((rec, tm, node_m.diagnostic_values() if diag_m else None, None))
            if in_m.events:
                _events(sink, in_m, "master", tm)
            if op_events:
                if sink is not None:
                    _log_operator_events(sink, op_events)
                else:
                    op_events.clear()
            if progress and k % report_every == 0:
                print(f"{cr}  lock-step {k * dt:6.1f} / {scenario.duration_s:.1f} s",
                      end=end, file=sys.stderr, flush=True)
        if run_s:
            rec = ss.finish()
            wait_s.append((rec, ts, node_s.diagnostic_values() if diag_s else None,
                           slave_side.contact_info() if contact else None))
            if in_s.events:
                _events(sink, in_s, "slave", ts)
        while wait_m and wait_s:
            rec_m, t_m, d_m, _ = wait_m.popleft()
            rec_s, t_s, d_s, c_s = wait_s.popleft()
            if on_tick is not None:
                on_tick(rec_m, rec_s)
            if sink is not None:
                sink.add(rec_m, rec_s, c_s, d_m, d_s, t_m, t_s)
    return {"master": sm.t_ns, "slave": ss.t_ns}


def _events(sink: LockstepLogSink | None, pi: PeerInput, role: str, t_ns: int) -> None:
    """A side's safety and playout events of its tick at true time ``t_ns``, logged at
    that time, their ``t`` too (the time base of the run's tick logs)."""
    if sink is not None:
        for topic, msg in pi.events:
            msg["t"] = t_ns * 1e-9
            sink.event(role, topic, t_ns, msg)
    pi.events.clear()
