"""Zenoh transport edge: configuration, receive holders, publishers, startup and shutdown.

Topology: master and slave are peers that only know the relay's endpoints. Multicast
scouting and gossip are switched off, otherwise the two would discover each other and
exchange data directly, bypassing the relay (``tests/test_zenoh_io.py`` checks this).

Receive path: Zenoh calls subscriber callbacks on its own threads, and a slow callback
stalls every other subscriber of the session, so callbacks here only stamp the receive
time and store bytes. :class:`LatestSample` keeps the newest arrival only;
:class:`SampleQueue` keeps every arrival for the loop to drain each tick (use it when the
link reorders: the newest *arrival* need not be the newest *sent*, and every message's
delay is then measured).

Send path: :func:`declare_state_publisher` uses congestion control BLOCK (express with
DROP was measured to lose messages under CPU contention).

``common.bench.transport`` measures one-way Python-to-Python latency between two processes.
"""

from __future__ import annotations

import contextlib
import json
import socket
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: Zenoh's own limit on a reassembled message (``transport/link/rx/max_message_size``,
#: Zenoh's default 1 GiB); a config file may set its own.
MAX_ZENOH_MESSAGE_BYTES = 65536


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (for tests and benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _unset(cfg: zenoh.Config, key: str) -> bool:
    try:
        return cfg.get_json(key) in (None, "null")
    except zenoh.ZError:
        return True


def make_config(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    config_file: str | None = None,
    lowlatency: bool = False,
) -> zenoh.Config:
    """Peer-mode config with explicit endpoints and no discovery.

    - ``listen`` / ``connect``: endpoint lists such as ``["tcp/127.0.0.1:7447"]``; when
      given they override the file. Without a file, ``listen`` defaults to
      ``tcp/127.0.0.1:0`` (loopback only, any port) and ``connect`` to none.
    - ``config_file``: a Zenoh JSON5 config as base (TLS, authentication, access control
      live there). Its ``mode`` and ``scouting`` settings are kept if present; a warning
      is issued when it enables multicast scouting or gossip.
    - ``transport/link/rx/max_message_size`` (Zenoh's bound on a reassembled message,
      1 GiB by default) is :data:`MAX_ZENOH_MESSAGE_BYTES` unless the file sets it.
    - ``lowlatency``: ``transport/unicast/lowlatency`` on, which requires
      ``transport/unicast/qos/enabled`` off (priorities are then not used). Both sides
      of a link must agree.
    """
    cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if _unset(cfg, "mode"):
        cfg.insert_json5("mode", json.dumps("peer"))
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if _unset(cfg, key):
            cfg.insert_json5(key, "false")
        elif cfg.get_json(key) == "true":
            warnings.warn(
                f"{key} is on in {config_file}: master and slave may bypass the relay",
                stacklevel=2,
            )
    if listen is not None or not config_file:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen or [DEFAULT_LISTEN])))
    if connect is not None or not config_file:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    if _unset(cfg, "transport/link/rx/max_message_size") or \
            cfg.get_json("transport/link/rx/max_message_size") == str(1 << 30):
        # Zenoh's own bound on a reassembled (fragmented) message: no GiB buffers for
        # junk (the wire messages are ~200 bytes; callbacks check sizes themselves)
        cfg.insert_json5("transport/link/rx/max_message_size", str(MAX_ZENOH_MESSAGE_BYTES))
    if lowlatency:
        cfg.insert_json5("transport/unicast/lowlatency", "true")
        cfg.insert_json5("transport/unicast/qos/enabled", "false")
    return cfg


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session (errors such as a port in use propagate as ``zenoh.ZError``)."""
    return zenoh.open(cfg)


class LatestSample:
    """Subscriber callback that keeps only the newest payload, its receive time and a count.

    The callback does one ``time.time_ns()``, one copy to ``bytes`` and one tuple store,
    so a reader on another thread always sees a consistent (payload, t_recv_ns, count).
    """

    __slots__ = ("_latest", "_taken")

    def __init__(self) -> None:
        self._latest: tuple[bytes, int, int] | None = None
        self._taken = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        prev = self._latest
        self._latest = (sample.payload.to_bytes(), time.time_ns(), prev[2] + 1 if prev else 1)

    @property
    def count(self) -> int:
        """Samples received so far."""
        latest = self._latest
        return latest[2] if latest else 0

    @property
    def latest(self) -> tuple[bytes, int] | None:
        """The newest ``(payload, t_recv_ns)``, or None before the first sample."""
        latest = self._latest
        return (latest[0], latest[1]) if latest else None

    def take(self) -> tuple[bytes, int] | None:
        """The newest ``(payload, t_recv_ns)`` if it arrived since the last ``take``."""
        latest = self._latest
        if latest is None or latest[2] == self._taken:
            return None
        self._taken = latest[2]
        return latest[0], latest[1]


#: Largest payload a receiver copies out of Zenoh: the wire messages are ~200 bytes
#: (:data:`common.net.wire.MAX_MSG_BYTES` is the limit the decoder enforces).
MAX_PAYLOAD_BYTES = 4096
#: What :class:`SampleQueue` stores instead of a payload over ``max_bytes`` (one shared
#: object, never a copy): longer than any limit, so the receive filter counts it as
#: ``oversized`` before decoding.
OVERSIZED = bytes(MAX_PAYLOAD_BYTES + 1)


class SampleQueue:
    """Subscriber callback that appends ``(payload, t_recv_ns)`` to a bounded deque.

    ``deque.append`` and ``popleft`` are atomic, so the loop can :meth:`drain` while Zenoh
    appends. Beyond ``maxlen`` pending samples the oldest are dropped (counted). A payload
    longer than ``max_bytes`` is not copied: :data:`OVERSIZED` takes its place (counted in
    :attr:`oversized`), so big junk costs the loop nothing but a length check.
    :attr:`charge`, when set, is called with each arrival's time in the thread that runs
    the callback (the real-time runner's :class:`~common.realtime.rate_loop.PriorityBudget`
    moves that thread above the loop this way). :attr:`prepare`, when set, turns each
    payload into what is queued in place of its bytes, in that thread too (the runner
    decodes and judges arrivals there, when they arrive, instead of in its tick), for an
    arrival stamped before :attr:`prepare_until_ns` (CLOCK_REALTIME; after every tick the
    runner sets it to ``JUDGE_QUIET_NS`` before its next wake-up, and to 0 while it
    ticks); a later arrival, or one for which it raises, is queued as its bytes.
    """

    __slots__ = ("_q", "charge", "count", "drained", "max_bytes", "oversized", "prepare",
                 "prepare_until_ns")

    def __init__(self, maxlen: int = 4096, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        self._q: deque[tuple[Any, int]] = deque(maxlen=maxlen)
        self.count = 0
        self.drained = 0
        self.oversized = 0
        self.max_bytes = max_bytes
        self.charge: Callable[[int], object] | None = None
        self.prepare: Callable[[bytes], object] | None = None
        self.prepare_until_ns = 1 << 63

    def __call__(self, sample: zenoh.Sample) -> None:
        t_recv = time.time_ns()
        if self.charge is not None:
            self.charge(t_recv)
        payload = sample.payload
        if len(payload) > self.max_bytes:
            self._q.append((OVERSIZED, t_recv))
            self.oversized += 1
        else:
            data: Any = payload.to_bytes()
            if self.prepare is not None and t_recv < self.prepare_until_ns:
                # if it raises, the loop judges the bytes instead
                with contextlib.suppress(Exception):
                    data = self.prepare(data)
            self._q.append((data, t_recv))
        self.count += 1

    def __len__(self) -> int:
        return len(self._q)

    @property
    def overflowed(self) -> int:
        """Samples dropped because the loop did not drain fast enough (approximate while
        the callback runs concurrently)."""
        return max(0, self.count - len(self._q) - self.drained)

    def drain(self) -> list[tuple[Any, int]]:
        """Remove and return every pending ``(payload, t_recv_ns)``, oldest first (the
        payload as :attr:`prepare` made it, if set)."""
        out = []
        q = self._q
        while q:
            out.append(q.popleft())
        self.drained += len(out)
        return out


def declare_state_publisher(
    session: zenoh.Session,
    key: str,
    *,
    express: bool = False,
    priority: zenoh.Priority = zenoh.Priority.REAL_TIME,
) -> zenoh.Publisher:
    """A publisher with congestion control BLOCK and the given priority.

    BLOCK never drops locally; on a loopback or LAN link with 1 kHz small messages it
    does not block in practice. ``express`` sends without batching.
    """
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=priority,
        express=express,
    )


def wait_for_peer(
    holder: LatestSample | SampleQueue,
    what: str,
    timeout_s: float | None = 30.0,
    *,
    poll: Callable[[], None] | None = None,
    poll_interval_s: float = 0.01,
    report_interval_s: float = 2.0,
    out: Callable[[str], None] | None = None,
) -> bool:
    """Block until ``holder`` has received a first sample; True on success.

    Prints ``waiting for <what> ...`` (e.g. "the relay on tcp/127.0.0.1:7447") at once
    and every ``report_interval_s``. ``poll`` runs every ``poll_interval_s`` while
    waiting, e.g. to publish this side's initial state so the other side can start too.
    Returns False after ``timeout_s`` (None waits forever).
    """
    say = out or (lambda s: print(s, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    next_report = t0
    while holder.count == 0:
        now = time.monotonic()
        if timeout_s is not None and now - t0 >= timeout_s:
            say(f"gave up waiting for {what} after {timeout_s:.0f} s")
            return False
        if now >= next_report:
            say(f"waiting for {what} ...")
            next_report = now + report_interval_s
        if poll is not None:
            poll()
        time.sleep(poll_interval_s)
    return True


def close_session(session: zenoh.Session, *entities: Any) -> None:
    """Undeclare subscribers, publishers and queryables, then close the session.

    Errors from entities that are already gone are ignored, so this is safe in
    ``finally`` blocks and signal handlers.
    """
    for e in entities:
        if e is None:
            continue
        with contextlib.suppress(Exception):
            e.undeclare()
    with contextlib.suppress(Exception):
        session.close()
