"""Logging for the lock-step engine: TickRecords packed into shared memory for two writers.

A lock-step run produces ~90k log messages in well under a second. Building the JSON
messages and the MCAP records costs more than the simulation itself, so the engine
only packs each tick's two ``TickRecord``s as 2 x 29 float64 values (one
``struct.pack_into`` per record, :func:`_pack_record`, ~1.1 us per tick for both;
extending an ``array`` with the same values cost ~3.5 us, pickling the records ~16 us,
marshalling them as tuples more than the array because holding a batch of records alive
slows the engine's allocations) into a buffer of its own. Every ``batch`` ticks it
copies the batch into a ring of shared memory and tells each of two writer processes,
one per side, where it is (16 bytes over a pipe; sending the batches themselves through
the pipes copied each twice, ~8 ms of a paper-sim run). Each writer copies the batch
out, releases its slot of the ring, rebuilds its side's records, expands them into the
normal per-topic messages with the same ``NodeLogger`` the real-time programs use and
writes ``<role>.mcap`` (the slave's with the ``/slave/contact`` diagnostics when its
environment reports contact). If the engine dies, the writers see end-of-file on their
pipes, finish their files and exit.

The writers are fresh interpreters that serve run after run, not forks of the engine
(why: :class:`_Writers`).

Why two: the writers' Python was the run's bottleneck with one writer. Each writes its
file in its own thread (:class:`common.logs.mcap_log.InlineMcapLog`): 0.12-0.15 s of CPU
per side for paper-sim's 15 s, ~2.6 us per message of which zstd is ~0.6 us, where
``McapLog``'s queue and parsing writer thread cost ~4.5 us; the topic loggers they use
(``common.logs.topics``, ``foxglove_log``) are compiled with the engine. On two CPUs
both writers share the second one for about as long as the engine runs, so a busy
moment there makes them fall behind: the engine then waits for a free slot of the ring
or, at the end, for their last chunks (:attr:`LockstepLogSink.waited_s`).

Where they run: on a machine with two CPUs or more the engine keeps the CPU it runs on
(:func:`split_cpus`, pinned by ``common.lockstep.run_lockstep`` for the run) and the
writers run on the others, at nice 5. Left to the scheduler, a writer woken by a batch
often took the engine's CPU for a moment (``teleop bench sim`` with logging on, 2 vCPUs,
when this was added: 31-34 us/tick unpinned, 27-28 pinned).
"""
from __future__ import annotations

import atexit
import contextlib
import json
import mmap
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import time
from array import array
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Final

from common.compiled import tree_env
from common.control.node import TickRecord

ROLES = ("master", "slave")
_STAT_PROCESSOR = 36  # /proc/thread-self/stat: "processor" (field 39), counted after the
# ")" that ends the thread's name
EVENT_MARK = b"E"  # one byte: never a batch of ticks; the next message is an event
#: then JSON: the layout of the packed ticks (before the first batch); with the JSON of
#: seven numbers always longer than a batch's note (``BATCH``, 16 bytes)
LAYOUT_MARK = b"layout"
ROW = 29  # floats per TickRecord of a 2-joint node
ROW_STRUCT = struct.Struct(f"={ROW}d")  # one packed record
ROW_BYTES: Final = ROW_STRUCT.size
WRITER_MODULE = "common.logs.lockstep_writer"  # run as ``python -m``: a writer process
RING_BYTES = 4 << 20  # the shared ring of packed ticks
RING_DATA = 4096  # its first page: each writer's release counter (``RELEASED``)
RING_SLOTS = 8  # at most: batches in flight (~45 ms of the engine at 250 ticks each)
RELEASED = struct.Struct("=Q")  # batches of this run a writer has copied out of the ring
BATCH = struct.Struct("=QQ")  # a batch's (start, size) in the ring, in bytes
#: the writers' MCAP chunks: the last one is compressed after the engine's last tick, while
#: the run waits (a paper-sim slave log's last 1 MB chunk took ~2.5 ms; with 256 kB chunks
#: the wait is 1.6-2.4 ms instead of 4.2-5.3, the files 0.05 % larger, review as fast)
CHUNK_BYTES = 256 << 10


def record_from_row(v: list[float]) -> TickRecord:
    """A 2-joint TickRecord from the ROW numbers :meth:`LockstepLogSink.add` packs."""
    return TickRecord(int(v[0]), v[1:3], v[3:5], v[5:7], v[7:9], v[9:11], v[11:13],
                      v[13:15], v[15:17], v[17:19], v[19:21], v[21:23], int(v[23]),
                      int(v[24]), int(v[25]), v[26:29])


def _pack_record(pack: Callable[..., None], buf: bytearray, off: int, rec: TickRecord) -> None:
    """Pack a 2-joint TickRecord as ROW float64 values at ``off`` of ``buf``: k, q, qd,
    tau_ext, tau_cmd, e, q_d, qd_d, qdd_d, r, rhat, replica, n, n_replica, sample_k,
    theta_hat (the inverse is :func:`record_from_row`).

    The arguments are spelled out: a call built from the lists with ``*`` builds and frees
    an argument list and tuple. The vectors are typed ``list[Any]`` here so that the
    compiled build passes their float objects on as they are (as ``list[float]`` it
    unboxes each value to a C double and boxes it again for the call)."""
    q: list[Any] = rec.q
    qd: list[Any] = rec.qd
    te: list[Any] = rec.tau_ext
    tc: list[Any] = rec.tau_cmd
    e: list[Any] = rec.e
    qdes: list[Any] = rec.q_d
    qdes_d: list[Any] = rec.qd_d
    qdes_dd: list[Any] = rec.qdd_d
    r: list[Any] = rec.r
    rh: list[Any] = rec.rhat
    rep: list[Any] = rec.replica
    th: list[Any] = rec.theta_hat
    pack(buf, off, rec.k, q[0], q[1], qd[0], qd[1], te[0], te[1], tc[0], tc[1], e[0], e[1],
         qdes[0], qdes[1], qdes_d[0], qdes_d[1], qdes_dd[0], qdes_dd[1], r[0], r[1], rh[0],
         rh[1], rep[0], rep[1], rec.n, rec.n_replica, rec.sample_k, th[0], th[1], th[2])


def row_length(n_joints: int, n_params: int) -> int:
    """Floats per packed TickRecord of ``n_joints`` joints and ``n_params`` parameters: k,
    eleven vectors of n, n, n_replica, sample_k, theta_hat (:data:`ROW` for the planar arm)."""
    return 1 + 11 * n_joints + 3 + n_params


def record_from_row_n(v: list[float], n_joints: int, n_params: int) -> TickRecord:
    """A TickRecord of ``n_joints`` joints from the numbers :func:`_pack_record_n` packs."""
    n = n_joints
    vec = [v[1 + i * n:1 + (i + 1) * n] for i in range(11)]
    at = 1 + 11 * n
    return TickRecord(int(v[0]), vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6],
                      vec[7], vec[8], vec[9], vec[10], int(v[at]), int(v[at + 1]),
                      int(v[at + 2]), v[at + 3:at + 3 + n_params])


def _pack_record_n(pack: Callable[..., None], buf: bytearray, off: int,
                   rec: TickRecord) -> None:
    """Pack a TickRecord of any joint count in the order of :func:`_pack_record`."""
    pack(buf, off, rec.k, *rec.q, *rec.qd, *rec.tau_ext, *rec.tau_cmd, *rec.e, *rec.q_d,
         *rec.qd_d, *rec.qdd_d, *rec.r, *rec.rhat, *rec.replica, rec.n, rec.n_replica,
         rec.sample_k, *rec.theta_hat)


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


def serve(cmd_fd: int, back_fd: int, ring_fd: int, ring_bytes: int, index: int) -> None:
    """A writer process's main loop (:mod:`common.logs.lockstep_writer`): one file per run.

    Each run on ``cmd_fd`` is a JSON header (the keyword arguments of :func:`_write_run`),
    then its batches (where in the shared ring: ``BATCH``) and events, then an empty
    message. On ``back_fd`` the writer says ``b"r"`` once the file is open and ``b"d"``
    once it is complete; the fsync follows while the engine goes on. ``index``: which
    release counter of the ring is this writer's. End of file on ``cmd_fd`` (the engine's
    process is gone) ends the process, after finishing an open file. Ctrl-C is left to
    the engine, whose ``close`` finishes the run."""
    import signal

    from common.logs.mcap_log import fsync_path

    with contextlib.suppress(ValueError, OSError):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(5)  # as the real-time writer: the engine comes first
    conn, back = Connection(cmd_fd, writable=False), Connection(back_fd, readable=False)
    ring = mmap.mmap(ring_fd, ring_bytes)
    try:
        while True:
            try:
                header = conn.recv_bytes()
            except EOFError:
                return
            path = _write_run(conn, back, ring, index, **json.loads(header))
            with contextlib.suppress(OSError):  # the engine may be gone
                back.send_bytes(b"d")
            fsync_path(path)
    finally:
        conn.close()
        back.close()
        ring.close()


def _write_run(conn: Any, back: Any, ring: mmap.mmap, index: int, out_dir: str, role: str,
               metadata: dict[str, str], dt: float,
               contact_keys: list[str], scheme_keys: list[str],
               cpus: list[int] | None) -> Path:
    """One side's records of one run's packed ticks into ``<out_dir>/<role>.mcap``.

    Before the first batch the engine sends the layout (``LAYOUT_MARK`` and a JSON list):
    stride, record offset, contact offset, scheme offset, scheme length in floats of each
    packed tick (:meth:`LockstepLogSink.add`), then the record's joint count and parameter
    count, and the offset of the tick's true time in ns (-1 or absent: none, the tick is at
    ``k dt``; emulated clocks: each side's ticks fall at its own clock's times).
    ``contact_keys`` is empty on the master; ``cpus``: where to run (None: anywhere).
    Each batch is copied out of the ring and released (its counter,
    ``RELEASED``) before its messages are written. The arm's poses: the planar
    ``PoseLogger`` unless the run's scenario (its ``scenario_toml`` metadata) has an
    ``[arm]`` table (:mod:`common.logs.arm_log`)."""
    from common.logs.arm_log import arm_table_of, make_pose_logger  # Foxglove 3D, 50 Hz
    from common.logs.contact_log import ContactLog
    from common.logs.mcap_log import InlineMcapLog
    from common.logs.topics import EVENT_SCHEMAS, OPERATOR_SCHEMAS, NodeLogger, SchemeLogger

    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, set(cpus))
    log = InlineMcapLog(Path(out_dir) / f"{role}.mcap", metadata=metadata,
                        chunk_size=CHUNK_BYTES)
    back.send_bytes(b"r")
    node_log = NodeLogger(log, role)
    pose_log = make_pose_logger(log, role, arm_table_of(metadata.get("scenario_toml")))
    contact = ContactLog(log) if contact_keys else None
    scheme = SchemeLogger(log, role, tuple(scheme_keys)) if scheme_keys else None
    stride = at_rec = at_contact = at_scheme = n_scheme = 0
    n_joints, n_params = 2, 3
    at_time = -1
    end_rec = end_contact = 0
    event_channels: dict[str, int] = {}
    released = 0
    try:
        while True:
            try:
                data = conn.recv_bytes()
            except EOFError:
                break
            if not data:
                break
            if len(data) > BATCH.size and data.startswith(LAYOUT_MARK):  # the packed ticks
                layout = json.loads(data[len(LAYOUT_MARK):])
                stride, at_rec, at_contact, at_scheme, n_scheme, n_joints, n_params = \
                    layout[:7]
                at_time = layout[7] if len(layout) > 7 else -1
                end_rec = at_rec + row_length(n_joints, n_params)
                end_contact = at_contact + len(contact_keys)
                continue
            if data == EVENT_MARK:  # a rare event follows: (topic, t_ns, message), pickled
                topic, t_ns, msg = pickle.loads(conn.recv_bytes())
                if topic not in event_channels:  # "/operator/...": an absolute name
                    schema = OPERATOR_SCHEMAS[topic] if topic[0] == "/" else EVENT_SCHEMAS[topic]
                    name = topic if topic[0] == "/" else f"/{role}/{topic}"
                    event_channels[topic] = log.channel(name, str(schema["title"]), schema)
                log.write(event_channels[topic], t_ns, msg)
                continue
            start, size = BATCH.unpack(data)
            values = array("d")
            values.frombytes(ring[start:start + size])
            released += 1
            RELEASED.pack_into(ring, index * RELEASED.size, released)
            flat = values.tolist()
            planar = n_joints == 2 and n_params == 3
            for i in range(0, len(flat), stride):
                row = flat[i + at_rec:i + end_rec]
                rec = record_from_row(row) if planar else \
                    record_from_row_n(row, n_joints, n_params)
                k = rec.k
                if at_time < 0:
                    t_ns = int(round(k * dt * 1e9))
                    t = k * dt
                else:  # the tick's own true time (emulated clocks)
                    t_ns = int(flat[i + at_time])
                    t = t_ns * 1e-9
                node_log.write(rec, t, t_ns)
                pose_log.write(t_ns, rec.q, rec.qd, rec.tau_cmd)
                if contact is not None:
                    values_c = flat[i + at_contact:i + end_contact]
                    contact.write(k, t, t_ns, dict(zip(contact_keys, values_c, strict=True)))
                if scheme is not None:
                    scheme.write(k, t, t_ns, flat[i + at_scheme:i + at_scheme + n_scheme])
    finally:
        closer = getattr(pose_log, "close", None)
        if closer is not None:
            closer()
        log.close(sync=False)
    return log.path


class _Writer:
    """A writer process (:func:`serve`) and its two pipes: commands and batches to it,
    its ``r``/``d`` replies back."""

    def __init__(self, role: str, index: int, ring_fd: int) -> None:
        self.role = role
        self.index = index
        self.name = f"lockstep-log-{role}"
        cmd_r, cmd_w = os.pipe()
        back_r, back_w = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", WRITER_MODULE, str(cmd_r), str(back_w), str(ring_fd),
                 str(RING_BYTES), str(index)],
                pass_fds=(cmd_r, back_w, ring_fd), stdin=subprocess.DEVNULL, env=tree_env())
        except BaseException:
            os.close(cmd_w)
            os.close(back_r)
            raise
        finally:
            os.close(cmd_r)
            os.close(back_w)
        self.send = Connection(cmd_w, readable=False)
        self.back = Connection(back_r, writable=False)

    def reply(self, timeout: float) -> bytes | None:
        """The writer's next message; b"" if it ended (its pipe closed), None if it said
        nothing within ``timeout`` seconds."""
        try:
            if not self.back.poll(max(0.0, timeout)):
                return None
            return self.back.recv_bytes()
        except (EOFError, OSError):
            return b""

    def stop(self, timeout: float) -> None:
        """Close the pipes (the writer finishes its file and exits); wait up to
        ``timeout`` seconds, then stop it."""
        for conn in (self.send, self.back):
            with contextlib.suppress(OSError):
                conn.close()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(1.0)


class _Writers:
    """The two writer processes of a lock-step run and the ring of shared memory they
    read the packed ticks from; they serve run after run.

    Fresh interpreters, not forks of the engine: a forked child shares the engine's memory
    pages, and the engine's first write to each of them afterwards faults and copies it
    (~3000 faults in a paper-sim run; 15-40 ms of a ~0.3 s run without logging when a
    sleeping fork was beside it). Starting them costs ~0.1 s of imports, once per engine
    process (:func:`start_writers`). The ring: the engine copies each batch into it
    and sends each writer 16 bytes; through the pipes, each batch was copied twice (~70 us
    per copy, ~8 ms of a paper-sim run)."""

    def __init__(self) -> None:
        make_fd = getattr(os, "memfd_create", None)
        if make_fd is not None:
            self.ring_fd = make_fd("lockstep-log-ring")
        else:  # pragma: no cover - not Linux: an unlinked temporary file
            fd, name = tempfile.mkstemp(prefix="lockstep-log-ring-")
            os.unlink(name)
            self.ring_fd = fd
        os.ftruncate(self.ring_fd, RING_BYTES)
        self.ring = mmap.mmap(self.ring_fd, RING_BYTES)
        self.busy = False
        self.pair: list[_Writer] = []
        try:
            for index, role in enumerate(ROLES):
                self.pair.append(_Writer(role, index, self.ring_fd))
        except BaseException:
            self.stop(1.0)
            raise

    def alive(self) -> bool:
        """Whether both writer processes still run."""
        return all(w.proc.poll() is None for w in self.pair)

    def released(self, writer: _Writer) -> int:
        """How many batches of this run ``writer`` has copied out of the ring."""
        return int(RELEASED.unpack_from(self.ring, writer.index * RELEASED.size)[0])

    def fail(self, writer: _Writer, what: str) -> RuntimeError:
        """Drop these writers (they are stopped) and describe what went wrong."""
        if _WRITERS.get(os.getpid()) is self:
            del _WRITERS[os.getpid()]
        self.stop(5.0)
        return RuntimeError(f"lock-step log writer {writer.name} {what} "
                            f"(exit {writer.proc.returncode})")

    def stop(self, timeout: float) -> None:
        """Stop both writers (each finishes its open file) and release the ring."""
        for writer in self.pair:
            writer.stop(timeout)
        self.ring.close()
        with contextlib.suppress(OSError):
            os.close(self.ring_fd)


#: the writers of each engine process, by pid (a forked child must not use its parent's)
_WRITERS: dict[int, _Writers] = {}


def start_writers() -> _Writers:
    """This process's writers, started now if there are none (or one died), so that
    their start-up overlaps the engine's own (``run_lockstep`` calls it first)."""
    pid = os.getpid()
    writers = _WRITERS.get(pid)
    if writers is not None and (writers.busy or writers.alive()):
        return writers
    if writers is None:
        atexit.register(_stop_writers)
    else:
        writers.stop(1.0)
    writers = _WRITERS[pid] = _Writers()
    return writers


def _take_writers() -> _Writers:
    """This process's idle writers for a run (a busy pair stays with the sink that has
    it, and another one starts)."""
    writers = start_writers()
    if writers.busy:
        writers = _WRITERS[os.getpid()] = _Writers()
    writers.busy = True
    return writers


def _stop_writers() -> None:
    """At exit: let this process's writers finish (their fsync) and exit."""
    writers = _WRITERS.pop(os.getpid(), None)
    if writers is not None:
        writers.stop(10.0)


class LockstepLogSink:
    """Collects both sides' TickRecords and streams them to one writer process per side."""

    def __init__(self, out_dir: Path, metadata: dict[str, dict[str, str]], dt: float,
                 contact_keys: tuple[str, ...] = (), batch: int = 250,
                 scheme_keys: dict[str, tuple[str, ...]] | None = None,
                 writer_cpus: set[int] | None = None, timeout: float = 60.0,
                 true_times: bool = False) -> None:
        self._times = 2 if true_times else 0  # each side's tick's true time, last
        self._keys = {role: tuple((scheme_keys or {}).get(role, ())) for role in ROLES}
        self._batch = batch
        self._contact_keys = contact_keys
        self._layout_sent = False
        self._planar = True
        self._row_bytes = ROW_BYTES
        self._pack_row: Callable[..., None] = ROW_STRUCT.pack_into
        self._pack_tail: Callable[..., None] | None = None
        self._tick_bytes = self._slot_bytes = self._slots = 0
        self._layouts: dict[str, list[int]] = {}
        self._buf = bytearray()
        self._set_layout(2, 3)  # the planar arm's, until the first tick says otherwise
        self._timeout = timeout
        self._writers = _take_writers()
        self._closed = False
        ring = self._ring = self._writers.ring
        for w in self._writers.pair:
            RELEASED.pack_into(ring, w.index * RELEASED.size, 0)
        self._send = {w.role: w.send for w in self._writers.pair}
        self._shipped = 0  # batches sent this run
        #: how long the engine waited for the writers: for a free slot of the ring, and in
        #: ``close`` for the files to be complete (the writers were the bottleneck if large)
        self.waited_s = 0.0
        self._slot = RING_DATA  # where in the ring the next batch goes
        self._off = 0
        for w in self._writers.pair:
            role = w.role
            job = {"out_dir": str(out_dir), "role": role, "metadata": metadata[role],
                   "dt": dt,
                   "contact_keys": list(contact_keys) if role == "slave" else [],
                   "scheme_keys": list(self._keys[role]),
                   "cpus": None if writer_cpus is None else sorted(writer_cpus)}
            w.send.send_bytes(json.dumps(job).encode())
        deadline = time.monotonic() + timeout
        for w in self._writers.pair:  # the files are open: nothing shipped waits for imports
            said = w.reply(deadline - time.monotonic())
            if said != b"r":
                self._closed = True
                raise self._writers.fail(w, "did not start in time" if said is None
                                         else "failed")

    def _set_layout(self, n_joints: int, n_params: int) -> None:
        """Size the packed ticks for records of ``n_joints`` joints and ``n_params``
        parameters (both sides the same arm): before anything is packed."""
        keys, n_contact = self._keys, len(self._contact_keys)
        row = row_length(n_joints, n_params)
        base = 2 * row + n_contact  # then the master's scheme values, the slave's
        # then, with true times, the master's tick's and the slave's
        at_time = base + len(keys["master"]) + len(keys["slave"])
        stride = at_time + self._times
        self._layouts = {
            "master": [stride, 0, base, base, len(keys["master"]), n_joints, n_params],
            "slave": [stride, row, 2 * row, base + len(keys["master"]), len(keys["slave"]),
                      n_joints, n_params]}
        if self._times:
            self._layouts["master"].append(at_time)
            self._layouts["slave"].append(at_time + 1)
        self._planar = n_joints == 2 and n_params == 3
        row_struct = ROW_STRUCT if self._planar else struct.Struct(f"={row}d")
        self._pack_row = row_struct.pack_into
        self._row_bytes = row_struct.size
        tick = struct.Struct(f"={stride}d")  # as array("d")
        tail = stride - 2 * row  # the contact and scheme values (and the true times)
        self._pack_tail = struct.Struct(f"={tail}d").pack_into if tail else None
        self._tick_bytes = tick.size
        space = RING_BYTES - RING_DATA
        self._slot_bytes = min(max(1, self._batch), space // 2 // tick.size) * tick.size
        if not self._slot_bytes:  # two slots at least: one filling, one being read
            raise ValueError(f"a tick of {stride} values does not fit the log's ring")
        self._slots = min(RING_SLOTS, space // self._slot_bytes)
        self._buf = bytearray(self._slot_bytes)  # the open batch

    def _send_layout(self, rec_m: TickRecord, rec_s: TickRecord) -> None:
        """At the first tick: the layout for its records' sizes, to both writers."""
        n_joints, n_params = len(rec_m.q), len(rec_m.theta_hat)
        if (len(rec_s.q), len(rec_s.theta_hat)) != (n_joints, n_params):
            raise ValueError(f"the master's records have {n_joints} joints and {n_params} "
                             f"parameters, the slave's {len(rec_s.q)} and "
                             f"{len(rec_s.theta_hat)}: both sides must run the same arm")
        if (n_joints, n_params) != (2, 3):
            self._set_layout(n_joints, n_params)
        for w in self._writers.pair:
            self._post(w.role, LAYOUT_MARK + json.dumps(self._layouts[w.role]).encode())
        self._layout_sent = True

    def _post(self, role: str, data: bytes) -> None:
        """Send ``data`` to ``role``'s writer; a writer that is gone (a broken pipe) stops
        the run with the one-line error that names it, as a full ring does."""
        try:
            self._send[role].send_bytes(data)
        except OSError:
            self._closed = True
            writer = next(w for w in self._writers.pair if w.role == role)
            raise self._writers.fail(writer, "stopped reading the ticks") from None

    def add(self, rec_m: TickRecord, rec_s: TickRecord,
            contact: dict[str, float] | None = None, scheme_m: list[float] | None = None,
            scheme_s: list[float] | None = None, t_m_ns: int = 0, t_s_ns: int = 0) -> None:
        """Queue one tick; ``contact`` holds the slave's ``contact_keys`` values, if any,
        ``scheme_m``/``scheme_s`` each side's ``scheme_keys`` diagnostics (empty: none),
        ``t_m_ns``/``t_s_ns`` each side's tick's true time (a sink with ``true_times``
        only).

        Each record packs as :func:`_pack_record` says (the inverse is ``record_from_row``),
        the master's, then the slave's, then the contact and scheme values. Both writers
        get the whole batch and each reads its side's part of every tick.
        """
        if not self._layout_sent:
            self._send_layout(rec_m, rec_s)
        buf, off, pack = self._buf, self._off, self._pack_row
        if self._planar:
            _pack_record(pack, buf, off, rec_m)
            _pack_record(pack, buf, off + ROW_BYTES, rec_s)
        else:
            _pack_record_n(pack, buf, off, rec_m)
            _pack_record_n(pack, buf, off + self._row_bytes, rec_s)
        if self._pack_tail is not None:
            extra = [] if contact is None else [contact[key] for key in self._contact_keys]
            if self._times:
                self._pack_tail(buf, off + 2 * self._row_bytes, *extra, *(scheme_m or ()),
                                *(scheme_s or ()), float(t_m_ns), float(t_s_ns))
            else:
                self._pack_tail(buf, off + 2 * self._row_bytes, *extra, *(scheme_m or ()),
                                *(scheme_s or ()))
        self._off = off + self._tick_bytes
        if self._off >= self._slot_bytes:
            self._ship()

    def _ship(self) -> None:
        """Copy the open batch into its slot of the ring, once both writers have copied
        out the batch that was there, and tell them where it is. (The engine packs into
        a buffer of its own: packing straight into the ring, each tick's first write to
        a line the writers had read cost a transfer between the CPUs.)"""
        start, size = self._slot, self._off
        self._wait_released(self._shipped - self._slots + 1)
        self._ring[start:start + size] = memoryview(self._buf)[:size]
        note = BATCH.pack(start, size)
        for role in self._send:
            self._post(role, note)
        self._shipped += 1
        self._slot = RING_DATA + self._shipped % self._slots * self._slot_bytes
        self._off = 0

    def _wait_released(self, batches: int) -> None:
        """Wait until both writers have copied out ``batches`` batches of this run (the
        time waited adds to ``waited_s``)."""
        writers = self._writers
        deadline = t_wait = 0.0
        for w in writers.pair:
            while writers.released(w) < batches:
                if not deadline:
                    t_wait = time.perf_counter()
                    deadline = time.monotonic() + self._timeout
                if w.proc.poll() is not None or time.monotonic() > deadline:
                    self._closed = True
                    raise writers.fail(w, "stopped reading the ticks")
                time.sleep(2e-4)
        if t_wait:
            self.waited_s += time.perf_counter() - t_wait

    def event(self, role: str, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        """Log a rare message on ``/<role>/<topic>`` (a schema of ``EVENT_SCHEMAS``), in
        order after the ticks queued so far."""
        if self._off:
            self._ship()
        self._post(role, EVENT_MARK)
        # pickled, not JSON: the run's closing summary holds a delay per tick (15k for
        # paper-sim), which json.dumps took ~0.8 ms to write (pickle 0.14), while the run waits
        self._post(role, pickle.dumps((topic, t_ns, msg), pickle.HIGHEST_PROTOCOL))

    def close(self) -> None:
        """Ship what is left, tell the writers to finish, wait (up to the sink's
        ``timeout``) until both files are complete (not for the writers' fsync: see
        :func:`serve`)."""
        if self._closed:
            return
        self._closed = True
        writers = self._writers
        try:
            if self._off:
                self._ship()
            for pipe in self._send.values():
                pipe.send_bytes(b"")
        finally:
            t_wait = time.perf_counter()
            deadline = time.monotonic() + self._timeout
            said = [w.reply(deadline - time.monotonic()) for w in writers.pair]
            self.waited_s += time.perf_counter() - t_wait
            for w, word in zip(writers.pair, said, strict=True):
                if word != b"d":
                    raise writers.fail(w, "did not finish in time" if word is None
                                       else "failed")
            writers.busy = False
