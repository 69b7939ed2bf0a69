"""Logging for the lock-step engine: TickRecords shipped in batches to two writers.

A lock-step run produces ~90k log messages in well under a second. Building the JSON
messages and the MCAP records costs more than the simulation itself, so the engine
only packs each tick's two ``TickRecord``s as 2 x 29 float64 values into a buffer (one
``struct.pack_into`` per tick, ~1.5 us; extending an ``array`` with the same values cost
~3.5 us, pickling the records ~16 us, marshalling them as tuples more than the array
because holding a batch of records alive slows the engine's allocations) and ships the
raw bytes every ``batch`` ticks over a pipe to each of two child processes, one per
side. Each child rebuilds its side's records, expands them into the normal per-topic
messages with the same ``NodeLogger`` the real-time programs use and writes
``<role>.mcap`` (the slave's with the ``/slave/contact`` diagnostics when its
environment reports contact). If the engine dies, the children see end-of-file on their
pipes and finish their files.

Why two: the writers' Python was the run's bottleneck with one writer. Each writes its
file in its own thread (:class:`common.logs.mcap_log.InlineMcapLog`): 0.13-0.14 s of CPU
per side for paper-sim's 15 s, ~2.7 us per message of which zstd is ~0.6 us, where
``McapLog``'s queue and parsing writer thread cost ~4.5 us.

Where they run: on a machine with two CPUs or more the engine keeps the CPU it runs on
(:func:`split_cpus`, pinned by ``common.lockstep.run_lockstep`` for the run) and the
writers run on the others, at nice 5. Left to the scheduler, a writer woken by a batch
often took the engine's CPU for a moment (``teleop bench sim`` with logging on, 2 vCPUs,
when this was added: 31-34 us/tick unpinned, 27-28 pinned).
"""
from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import struct
import sys
from array import array
from pathlib import Path
from typing import Any

from common.control.node import TickRecord

ROLES = ("master", "slave")
_STAT_PROCESSOR = 36  # /proc/thread-self/stat: "processor" (field 39), counted after the
# ")" that ends the thread's name
EVENT_MARK = b"E"  # one byte: never a batch of ticks; the next message is an event
ROW = 29  # floats per TickRecord of a 2-joint node


def record_from_row(v: list[float]) -> TickRecord:
    """A 2-joint TickRecord from the ROW numbers :meth:`LockstepLogSink.add` packs."""
    return TickRecord(int(v[0]), v[1:3], v[3:5], v[5:7], v[7:9], v[9:11], v[11:13],
                      v[13:15], v[15:17], v[17:19], v[19:21], v[21:23], int(v[23]),
                      int(v[24]), int(v[25]), v[26:29])


def split_cpus() -> tuple[set[int], set[int]] | None:
    """(the engine's CPUs, the writers' CPUs) of a lock-step run: the CPU this thread runs
    on now, and the other CPUs it may run on; None with fewer than two (or off Linux)."""
    try:
        cpus = os.sched_getaffinity(0)
        with open("/proc/thread-self/stat", "rb") as f:
            here = int(f.read().rsplit(b")", 1)[1].split()[_STAT_PROCESSOR])
    except (AttributeError, OSError, ValueError, IndexError):
        return None
    if len(cpus) < 2:
        return None
    if here not in cpus:
        here = min(cpus)
    return {here}, cpus - {here}


def _worker(conn: Any, out_dir: str, role: str, metadata: dict[str, str], dt: float,
            layout: tuple[int, int, int, int, int], contact_keys: tuple[str, ...],
            scheme_keys: tuple[str, ...], cpus: set[int] | None) -> None:
    """Child process: one side's records of the packed ticks into ``<role>.mcap``.

    ``layout`` = (stride, record offset, contact offset, scheme offset, scheme length) in
    floats of each packed tick (:meth:`LockstepLogSink.add`); ``contact_keys`` is empty
    on the master; ``cpus``: where to run (None: where the engine runs)."""
    from common.logs.contact_log import ContactLog
    from common.logs.foxglove_log import PoseLogger  # Foxglove 3D poses at 50 Hz
    from common.logs.mcap_log import InlineMcapLog
    from common.logs.topics import EVENT_SCHEMAS, NodeLogger, SchemeLogger

    with contextlib.suppress(OSError):
        os.nice(5)  # as the real-time writer: the engine comes first
    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)
    log = InlineMcapLog(Path(out_dir) / f"{role}.mcap", metadata=metadata)
    node_log, pose_log = NodeLogger(log, role), PoseLogger(log, role)
    contact = ContactLog(log) if contact_keys else None
    scheme = SchemeLogger(log, role, scheme_keys) if scheme_keys else None
    stride, at_rec, at_contact, at_scheme, n_scheme = layout
    end_rec, end_contact = at_rec + ROW, at_contact + len(contact_keys)
    event_channels: dict[str, int] = {}
    try:
        while True:
            try:
                data = conn.recv_bytes()
            except EOFError:
                break
            if not data:
                break
            if data == EVENT_MARK:  # a rare event follows: [topic, t_ns, message]
                topic, t_ns, msg = json.loads(conn.recv_bytes())
                if topic not in event_channels:
                    schema = EVENT_SCHEMAS[topic]
                    event_channels[topic] = log.channel(f"/{role}/{topic}",
                                                        str(schema["title"]), schema)
                log.write(event_channels[topic], t_ns, msg)
                continue
            values = array("d")
            values.frombytes(data)
            flat = values.tolist()
            for i in range(0, len(flat), stride):
                rec = record_from_row(flat[i + at_rec:i + end_rec])
                k = rec.k
                t_ns = int(round(k * dt * 1e9))
                t = k * dt
                node_log.write(rec, t, t_ns)
                pose_log.write(t_ns, rec.q)
                if contact is not None:
                    values_c = flat[i + at_contact:i + end_contact]
                    contact.write(k, t, t_ns, dict(zip(contact_keys, values_c, strict=True)))
                if scheme is not None:
                    scheme.write(k, t, t_ns, flat[i + at_scheme:i + at_scheme + n_scheme])
    finally:
        log.close()
        conn.close()


def _grow_pipe(fd: int, size: int = 1 << 20) -> None:
    """Enlarge the pipe buffer (Linux) so a batch never blocks the engine."""
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), size)
    except (OSError, ImportError):
        pass


class LockstepLogSink:
    """Collects both sides' TickRecords and streams them to one writer process per side."""

    def __init__(self, out_dir: Path, metadata: dict[str, dict[str, str]], dt: float,
                 contact_keys: tuple[str, ...] = (), batch: int = 250,
                 scheme_keys: dict[str, tuple[str, ...]] | None = None,
                 writer_cpus: set[int] | None = None) -> None:
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        ctx: Any = mp.get_context(method)
        keys = {role: tuple((scheme_keys or {}).get(role, ())) for role in ROLES}
        base = 2 * ROW + len(contact_keys)  # then the master's scheme values, the slave's
        stride = base + len(keys["master"]) + len(keys["slave"])
        layouts = {"master": (stride, 0, base, base, len(keys["master"])),
                   "slave": (stride, ROW, 2 * ROW, base + len(keys["master"]),
                             len(keys["slave"]))}
        self._send: dict[str, Any] = {}
        self._procs: list[Any] = []
        for role in ROLES:
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_worker, name=f"lockstep-log-{role}", daemon=True,
                               args=(recv, str(out_dir), role, metadata[role], dt,
                                     layouts[role],
                                     contact_keys if role == "slave" else (), keys[role],
                                     writer_cpus))
            proc.start()
            recv.close()  # the child owns the receiving end
            _grow_pipe(send.fileno())
            self._send[role] = send
            self._procs.append(proc)
        self._contact_keys = contact_keys
        tick = struct.Struct(f"={stride}d")  # as array("d")
        self._pack = tick.pack_into
        self._tick_bytes = tick.size
        self._buf = bytearray(batch * tick.size)
        self._off = 0
        self._closed = False

    def add(self, rec_m: TickRecord, rec_s: TickRecord,
            contact: dict[str, float] | None = None, scheme_m: list[float] | None = None,
            scheme_s: list[float] | None = None) -> None:
        """Queue one tick; ``contact`` holds the slave's ``contact_keys`` values, if any,
        ``scheme_m``/``scheme_s`` each side's ``scheme_keys`` diagnostics (empty: none).

        Each record packs as k, q, qd, tau_ext, tau_cmd, e, q_d, qd_d, qdd_d, r, rhat,
        replica, n, n_replica, sample_k, theta_hat (the inverse is ``record_from_row``).
        Both writers get the whole batch and each reads its side's part of every tick.
        """
        a, b = rec_m, rec_s
        extra = () if contact is None else [contact[key] for key in self._contact_keys]
        self._pack(self._buf, self._off,
                   a.k, *a.q, *a.qd, *a.tau_ext, *a.tau_cmd, *a.e, *a.q_d, *a.qd_d, *a.qdd_d,
                   *a.r, *a.rhat, *a.replica, a.n, a.n_replica, a.sample_k, *a.theta_hat,
                   b.k, *b.q, *b.qd, *b.tau_ext, *b.tau_cmd, *b.e, *b.q_d, *b.qd_d, *b.qdd_d,
                   *b.r, *b.rhat, *b.replica, b.n, b.n_replica, b.sample_k, *b.theta_hat,
                   *extra, *(scheme_m or ()), *(scheme_s or ()))
        self._off += self._tick_bytes
        if self._off >= len(self._buf):
            self._ship()

    def _ship(self) -> None:
        """Send the queued ticks to both writers (copied into the pipes: the buffer is
        reused)."""
        for pipe in self._send.values():
            pipe.send_bytes(self._buf, 0, self._off)
        self._off = 0

    def event(self, role: str, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        """Log a rare message on ``/<role>/<topic>`` (a schema of ``EVENT_SCHEMAS``), in
        order after the ticks queued so far."""
        if self._off:
            self._ship()
        pipe = self._send[role]
        pipe.send_bytes(EVENT_MARK)
        pipe.send_bytes(json.dumps([topic, t_ns, msg]).encode())

    def close(self, timeout: float = 60.0) -> None:
        """Ship what is left, tell the writers to finish, wait for complete files."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._off:
                self._ship()
            for pipe in self._send.values():
                pipe.send_bytes(b"")
        finally:
            for pipe in self._send.values():
                pipe.close()
            for proc in self._procs:
                proc.join(timeout)
            for proc in self._procs:
                if proc.is_alive():  # pragma: no cover - writer stuck
                    proc.terminate()
                    raise RuntimeError(f"lock-step log writer {proc.name} did not finish "
                                       "in time")
                if proc.exitcode not in (0, None):
                    raise RuntimeError(f"lock-step log writer {proc.name} failed "
                                       f"(exit {proc.exitcode})")
