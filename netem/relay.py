"""The delay relay: a Zenoh peer between master and slave that delays, drops, duplicates
and reorders their messages as the netem link models decide.

Topology and keys (``prefix`` defaults to ``teleop``)::

    master --put--> {prefix}/m2s/tx --> relay --(delayed)--> {prefix}/m2s/rx --> slave
    slave  --put--> {prefix}/s2m/tx --> relay --(delayed)--> {prefix}/s2m/rx --> master

The relay is the peer that *listens* (default ``tcp/127.0.0.1:7447``); master and slave
connect to it. Multicast scouting and gossip are off (:func:`common.net.zenoh_io.make_config`),
so the two cannot find each other and bypass the relay. Payloads are republished
unchanged, byte for byte.

Timing. The subscriber callback (a thread zenoh-python runs it in) stamps the arrival
(CLOCK_REALTIME) and, under the relay's lock, asks the direction's
:class:`~netem.models.LinkModel` ``decide(t_arrival_s, len(payload))``, where
``t_arrival_s`` is the arrival time since the run's common start ``t0_ns`` (``teleop up``
passes it, so time-varying profiles and traces line up with lock-step runs; without it,
since the relay started), and pushes one heap entry per copy at ``t_arrival_ns + delay``.
A copy that is already due (a 0 ms delay) is published from the callback at once, as a
bare republisher would; the others are published by the scheduler (the thread calling
:meth:`Relay.run`, normally the main thread) at their time: it sleeps until ``spin_us``
(``DEFAULT_SPIN_US``) before the release, then spins, without holding the lock. The delay is
applied from the relay's arrival time, so a receiver measures transport latency plus
the configured delay. Loss, duplication and reordering happen exactly as the model says;
copies due at the same instant leave in the order they were decided, and a copy never
overtakes one that was due before it.

Logging (``out_dir``): ``relay.mcap`` with one JSON message per packet on ``/link/m2s`` and
``/link/s2m`` (schema :data:`PACKET_SCHEMA`; log time = first actual release, or arrival
for a dropped packet; written by the scheduler once the packet's fate is decided, so
the callbacks, which run above the loops' priority, do no logging) and a final
``/relay/stats`` message (:data:`STATS_SCHEMA`). The sequence number and send time are
peeked from the msgpack map (keys ``sq`` and ``t``); packets that do not decode are
counted and still relayed. Payloads over ``max_bytes`` (default
:data:`MAX_PAYLOAD_BYTES`, 4096) are dropped in the subscriber callback before they are
copied or decoded, and counted (``oversized`` in the stats).
:func:`common.review.relay_log.relay_stats` reads the file back; ``python -m
netem.relay_bench`` measures transport and release error.

Release error (actual minus intended) is ~3 us at p50; its tail is set by the other
processes on the machine: p99 140-180 us on a moderately loaded 2-vCPU VM with the
default scheduler, ~50 us with ``rt_priority`` (SCHED_FIFO) even under heavy load. At
0 ms delay it is the callback's own work (the hand-off to the scheduler it replaced
cost ~80-100 us p50 in ``teleop bench net``). With ``rt_priority`` each callback's thread
runs SCHED_FIFO one above the loops (:func:`~common.realtime.rate_loop.io_priority`),
within a budget of 2000 packets a second per direction
(:class:`~common.realtime.rate_loop.PriorityBudget`): beyond it the thread runs at the
loops' own priority, no longer preempting them, and the packets are counted
(``over_budget``). Zenoh's own transport threads
stay under the normal scheduler: they reassemble whatever arrives, a 1 MB junk message
included, before any check of the relay's.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import itertools
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from common.realtime import DEFAULT_SPIN_US  # one default for the three programs
from common.realtime.rate_loop import PriorityBudget
from common.realtime.sketch import DurationSketch
from netem.loss import NoLossConfig, RandomLossConfig
from netem.models import LinkConfig, LinkModel, link_seeds
from netem.profiles import ConstantConfig, TraceConfig

DIRECTIONS = ("m2s", "s2m")
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFAULT_PREFIX = "teleop"
MAX_WAIT_S = 0.05  # the scheduler re-checks stop/duration at least this often
#: Payloads longer than this are dropped on arrival, before any decoding (the wire
#: messages are ~200 bytes; ``--max-bytes`` changes it).
MAX_PAYLOAD_BYTES = 4096
#: How long a stop waits for Zenoh's session close (after the log is complete).
SESSION_CLOSE_WAIT_S = 5.0
LOG_NAME = "relay.mcap"

_INT_OR_NULL: dict[str, Any] = {"type": ["integer", "null"]}
_INT_LIST: dict[str, Any] = {"type": "array", "items": {"type": "integer"}}

PACKET_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "teleop.RelayPacket",
    "description": "One packet through the delay relay (times CLOCK_REALTIME ns)",
    "properties": {
        "index": {"type": "integer", "description": "arrival index in this direction"},
        "seq": {**_INT_OR_NULL, "description": "sender seq (sq), null if undecodable"},
        "t_send_ns": {**_INT_OR_NULL, "description": "sender time stamp (t)"},
        "t_arrival_ns": {"type": "integer", "description": "arrival at the relay"},
        "size_bytes": {"type": "integer"},
        "decodable": {"type": "boolean"},
        "dropped": {"type": "boolean"},
        "duplicated": {"type": "boolean"},
        "copies": {"type": "integer", "description": "copies the model delivers (0-2)"},
        "delay_ns": {**_INT_LIST, "description": "configured delay per copy"},
        "intended_release_ns": _INT_LIST,
        "actual_release_ns": _INT_LIST,
        "release_error_ns": {**_INT_LIST, "description": "actual minus intended"},
        "unreleased": {"type": "integer", "description": "copies pending at shutdown"},
    },
    "required": ["index", "seq", "t_send_ns", "t_arrival_ns", "size_bytes", "decodable",
                 "dropped", "duplicated", "copies", "delay_ns", "intended_release_ns",
                 "actual_release_ns", "release_error_ns", "unreleased"],
}

_COUNTERS = ("received", "undecodable", "oversized", "oversized_bytes", "dropped", "duplicated",
             "delivered", "unreleased")
_RELEASE_ERR = ("release_err_p50_us", "release_err_p99_us", "release_err_max_us")
_MODEL_COUNTERS = ("sent", "dropped", "delivered", "duplicated", "reordered", "held")
_MODEL_STATS: dict[str, Any] = {
    "type": "object",
    "description": "the delay model's counters (netem.models.LinkModel.stats)",
    "properties": {k: {"type": "integer"} for k in _MODEL_COUNTERS},
    "required": list(_MODEL_COUNTERS),
}
_DIR_STATS: dict[str, Any] = {
    "type": "object",
    "properties": {
        **{k: {"type": "integer"} for k in _COUNTERS},
        # null when nothing was released
        **{k: {"type": ["number", "null"]} for k in _RELEASE_ERR},
        "model": _MODEL_STATS,
        "over_budget": {"type": "integer", "description": "packets handled at the loops' "
                        "priority, not above it: beyond the callback's budget"},
    },
    "required": [*_COUNTERS, *_RELEASE_ERR, "model"],
}
STATS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "teleop.RelayStats",
    "properties": {"m2s": _DIR_STATS, "s2m": _DIR_STATS, "wall_s": {"type": "number"}},
    "required": ["m2s", "s2m", "wall_s"],
}


def tx_key(prefix: str, direction: str) -> str:
    """Key the sender publishes on (the relay subscribes): ``{prefix}/{direction}/tx``."""
    return f"{prefix}/{direction}/tx"


def rx_key(prefix: str, direction: str) -> str:
    """Key the relay republishes on (the receiver subscribes): ``{prefix}/{direction}/rx``."""
    return f"{prefix}/{direction}/rx"


def describe_link(cfg: LinkConfig) -> str:
    """Short human-readable summary of a link config, e.g. ``100 ms + normal 5 ms``."""
    prof = cfg.base_profile()
    if isinstance(prof, ConstantConfig):
        parts = [f"{prof.delay_ms:g} ms"]
    elif isinstance(prof, TraceConfig):
        parts = [f"trace {prof.path}{' (loop)' if prof.loop else ''}"]
    else:
        fields = {k: v for k, v in vars(prof).items() if not k.startswith("_")}
        parts = [f"{prof.kind} " + ",".join(f"{k}={v}" for k, v in fields.items())]
    j = cfg.jitter
    if j.sigma_ms > 0:
        parts.append(f"{j.distribution} jitter {j.sigma_ms:g} ms"
                     + (f" rho {j.correlation:g}" if j.correlation else ""))
    loss = cfg.loss
    if isinstance(loss, RandomLossConfig):
        parts.append(f"loss {loss.p:g}")
    elif not isinstance(loss, NoLossConfig):
        parts.append(f"loss {loss.model}")
    if cfg.duplicate:
        parts.append(f"dup {cfg.duplicate:g}")
    if cfg.rate_kbps:
        parts.append(f"rate {cfg.rate_kbps:g} kbit/s")
    parts.append("in order" if cfg.in_order else "reordering")
    return ", ".join(parts)


def peek_header(payload: bytes) -> tuple[int | None, int | None]:
    """``(seq, t_send_ns)`` from a msgpack map's ``sq`` and ``t`` keys, or ``(None, None)``
    if the payload does not start with a msgpack map (missing or non-integer keys give
    ``None``; bytes after the map, such as an HMAC tag, are ignored)."""
    try:
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
        unpacker.feed(payload)
        m = unpacker.unpack()
    except Exception:  # noqa: BLE001 - any malformed input
        return None, None
    if not isinstance(m, dict):
        return None, None
    sq, t = m.get("sq"), m.get("t")
    return (sq if type(sq) is int else None), (t if type(t) is int else None)


class _Inbox:
    """Subscriber callback of one direction: stamp the arrival, hand the payload on.

    A payload over ``max_bytes`` is neither copied nor queued nor forwarded: it is counted
    (:attr:`oversized`, :attr:`oversized_bytes`) and the callback returns at once, so junk
    traffic cannot delay the genuine packets queued behind it. The others go to
    ``on_packet(payload, t_arrival_ns)`` (the relay's :meth:`Relay._on_packet` for this
    direction); until the relay runs they wait in :attr:`q`."""

    __slots__ = ("count", "max_bytes", "on_packet", "oversized", "oversized_bytes", "q")

    def __init__(self, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        self.q: deque[tuple[bytes, int]] = deque()
        self.on_packet: Callable[[bytes, int], None] = self._queue
        self.count = 0
        self.max_bytes = max_bytes
        self.oversized = 0
        self.oversized_bytes = 0

    def _queue(self, payload: bytes, arrival_ns: int) -> None:
        self.q.append((payload, arrival_ns))

    def __call__(self, sample: Any) -> None:
        payload = sample.payload
        n = len(payload)
        if n > self.max_bytes:
            self.oversized += 1
            self.oversized_bytes += n
            return
        self.count += 1
        self.on_packet(payload.to_bytes(), time.time_ns())


class _Packet:
    """Bookkeeping of one received packet until all its copies are released."""

    __slots__ = ("actual", "arrival_ns", "delays", "index", "intended", "pending", "seq",
                 "size", "t_send")

    def __init__(self, index: int, payload: bytes, arrival_ns: int) -> None:
        self.index = index
        self.arrival_ns = arrival_ns
        self.size = len(payload)
        self.seq, self.t_send = peek_header(payload)
        self.delays: list[int] = []
        self.intended: list[int] = []
        self.actual: list[int] = []
        self.pending = 0


@dataclass
class _Dir:
    """Runtime state of one direction."""

    name: str
    model: LinkModel
    inbox: _Inbox
    publisher: Any = None
    subscriber: Any = None
    channel: int = -1
    received: int = 0
    undecodable: int = 0
    dropped: int = 0
    duplicated: int = 0
    delivered: int = 0
    errors: DurationSketch = field(default_factory=DurationSketch)  # release errors
    open_packets: dict[int, _Packet] = field(default_factory=dict)
    budget: PriorityBudget | None = None  # the callback thread's SCHED_FIFO budget


@dataclass
class RelayOptions:
    """Everything the relay needs; built by the CLI from a scenario plus flags."""

    links: dict[str, LinkConfig]
    seed: int = 1
    listen: list[str] | None = field(default_factory=lambda: [DEFAULT_LISTEN])
    prefix: str = DEFAULT_PREFIX
    config_file: str | None = None
    lowlatency: bool = False
    out_dir: Path | None = None
    duration_s: float | None = None
    rt_priority: int = 0
    spin_us: float = DEFAULT_SPIN_US
    switch_interval_us: float = 100.0
    scenario: str = ""
    t0_ns: int | None = None  # the run's start (CLOCK_REALTIME): time 0 of delay profiles
    max_bytes: int = MAX_PAYLOAD_BYTES  # larger payloads are dropped on arrival, counted
    auth_dir: str | None = None  # per-run secret and access control (common.net.auth)


def _percentiles_us(errors: DurationSketch) -> dict[str, float]:
    if errors.count == 0:
        return {"release_err_p50_us": float("nan"), "release_err_p99_us": float("nan"),
                "release_err_max_us": float("nan")}
    return {"release_err_p50_us": errors.quantile_ns(0.5) / 1e3,
            "release_err_p99_us": errors.quantile_ns(0.99) / 1e3,
            "release_err_max_us": errors.max_ns / 1e3}


class Relay:
    """The relay process logic: open with :meth:`open`, run with :meth:`run`, then
    :meth:`close` (``run`` closes on return). :meth:`stop` may be called from a signal
    handler or another thread."""

    def __init__(self, opts: RelayOptions, out: Callable[[str], None] | None = None) -> None:
        self.opts = opts
        self._say = out or (lambda s: print(s, flush=True))
        self._wake = threading.Event()
        # when the scheduler's timed wait ends (CLOCK_REALTIME ns; 0 while it is not
        # waiting, it reads the heap again before it waits): a callback wakes it only
        # for a copy due before then, less the spin (_on_packet)
        self._wake_at_ns = 0
        self._spin_ns = 0
        self._lock = threading.Lock()  # the heap, the models and the counters
        self._stop = False
        seeds = link_seeds(opts.seed)
        self.dirs = {d: _Dir(d, LinkModel(opts.links[d], seeds[d]),
                             _Inbox(opts.max_bytes)) for d in DIRECTIONS}
        # (direction, packet, log time, dropped) of packets to log, oldest first
        self._to_log: deque[tuple[_Dir, _Packet, int, bool]] = deque()
        self.session: Any = None
        self.log: Any = None
        self.t0_ns = 0
        self.profile_t0_ns = 0
        self._heap: list[tuple[int, int, bytes, _Dir, _Packet]] = []
        self._order = itertools.count()
        self._closed = False
        self.wall_s = 0.0

    # -- lifecycle ---------------------------------------------------------------------

    def open(self) -> None:
        """Open the log and the Zenoh session, declare subscribers and publishers."""
        from common.net.zenoh_io import declare_state_publisher, make_config, open_session

        o = self.opts
        if o.out_dir is not None:
            from common.logs.mcap_log import McapLog

            meta = {"program": "relay", "scenario": o.scenario, "seed": o.seed,
                    "seeds": link_seeds(o.seed), "listen": o.listen, "prefix": o.prefix,
                    "lowlatency": o.lowlatency,
                    "links": {d: o.links[d].to_dict() for d in DIRECTIONS}}
            self.log = McapLog(Path(o.out_dir) / LOG_NAME, metadata=meta)
            for d in self.dirs.values():
                d.channel = self.log.channel(f"/link/{d.name}", "teleop.RelayPacket",
                                             PACKET_SCHEMA)
        cfg = make_config(listen=o.listen, config_file=o.config_file, lowlatency=o.lowlatency)
        if o.auth_dir is not None:
            from common.net.auth import apply_auth

            apply_auth(cfg, o.auth_dir, "relay", o.prefix)
        self.session = open_session(cfg)
        for d in self.dirs.values():
            d.publisher = declare_state_publisher(self.session, rx_key(o.prefix, d.name))
            d.subscriber = self.session.declare_subscriber(tx_key(o.prefix, d.name), d.inbox)
        self.t0_ns = time.time_ns()
        # delay profiles and traces run on the run's clock (t = 0 at the common start, as
        # in lock-step); without a given start they begin when the relay starts
        self.profile_t0_ns = o.t0_ns if o.t0_ns is not None else self.t0_ns

    def startup_line(self) -> str:
        """The one-line startup message: endpoint, keys and delay models."""
        o = self.opts
        where = ", ".join(o.listen) if o.listen else f"the endpoints of {o.config_file}"
        parts = [f"relay: listening on {where}"]
        for d in DIRECTIONS:
            parts.append(f"{tx_key(o.prefix, d)} -> {rx_key(o.prefix, d)} "
                         f"[{describe_link(o.links[d])}]")
        parts.append(f"seed {o.seed}")
        if self.log is not None:
            parts.append(f"log {self.log.path}")
        if o.duration_s:
            parts.append(f"for {o.duration_s:g} s")
        parts.append("authenticated, access control on" if o.auth_dir else "UNAUTHENTICATED")
        return "; ".join(parts)

    def stop(self, *_: object) -> None:
        """Ask :meth:`run` to return (safe from signal handlers and other threads).

        From another thread it also wakes the scheduler. As a signal handler (which runs in
        the main thread) it only sets the flag: the signal may have interrupted the
        scheduler's own wait on the wake-up event, inside that event's lock, and setting
        the event there waited for that lock for ever (CI caught a relay so, its stacks
        printed before it was killed). The scheduler waits at most :data:`MAX_WAIT_S`, so
        it sees the flag within 50 ms either way."""
        self._stop = True
        if threading.current_thread() is not threading.main_thread():
            self._wake.set()

    def close(self) -> None:
        """Write the stats message and close the MCAP, then undeclare and close the session
        (the log first: a session close that does not return cannot cost the log; it is
        left behind after :data:`SESSION_CLOSE_WAIT_S`, and the program exits without it)."""
        if self._closed:
            return
        self._closed = True
        self._close_log()
        if self.session is not None:
            from common.net.zenoh_io import close_session

            ents = [x for d in self.dirs.values() for x in (d.subscriber, d.publisher)]
            closer = threading.Thread(target=close_session, args=(self.session, *ents),
                                      name="relay-session-close", daemon=True)
            closer.start()
            closer.join(SESSION_CLOSE_WAIT_S)
            if closer.is_alive():
                self._say(f"relay: warning: the Zenoh session did not close within "
                          f"{SESSION_CLOSE_WAIT_S:g} s; exiting without it (the log is "
                          "complete)")

    def _close_log(self) -> None:
        """The packets still open, the stats message and the MCAP's end (packets arriving
        now are no longer published: :meth:`run` detached the callbacks)."""
        if self.log is not None:
            self._write_finished()
            now = time.time_ns()
            for d in self.dirs.values():
                for pkt in sorted(d.open_packets.values(), key=lambda p: p.index):
                    self._write_packet(d, pkt, now)
                d.open_packets.clear()
            st = self.log.channel("/relay/stats", "teleop.RelayStats", STATS_SCHEMA)
            self.log.write(st, now, self.stats())
            self.log.close()

    def stats(self) -> dict[str, Any]:
        """Counters and release-error percentiles per direction."""
        out: dict[str, Any] = {"wall_s": self.wall_s}
        for d in self.dirs.values():
            unreleased = sum(p.pending for p in d.open_packets.values())
            out[d.name] = {"received": d.received, "undecodable": d.undecodable,
                           "oversized": d.inbox.oversized,
                           "oversized_bytes": d.inbox.oversized_bytes,
                           "dropped": d.dropped, "duplicated": d.duplicated,
                           "delivered": d.delivered, "unreleased": unreleased,
                           "over_budget": d.budget.over if d.budget is not None else 0,
                           **_percentiles_us(d.errors), "model": d.model.stats}
        return out

    # -- scheduler ---------------------------------------------------------------------

    def _ingest(self, d: _Dir, payload: bytes, arrival_ns: int) -> None:
        d.received += 1
        pkt = _Packet(d.received - 1, payload, arrival_ns)
        if pkt.seq is None:
            d.undecodable += 1
        delays = d.model.decide(max(0.0, (arrival_ns - self.profile_t0_ns) * 1e-9), pkt.size)
        if not delays:
            d.dropped += 1
            if self.log is not None:
                self._to_log.append((d, pkt, arrival_ns, True))
            return
        if len(delays) > 1:
            d.duplicated += 1
        heap = self._heap
        for delay in delays:
            dn = int(round(delay * 1e9))
            rel = arrival_ns + dn
            pkt.delays.append(dn)
            pkt.intended.append(rel)
            pkt.pending += 1
            heapq.heappush(heap, (rel, next(self._order), payload, d, pkt))
        if self.log is not None:
            d.open_packets[pkt.index] = pkt

    def _write_packet(self, d: _Dir, pkt: _Packet, log_ns: int, dropped: bool = False) -> None:
        actual = pkt.actual
        intended = pkt.intended
        self.log.write(d.channel, actual[0] if actual else log_ns, {
            "index": pkt.index, "seq": pkt.seq, "t_send_ns": pkt.t_send,
            "t_arrival_ns": pkt.arrival_ns, "size_bytes": pkt.size,
            "decodable": pkt.seq is not None, "dropped": dropped,
            "duplicated": len(intended) > 1, "copies": len(intended),
            "delay_ns": pkt.delays, "intended_release_ns": intended,
            "actual_release_ns": actual,
            "release_error_ns": [a - i for a, i in zip(actual, intended, strict=False)],
            "unreleased": pkt.pending,
        })

    def _on_packet(self, d: _Dir, payload: bytes, arrival_ns: int) -> None:
        """A packet of ``d`` arrived (in its Zenoh callback): decide it, publish what is
        due now, and wake the scheduler if a copy waits for a later time."""
        if d.budget is not None:  # real-time priority for this thread, within budget
            d.budget.charge(arrival_ns)
        with self._lock:
            self._ingest(d, payload, arrival_ns)
            self._release_ready()
            heap = self._heap
            # a copy due before the scheduler's wake-up (less its spin) must wake it; one
            # due later (a constant delay's every copy: it joins the heap's tail) need not
            wake = bool(heap) and heap[0][0] - self._spin_ns < self._wake_at_ns
        if wake:
            self._wake.set()

    def _release_ready(self) -> None:
        """Publish every copy whose release time has come (call with the lock held)."""
        heap = self._heap
        log_on = self.log is not None
        while heap and heap[0][0] <= time.time_ns():
            rel, _, payload, d, pkt = heapq.heappop(heap)
            t = time.time_ns()
            d.publisher.put(payload)
            d.delivered += 1
            d.errors.record(t - rel)
            pkt.actual.append(t)
            pkt.pending -= 1
            if pkt.pending == 0 and log_on:  # its last copy: logged by the scheduler
                del d.open_packets[pkt.index]
                self._to_log.append((d, pkt, pkt.actual[0], False))

    def _write_finished(self) -> None:
        """Log the packets whose fate is decided (the scheduler's work, off the callbacks)."""
        q = self._to_log
        while q:
            self._write_packet(*q.popleft())

    def run(self) -> dict[str, Any]:
        """Relay until :meth:`stop` or ``duration_s``; close and return :meth:`stats`."""
        from common.realtime.rate_loop import freeze_gc, set_timer_slack, try_realtime

        o = self.opts
        if self.session is None:
            self.open()
        old_switch = sys.getswitchinterval()
        if o.switch_interval_us > 0:
            # a thread waking for a release must not wait 5 ms for the GIL
            sys.setswitchinterval(o.switch_interval_us * 1e-6)
        set_timer_slack(1)
        if o.rt_priority:
            self._say("relay: " + try_realtime(o.rt_priority))
        spin_ns = self._spin_ns = int(o.spin_us * 1e3)
        t_end = self.t0_ns + int(o.duration_s * 1e9) if o.duration_s else None
        heap, lock, wake = self._heap, self._lock, self._wake
        freeze_gc()
        with lock:  # from now on the callbacks decide and publish; what came before first
            for d in self.dirs.values():
                if o.rt_priority:  # the callback runs above the loops, within budget
                    d.budget = PriorityBudget(o.rt_priority)
                while d.inbox.q:
                    self._ingest(d, *d.inbox.q.popleft())
                d.inbox.on_packet = functools.partial(self._on_packet, d)
        t_start = time.monotonic()
        try:
            while not self._stop:
                wake.clear()
                self._write_finished()
                with lock:  # the head and the end of the wait, as one step for the callbacks
                    head = heap[0][0] if heap else None
                    now = time.time_ns()
                    wait_ns = int(MAX_WAIT_S * 1e9)
                    if head is not None:
                        wait_ns = min(wait_ns, head - now - spin_ns)
                    if t_end is not None:
                        wait_ns = min(wait_ns, max(0, t_end - now))
                    # 0: not waiting (the spin below; the next round reads the heap again)
                    self._wake_at_ns = now + wait_ns if wait_ns > 0 else 0
                if t_end is not None and now >= t_end:
                    break
                if head is not None and head - now <= spin_ns:
                    while time.time_ns() < head:  # spin to the release, lock free
                        pass
                    with lock:
                        self._release_ready()
                    continue
                wake.wait(wait_ns * 1e-9)
        finally:
            with lock:  # a packet arriving while the relay closes is not published
                for d in self.dirs.values():
                    d.inbox.on_packet = d.inbox._queue
            self.wall_s = time.monotonic() - t_start
            sys.setswitchinterval(old_switch)
            self.close()
        return self.stats()


def run_relay(opts: RelayOptions, out: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Open a relay, print its startup line, relay until SIGINT/SIGTERM or the duration,
    shut down cleanly and print a one-line summary. Returns :meth:`Relay.stats`."""
    say = out or (lambda s: print(s, flush=True))
    relay = Relay(opts, out=say)
    installed: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            installed[sig] = signal.signal(sig, relay.stop)
    try:
        try:
            relay.open()
        except BaseException:
            relay.close()
            raise
        say(relay.startup_line())
        st = relay.run()
    finally:
        for sig, h in installed.items():
            with contextlib.suppress(Exception):
                signal.signal(sig, h)
    summary = "; ".join(
        f"{d}: {st[d]['received']} in, {st[d]['delivered']} out, {st[d]['dropped']} dropped, "
        f"{st[d]['duplicated']} duplicated, release error p99 "
        f"{st[d]['release_err_p99_us']:.0f} us" for d in DIRECTIONS)
    say(f"relay: stopped after {st['wall_s']:.1f} s; {summary}")
    return st
