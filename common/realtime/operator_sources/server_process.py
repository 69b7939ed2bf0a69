"""The operator's servers in a child process of the master: a flood costs the loop nothing.

The page and its WebSocket (``--operator-web``, :class:`~.web.WebSource`) and the
Foxglove client-publish server (``--operator-foxglove``, :class:`~.foxglove_input.FoxgloveInput`)
read what any client sends. In the master's process their threads shared the
interpreter with the 1 kHz loop, and a client flooding them at 10 kHz took it from the
loop (the master missed 0.09-0.79 % of its ticks during a flood, docs/person-in-the-loop.md).
:class:`OperatorServer` runs both in a child process instead (``python -m
common.realtime.operator_sources.server_process``, started by the master, on loopback
unless told otherwise), below the loops (the normal scheduler at nice :data:`CHILD_NICE`,
every thread of it): there every frame is origin-checked, rate-limited,
parsed, bounds-checked and counted exactly as before (the same classes, an
:class:`~common.world.live_operator.InputMailbox` with the live hand's limits), and only
the newest accepted setpoint crosses to the master, through a :class:`~.slots.Slot` in
shared memory that the loop polls at the start of a tick without blocking (one 8-byte
read when nothing is new). The counters cross the same way (every
:data:`COUNTS_PERIOD_S`, and with every accepted input), and the page's view the other
way (a thread of the master writes it at the page's rate, 30 Hz).

What the master logs is unchanged: ``/operator/input`` with the arrival time stamped by
the server (the child) when the frame was read, the tick that applied it and the
latency; ``/operator/status`` with the counters (the child's merged with the master's own
sources'); the replay reproduces tau_op as before. If the child dies, no input arrives
and the hand lets go by its stale-input timeout; the master says so on stderr.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import subprocess
import sys
import threading
from typing import Any

import orjson

from common.errors import TeleopError
from common.realtime import say
from common.realtime.operator_sources.slots import Slot, shared_memory
from common.realtime.rate_loop import (
    demote_calling_thread,
    io_priority,
    promote_calling_thread,
)

#: The shared memory: the newest accepted input, the counters, the page's view.
INPUT_SLOT = (0, 8 << 10)
COUNTS_SLOT = (8 << 10, 8 << 10)
VIEW_SLOT = (16 << 10, 112 << 10)
SHARED_BYTES = 128 << 10
#: The child's counters are published at least this often [s] (and with each input).
COUNTS_PERIOD_S = 0.02
#: The child's niceness: below the loops under the normal scheduler too.
CHILD_NICE = 10
#: The page's view is written for the child this often [Hz] (the page's feedback rate).
VIEW_HZ = 30.0
#: How long the master waits for the child to listen [s] (it imports websockets).
START_TIMEOUT_S = 30.0


class RemoteInputs:
    """The master's side of the input and counts slots: polled by the loop through
    :meth:`~common.world.live_operator.InputMailbox.take` (attached with
    :meth:`~common.world.live_operator.InputMailbox.attach`)."""

    def __init__(self, inputs: Slot, counts: Slot) -> None:
        self.inputs = inputs
        self.counts_slot = counts
        self.taken = 0  # the child's accepted count at the input the loop took last
        self.skipped = 0  # accepted by the child, replaced before a tick took them
        self._final: dict[str, Any] | None = None

    def poll(self) -> tuple[int, str, Any] | None:
        """The newest input the child accepted since the last poll (arrival ns, source,
        (target, velocity, clutch)), or None; never blocks."""
        if self.inputs.count() == self.taken:  # the common case: one 8-byte read
            return None
        got = self.inputs.read()
        if got is None:  # the child is writing it: the next tick takes it
            return None
        count, data = got
        self.skipped += max(0, count - self.taken - 1)
        self.taken = count
        arrival_ns, source, target, velocity, clutch = orjson.loads(data)
        return int(arrival_ns), str(source), (target, velocity, clutch)

    def counts(self) -> dict[str, Any]:
        """The child's counters: ``accepted`` (every input it accepted), ``superseded``
        (accepted, and replaced by a newer one before a tick took it), ``rejected`` by
        reason, ``last_error`` and its time (``last_error_ns``)."""
        if self._final is not None:
            return self._final
        got = self.counts_slot.read()
        child: dict[str, Any] = orjson.loads(got[1]) if got is not None else {}
        accepted = max(int(self.inputs.count()), int(child.get("accepted", 0)))
        pending = 1 if accepted > self.taken else 0  # a newest input no tick took yet
        return {"accepted": accepted,
                "superseded": self.skipped + max(0, accepted - self.taken - pending),
                "rejected": dict(child.get("rejected", {})),
                "last_error": str(child.get("last_error", "")),
                "last_error_ns": int(child.get("last_error_ns", 0))}

    def freeze(self) -> None:
        """Keep the counters as they are now (the child is gone)."""
        self._final = self.counts()


class OperatorServer:
    """The operator servers in a child process (module doc); :meth:`close` stops it."""

    def __init__(self, operator: Any, feedback: Any, web: tuple[str, int] | None,
                 foxglove: tuple[str, int] | None, rt_priority: int = 0) -> None:
        self.operator = operator
        self.rt_priority = rt_priority
        self.feedback = feedback
        self.mailbox = operator.mailbox
        fd, self._mem = shared_memory(SHARED_BYTES)
        self.remote = RemoteInputs(Slot(self._mem, *INPUT_SLOT), Slot(self._mem, *COUNTS_SLOT))
        self._view = Slot(self._mem, *VIEW_SLOT)
        live = operator.live
        config = {"fd": fd, "limits": dataclasses.asdict(live.p), "m": int(live.m),
                  "max_input_hz": float(self.mailbox.max_input_hz),
                  "task_space": bool(getattr(operator, "task_space", False)),
                  "rt_priority": int(rt_priority),
                  "web": None if web is None else {"host": web[0], "port": web[1]},
                  "foxglove": None if foxglove is None else {"host": foxglove[0],
                                                             "port": foxglove[1]}}
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
            os.path.abspath(__file__)))))
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "common.realtime.operator_sources.server_process"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(fd,), env=env,
                text=True)
        finally:
            os.close(fd)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._proc.stdin.write(orjson.dumps(config).decode() + "\n")
        self._proc.stdin.flush()
        ready = self._ready_line()
        if not ready.startswith("ready "):
            self._proc.kill()
            self._proc.wait(5)
            raise TeleopError(ready.removeprefix("error ").strip()
                              or "the operator server did not start")
        ports = orjson.loads(ready[6:])
        self.web_port: int | None = ports.get("web")
        self.foxglove_port: int | None = ports.get("foxglove")
        self.mailbox.attach(self.remote)
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write_views, name="operator-view",
                                        daemon=True)
        self._writer.start()
        self._watch = threading.Thread(target=self._watch_child, name="operator-child",
                                       daemon=True)
        self._watch.start()

    def _ready_line(self) -> str:
        """The child's first line (``ready {...}`` or ``error ...``), within the timeout."""
        box: list[str] = []
        reader = threading.Thread(target=lambda: box.append(self._proc.stdout.readline()),
                                  daemon=True)  # type: ignore[union-attr]
        reader.start()
        reader.join(START_TIMEOUT_S)
        return box[0] if box else f"the operator server did not start within " \
                                  f"{START_TIMEOUT_S:g} s"

    def _write_views(self) -> None:
        """The page's view for the child, at :data:`VIEW_HZ` (a thread of the master: one
        small serialisation per period, not per frame a client sends).

        With the loops under SCHED_FIFO this thread runs one priority above them, as the
        subscriber callbacks do (:func:`~common.realtime.rate_loop.io_priority`): its work
        is bounded (one view per period, ~50 us), and under the normal scheduler another
        process preempted it while it held the interpreter lock, and the master's loop
        waited for the lock (the likely cause of one run, load average 16, in which the
        master missed 9.5 % of its ticks during a flood and the slave 0.14 %)."""
        if self.rt_priority:
            promote_calling_thread(io_priority(self.rt_priority))
        period = 1.0 / VIEW_HZ
        n = 0
        while not self._stop.wait(period):
            with contextlib.suppress(Exception):
                view = self.feedback.view()
                if view is not None:
                    n += 1
                    self._view.write(orjson.dumps(view, option=orjson.OPT_SERIALIZE_NUMPY), n)

    def _watch_child(self) -> None:
        self._proc.wait()
        if not self._stop.is_set():
            self.remote.freeze()
            say("master", f"the operator server stopped (exit {self._proc.returncode}): no "
                "more input; the hand lets go by its timeout")

    def close(self) -> None:
        """Stop the child (its stdin closed: it exits) and the view thread."""
        self._stop.set()
        self._writer.join(2.0)
        with contextlib.suppress(OSError):
            self._proc.stdin.close()  # type: ignore[union-attr]
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(5.0)
        self.remote.freeze()


# -- the child ------------------------------------------------------------------------


def _child_mailbox(limits: Any, m: int, max_input_hz: float, inputs: Slot) -> Any:
    """The child's mailbox: an :class:`~common.world.live_operator.InputMailbox` with the
    live hand's limits whose every accepted input is published to ``inputs`` (the class
    is made here, so that the master's side of this module imports nothing more)."""
    from common.world.live_operator import InputMailbox

    class PublishingMailbox(InputMailbox):
        """Accepted inputs go to the master's loop through ``inputs`` (module doc)."""

        changed = True
        _publishing = threading.Lock()  # one writer: the sources' threads take turns

        def submit(self, data: Any, source: str, arrival_ns: int | None = None) -> bool:
            with self._publishing:
                ok = super().submit(data, source, arrival_ns)
                self.changed = True
                item = self.take() if ok else None
                if item is not None:
                    arrival, src, (target, velocity, clutch) = item
                    inputs.write(orjson.dumps([arrival, src, target, velocity, clutch]),
                                 self.accepted)
            return ok

        def reject(self, reason: str, detail: str = "") -> None:
            super().reject(reason, detail)
            self.changed = True

    return PublishingMailbox(limits, m, max_input_hz)


def _lower_priority() -> None:
    """Below the loops: the normal scheduler (not a real-time class a parent may have
    had) and nice :data:`CHILD_NICE`, for every thread there is already (a library's
    workers started at import) and, inherited, every thread started later."""
    demote_calling_thread()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: this thread alone
        tids = [0]
    for tid in tids:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, CHILD_NICE)


def child_main() -> int:
    """The child: read the configuration line, serve, publish, exit at stdin's end."""
    import mmap
    import signal
    import types

    from common.control.hand import LiveHandParams

    # Ctrl-C reaches the whole process group: the master ends the run and then closes
    # this child's stdin (it must not die first, with a traceback)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _lower_priority()
    config = orjson.loads(sys.stdin.readline())
    mem = mmap.mmap(config["fd"], SHARED_BYTES)
    os.close(config["fd"])
    inputs, counts, views = (Slot(mem, *s) for s in (INPUT_SLOT, COUNTS_SLOT, VIEW_SLOT))
    lim = config["limits"]
    limits = LiveHandParams(**{k: tuple(v) if isinstance(v, list) else v
                               for k, v in lim.items()})
    mailbox = _child_mailbox(limits, int(config["m"]), float(config["max_input_hz"]), inputs)
    operator = types.SimpleNamespace(mailbox=mailbox, live=types.SimpleNamespace(m=config["m"]),
                                     task_space=bool(config["task_space"]))

    class SlotFeedback:
        """The page's view as the master last wrote it."""

        def __init__(self) -> None:
            self._seen = -1
            self._view: dict[str, Any] | None = None

        def view(self) -> dict[str, Any] | None:
            if views.count() != self._seen:
                got = views.read()
                if got is not None:
                    self._seen, data = got
                    self._view = orjson.loads(data)
            return self._view

    servers: list[Any] = []
    ports: dict[str, int] = {}
    try:
        if config["web"] is not None:
            from common.realtime.operator_sources.web import WebSource

            # under the normal scheduler at nice CHILD_NICE, never SCHED_FIFO, even within
            # a budget: a page thread raised below the loops while it read a flood cost
            # both loops ticks (docs/person-in-the-loop.md, "A flood, measured")
            web = WebSource(operator, SlotFeedback(), port=config["web"]["port"],
                            host=config["web"]["host"])
            servers.append(web)
            ports["web"] = web.port
        if config["foxglove"] is not None:
            from common.realtime.operator_sources.foxglove_input import FoxgloveInput

            fox = FoxgloveInput(operator, port=config["foxglove"]["port"],
                                host=config["foxglove"]["host"])
            servers.append(fox)
            ports["foxglove"] = fox.port
    except Exception as exc:  # a taken port, a missing extra: one line for the master
        print("error " + " ".join(str(exc).split()), flush=True)
        for s in servers:
            s.close()
        return 2
    print("ready " + orjson.dumps(ports).decode(), flush=True)

    def publish_counts() -> None:
        mailbox.changed = False
        c = mailbox.counts()
        c["last_error_ns"] = mailbox.last_error_ns
        counts.write(orjson.dumps(c), c["accepted"])

    done = threading.Event()

    def wait_for_eof() -> None:
        with contextlib.suppress(Exception):
            sys.stdin.read()  # the master closed it, or died
        done.set()

    threading.Thread(target=wait_for_eof, daemon=True).start()
    while not done.wait(COUNTS_PERIOD_S):
        if mailbox.changed:
            publish_counts()
    publish_counts()
    for s in servers:
        with contextlib.suppress(Exception):
            s.close()
    return 0


if __name__ == "__main__":
    sys.exit(child_main())
