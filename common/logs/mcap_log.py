"""MCAP logging that stays off the control loop.

Every program writes one MCAP file: JSON messages (``json`` message encoding) with
``jsonschema`` schemas, so Foxglove can plot every field. The caller of
:meth:`McapLog.write` is a 1 kHz control loop, or a lock-step simulation that logs
~100k messages in about a second, so the caller only does what cannot be moved:

1. ``orjson.dumps`` of the message (~0.3-0.6 us),
2. packing the 31-byte MCAP Message record header in front of it and appending the
   bytes to a ``collections.deque`` (atomic in CPython: no lock on the hot path).

Everything else (chunking, message indexes, zstd compression, summary, file I/O)
runs elsewhere, in :class:`_FileWriter`. It copies runs of message records into the
chunk verbatim and only unpacks channel id and log time for the message index:
~0.9 us per message including compression, where ``mcap.writer.Writer.add_message``
measured ~6.7 us (it builds a dataclass and serializes field by field in Python).
Non-message records are serialized with ``mcap.records``; the files read back with
the mcap library's indexed reader (tests check every index against the data).

Two backends implement the same interface:

``"process"`` (default)
    A sender thread in the caller's process wakes every 0.1 s, joins the queued
    records into one ``bytes`` and writes it to a pipe; a child Python process
    (started with ``subprocess``; it loads only this file, not the package) runs the
    writer. The child has its own interpreter and GIL, so on the 2-core machines the
    writer's pure-Python work runs beside the caller instead of taking turns with it.
    The caller's process only pays for the deque and ~0.05 us/message of sender work.
``"thread"``
    The same queue, but the background thread runs the writer in the caller's
    process. zstd and ``write()`` release the GIL, but record parsing holds it, so
    that work takes turns with the caller's Python code, and each 0.1 s batch holds
    the GIL for a moment (jitter for a real-time loop).

A process whose only job is one file, and which writes in log-time order (the lock-step
writers), uses :class:`InlineMcapLog` instead: the same files, written in its own thread
with no queue and no parsing (~1.7 us per message with zstd, ~1.8 us less than McapLog).

Measured with :func:`bench_logging` on the 2-vCPU development machine (shared with
other jobs; a loop doing ~12 us of Python work per message, like a lock-step tick
logging ~3 topics), extra cost per message:

=========  ====================  ===================  ==========================
backend    caller process CPU    caller wall (quiet)  writer
=========  ====================  ===================  ==========================
process    0.9-1.0 us            0.4-1.2 us           ~1-1.9 us CPU, other core
thread     1.1-1.6 us            1.2-1.7 us           included (holds the GIL)
=========  ====================  ===================  ==========================

A tight loop of bare ``write`` calls costs ~0.7 us either way. With
``mcap.writer.Writer`` as the writer the thread backend cost 3.5-4 us per message.
The process backend is the default: it is the cheaper for the caller and keeps all
file work, and the GIL holds that come with it, out of the control loop's process;
the thread backend is the automatic fallback when a child process cannot be started.
Run ``python -m common.logs.mcap_log`` to repeat the measurement. Nothing was dropped at
~250k messages/s (2.5x the lock-step rate); a tight loop of bare ``write`` calls
(>1M/s) overflows the bounded queue and drops.

Log-time order: the file stores messages in log-time order (every message's log time
>= the previous one's in file order, what streaming readers and ``mcap doctor
--strict-message-order`` expect), although callers write some topics late (a real-time
loop logs a message at its arrival time during the next tick). The writer holds each
message back until one ``REORDER_HORIZON_NS`` (0.2 s) newer has arrived, or for
``HOLD_MAX_S`` (1 s) of wall time, and writes the held messages sorted by log time
(arrival order among equal times). A message older than what is already written gets
the newest written log time (its publish time keeps the original) and is counted in a
``log_order`` metadata record. This costs the writer ~0.2 us per message (0.6 -> 0.8
us in a micro-benchmark with every tenth message late), none of it in the caller.

Durability:

- the sender ships queued records at least every 0.1 s; the writer ends a chunk and
  flushes the file at least every 0.5 s (``flush_interval``) with the messages older
  than the reorder horizon, so a SIGKILL of the program together with its writer loses
  at most ~0.8 s of messages, and every completed chunk is on disk (measured before
  the reorder window: 0.2-0.4 s);
- if only the program dies (SIGKILL, an unhandled SIGTERM/SIGHUP, a crash), the
  child sees EOF on the pipe (or that its parent changed) and finishes the file:
  summary, indexes and footer are written, and only the last <= 0.1 s of queued
  messages is lost;
- ``close()`` (idempotent; also via the context manager and an ``atexit`` hook)
  drains the queue and waits for the child to finish the file, so normal exit,
  Ctrl-C and SIGTERM handled by the caller leave a complete indexed file. The child
  ignores SIGINT (Ctrl-C reaches the whole process group; the parent decides), and on
  SIGTERM/SIGHUP keeps reading for at most 2 s before it finishes the file, so it
  never outlives its job.

Back-pressure: the queue is bounded (``max_queue`` records, ~2 s of lock-step logging
by default). If the writer cannot keep up, new messages are dropped and counted in
``stats["dropped"]``; the caller never blocks. Messages on a channel id that was never
returned by :meth:`McapLog.channel` are dropped by the writer.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import logging
import os
import select
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib
from array import array
from bisect import bisect_right
from collections import deque
from collections.abc import Mapping
from operator import itemgetter
from pathlib import Path
from typing import IO, Any

import orjson
import zstandard
from mcap import __version__ as _MCAP_VERSION
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["McapLog", "InlineMcapLog", "bench_logging", "LIBRARY", "DEFAULT_BACKEND"]

_log = logging.getLogger(__name__)

#: Library string written into the MCAP header.
# mcap.writer's LIBRARY_IDENTIFIER, without importing mcap.writer (its version lookup
# through importlib.metadata costs each writer process ~40 ms of start-up)
LIBRARY = f"teleop-testbed common.logs.mcap_log 1; mcap-python/{_MCAP_VERSION}"
#: Backend used when ``McapLog(backend=None)``; see the module docstring for why.
DEFAULT_BACKEND = "process"

#: Seconds between shipments of queued records from the caller's process.
SEND_INTERVAL_S = 0.1
#: Seconds between chunk ends + file flushes in the writer.
FLUSH_INTERVAL_S = 0.5
#: Uncompressed chunk size limit (a chunk also ends every FLUSH_INTERVAL_S).
CHUNK_SIZE = 1 << 20
#: zstd level of the chunks. On a paper-sim log level 1 compressed 11.3 MB of messages in
#: 0.025 s to 2.8 MB; level 3 took 0.051 s for 3.2 MB (the writer is the lock-step run's
#: bottleneck with logging on, so the faster level, which is also the smaller here).
ZSTD_LEVEL = 1
#: Log-time horizon of the writer's reorder window: a message is held until one
#: ``REORDER_HORIZON_NS`` newer has arrived, so that chunks are written in log-time order.
REORDER_HORIZON_NS = 200_000_000
#: Wall-clock seconds after which a held message is written even if no message
#: ``REORDER_HORIZON_NS`` newer has arrived (log time stopped, or runs slower than wall time).
HOLD_MAX_S = 1.0
#: Grace period of the child writer after SIGTERM/SIGHUP before it finishes the file.
TERM_GRACE_S = 2.0

# Wire format between the caller and the writer. A message travels as a complete MCAP
# Message record (opcode, record length, channel id, sequence, log time, publish time,
# data), so the writer copies runs of them into the chunk verbatim and only reads
# channel id and log time for the message index. Control records (channel
# registration, metadata) use private opcodes that never reach the file.
_MSG = struct.Struct("<BQHIQQ")
_MSG_FIXED = 2 + 4 + 8 + 8
_REC = struct.Struct("<BQ")
_MSG_FIELDS = struct.Struct("<HIQ")
_LOG_TIME = struct.Struct("<Q")
_OP_MESSAGE = int(Opcode.MESSAGE)
_by_time = itemgetter(0)
_OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
_K_CHANNEL = 0xF0
_K_METADATA = 0xF1
_K_ATTACHMENT = 0xF2  # payload: JSON header (name, media_type, log_time), newline, data
_pack = _MSG.pack
_HDR_SIZE = _MSG.size
_dumps = orjson.dumps
_OPT = orjson.OPT_SERIALIZE_NUMPY
_MAGIC = b"\x89MCAP0\r\n"

_PIPE_SIZE = 1 << 20
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


# --------------------------------------------------------------------------------------
# Writer side (runs in the child process or in the background thread)
# --------------------------------------------------------------------------------------


def _record(rec: Any) -> bytes:
    """Serialize one ``mcap.records`` record."""
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class _FileWriter:
    """Writes wire records as a chunked, zstd-compressed, fully indexed MCAP file.

    Non-message records are serialized with ``mcap.records``; messages are copied in
    runs (they already are MCAP Message records), which costs ~0.4 us per message
    instead of ~6 us through ``mcap.writer.Writer.add_message``. The layout matches
    ``mcap.writer.Writer``: Schema/Channel records inside the chunk that first needs
    them, Message Index records after every chunk, and a summary (schemas, channels,
    statistics, chunk indexes, metadata indexes, summary offsets) before the footer.
    """

    def __init__(
        self,
        stream: IO[bytes],
        chunk_size: int = CHUNK_SIZE,
        flush_interval: float = FLUSH_INTERVAL_S,
        reorder_horizon_ns: int = REORDER_HORIZON_NS,
    ) -> None:
        self._out = stream
        self._pos = 0
        self._chunk_size = chunk_size
        self._flush_interval = flush_interval
        self._horizon = int(reorder_horizon_ns)
        self._cctx = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._schemas: dict[tuple[str, bytes], Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._prefix = bytearray()  # Schema/Channel records for the next chunk
        # messages held back for the reorder window: their records in arrival order and
        # (log time, start, end, channel id) of each
        self._held = bytearray()
        self._held_idx: list[tuple[int, int, int, int]] = []
        self._held_sorted = True  # _held_idx is in log-time order
        self._trigger = chunk_size  # size of _held that makes feed() write a chunk
        self._seen_max = -1  # newest log time fed
        self._emitted_max = -1  # newest log time written into a chunk
        self._seen_marks: deque[tuple[float, int]] = deque()  # (flush time, _seen_max)
        self._chunk_indexes: list[bytes] = []  # serialized ChunkIndex records
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._counts: dict[int, int] = {}
        self._t_min: int | None = None
        self._t_max = 0
        self._last_flush = time.monotonic()
        self._dirty = False
        self._finished = False
        self.messages = 0
        self.unknown = 0
        self.clamped = 0
        # the in-order path (write_message): the open chunk's records and its index
        self._open = bytearray()
        self._open_index: dict[int, array[int]] = {}
        self._emit(_MAGIC + _record(Header(profile="", library=LIBRARY)))

    def _emit(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def feed(self, buf: bytes | bytearray, off: int = 0) -> int:
        """Consume complete records from ``buf[off:]``; return the offset of the rest.

        Messages are held back (:meth:`_release`) until they are older than the
        reorder horizon, so chunks are written in log-time order."""
        rec_unpack = _REC.unpack_from
        fields_unpack = _MSG_FIELDS.unpack_from
        held = self._held
        held_append = self._held_idx.append
        channels = self._channels
        limit = self._chunk_size
        trigger = self._trigger
        seen_max = self._seen_max
        n = len(buf)
        run = off  # start of the current run of message records
        base = len(held) - run  # offset in _held of buf[run] once the run is copied
        count = 0
        while off + 9 <= n:
            op, ln = rec_unpack(buf, off)
            end = off + 9 + ln
            if end > n:
                break
            if op == _OP_MESSAGE:
                cid, _seq, t = fields_unpack(buf, off + 9)
                if cid not in channels:  # never registered: drop it
                    held += buf[run:off]
                    run = off = end
                    base = len(held) - run
                    self.unknown += 1
                    continue
                if t < self._emitted_max:
                    # later than the reorder horizon: logged at the newest time already
                    # written (the publish time keeps the original)
                    held += buf[run:off]
                    rec = bytearray(buf[off:end])
                    t = self._emitted_max
                    _LOG_TIME.pack_into(rec, 9 + 2 + 4, t)
                    held += rec
                    run = end
                    base = len(held) - run
                    self.clamped += 1
                if t < seen_max:
                    self._held_sorted = False
                else:
                    seen_max = t
                held_append((t, base + off, base + end, cid))
                count += 1
                if base + end >= trigger:
                    held += buf[run:end]
                    self._seen_max = seen_max
                    self._release(seen_max - self._horizon)
                    if len(self._held) >= 4 * limit:  # a burst within the horizon
                        self._release(None)
                    held = self._held
                    trigger = self._trigger
                    held_append = self._held_idx.append
                    run, base = end, len(held) - end
            else:
                held += buf[run:off]
                if op == _K_CHANNEL:
                    self._add_channel(orjson.loads(buf[off + 9:end]))
                elif op == _K_METADATA:
                    info = orjson.loads(buf[off + 9:end])
                    self._add_metadata(info["name"], info["data"])
                elif op == _K_ATTACHMENT:
                    payload = bytes(buf[off + 9:end])
                    head, data = payload.split(b"\n", 1)
                    info = orjson.loads(head)
                    self._add_attachment(info["name"], info["media_type"], data,
                                         int(info["log_time"]))
                run = end
                base = len(held) - run
            off = end
        held += buf[run:off]
        self._seen_max = seen_max
        if count:
            self._dirty = True
            self.messages += count
        return off

    def write_message(self, cid: int, t: int, payload: bytes) -> None:
        """Append one message at log time ``t`` to the open chunk, in the caller's order.

        The path of a caller that owns the file in one thread and writes in log-time order
        (:class:`InlineMcapLog`): no wire records to parse and no reorder window, ~0.7 us
        per message where :meth:`feed` costs ~1.5 us. A log time older than the newest
        written is clamped to it, as in :meth:`feed`. Do not mix with :meth:`feed`."""
        if cid not in self._channels:
            self.unknown += 1
            return
        publish = t
        if t < self._emitted_max:  # logged at the newest written time; publish time kept
            t = self._emitted_max
            self.clamped += 1
        else:
            self._emitted_max = t
        chunk = self._open
        if not chunk:  # a new chunk starts with the Schema/Channel records not yet written
            chunk += self._prefix
            self._prefix = bytearray()
        idx = self._open_index.get(cid)
        if idx is None:
            idx = self._open_index[cid] = array("Q")
        idx.append(t)
        idx.append(len(chunk))
        chunk += _pack(_OP_MESSAGE, _MSG_FIXED + len(payload), cid, 0, t, publish)
        chunk += payload
        self.messages += 1
        if len(chunk) >= self._chunk_size:
            self._close_open()

    def _close_open(self) -> None:
        """Write the open chunk of :meth:`write_message`, if it holds a message."""
        if self._open_index:
            data, index = bytes(self._open), self._open_index
            self._open, self._open_index = bytearray(), {}
            self._write_chunk(data, index)

    def _add_channel(self, info: dict[str, Any]) -> None:
        # into the open chunk of write_message if there is one (before the messages that
        # need them), else before the next chunk
        records = self._open if self._open else self._prefix
        key = (str(info["schema_name"]), str(info["schema"]).encode())
        schema = self._schemas.get(key)
        if schema is None:
            schema = Schema(id=len(self._schemas) + 1, name=key[0], encoding="jsonschema",
                            data=key[1])
            self._schemas[key] = schema
            records += _record(schema)
        cid = int(info["id"])
        channel = Channel(id=cid, topic=str(info["topic"]), message_encoding="json",
                          metadata={}, schema_id=schema.id)
        self._channels[cid] = channel
        records += _record(channel)

    def _add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = _record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec), name=name))
        self._emit(rec)

    def _add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """An Attachment record (a file carried in the log: ``mcap get attachment``)
        between chunks, indexed in the summary."""
        rec = _record(Attachment(log_time=log_time, create_time=log_time, name=name,
                                 media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._pos, length=len(rec), log_time=log_time, create_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._emit(rec)

    def _release(self, watermark: int | None) -> None:
        """Write the held messages with log time <= ``watermark`` (all if None) as one
        chunk, in log-time order (arrival order among equal times)."""
        entries = self._held_idx
        if not entries:
            return  # keep pending Schema/Channel records for the next chunk
        held = self._held
        if not self._held_sorted:
            entries.sort(key=_by_time)  # stable
        cut = len(entries) if watermark is None else bisect_right(entries, watermark,
                                                                    key=_by_time)
        if cut == 0:  # nothing old enough yet: look again after another quarter chunk
            self._trigger = len(held) + self._chunk_size // 4
            return
        data = self._prefix
        shift = len(data)
        index: dict[int, array[int]] = {}
        if self._held_sorted:  # the released messages are a prefix of _held
            end = entries[cut - 1][2]
            data += held[:end]
            for t, start, _e, cid in entries[:cut]:
                idx = index.get(cid)
                if idx is None:
                    idx = index[cid] = array("Q")
                idx.append(t)
                idx.append(start + shift)
            rest = [(t, a - end, b - end, cid) for t, a, b, cid in entries[cut:]]
            del held[:end]
        else:
            for t, start, stop, cid in entries[:cut]:
                idx = index.get(cid)
                if idx is None:
                    idx = index[cid] = array("Q")
                idx.append(t)
                idx.append(len(data))
                data += held[start:stop]
            remaining = bytearray()
            rest = []
            for t, start, stop, cid in entries[cut:]:
                rest.append((t, len(remaining), len(remaining) + stop - start, cid))
                remaining += held[start:stop]
            self._held = remaining
            self._held_sorted = True
        self._held_idx = rest
        self._trigger = len(self._held) + self._chunk_size
        self._prefix = bytearray()
        self._emitted_max = max(self._emitted_max, entries[cut - 1][0])
        self._write_chunk(bytes(data), index)

    def _write_chunk(self, data: bytes, index: dict[int, array[int]]) -> None:
        """One Chunk record of ``data`` and its Message Index records (``index``: channel
        id -> interleaved (log time, offset in ``data``), in log-time order)."""
        compressed = self._cctx.compress(data)
        t_lo, t_hi = None, 0
        parts = []
        offsets: dict[int, int] = {}
        for cid in sorted(index):
            arr = index[cid]
            times = arr[0::2]
            lo, hi = times[0], times[-1]
            t_lo = lo if t_lo is None else min(t_lo, lo)
            t_hi = max(t_hi, hi)
            self._counts[cid] = self._counts.get(cid, 0) + len(times)
            if sys.byteorder != "little":
                arr.byteswap()
            entries = arr.tobytes()
            parts.append((cid, _REC.pack(_OP_MESSAGE_INDEX, 6 + len(entries))
                          + struct.pack("<HI", cid, len(entries)) + entries))
        assert t_lo is not None
        chunk_rec = _record(Chunk(
            compression="zstd", data=compressed, message_start_time=t_lo,
            message_end_time=t_hi, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        ))
        chunk_start = self._pos
        self._emit(chunk_rec)
        mi_start = self._pos
        for cid, part in parts:
            offsets[cid] = self._pos
            self._emit(part)
        # kept serialized (~1/5 of the record object's memory): the summary lists every
        # chunk, so this is the one thing a writer holds for as long as the run lasts
        self._chunk_indexes.append(_record(ChunkIndex(
            message_start_time=t_lo, message_end_time=t_hi, chunk_start_offset=chunk_start,
            chunk_length=len(chunk_rec), message_index_offsets=offsets,
            message_index_length=self._pos - mi_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(data),
        )))
        self._t_min = t_lo if self._t_min is None else min(self._t_min, t_lo)
        self._t_max = max(self._t_max, t_hi)

    def flush(self, now: float | None = None) -> None:
        """Write the messages older than the reorder horizon, and those fed more than
        ``HOLD_MAX_S`` ago (so that none waits forever when log time stops advancing),
        as a chunk; flush the file."""
        now = time.monotonic() if now is None else now
        marks = self._seen_marks
        marks.append((now, self._seen_max))
        fed_long_ago = -1
        while marks and now - marks[0][0] >= HOLD_MAX_S:
            fed_long_ago = marks.popleft()[1]
        self._close_open()
        self._release(max(self._seen_max - self._horizon, fed_long_ago))
        self._out.flush()
        self._dirty = False

    def maybe_flush(self, now: float) -> None:
        """End the current chunk and flush the file if the flush interval has passed."""
        if now - self._last_flush >= self._flush_interval:
            if self._dirty or self._held_idx:
                self.flush(now)
            self._last_flush = now

    def finish(self, sync: bool = True) -> None:
        """Write the summary, indexes and footer, then close the stream (idempotent);
        ``sync``: fsync the file before closing it."""
        if self._finished:
            return
        self._finished = True
        try:
            self._close_open()
            self._release(None)
            if self.clamped:
                self._add_metadata("log_order", {
                    "reorder_horizon_ns": str(self._horizon),
                    "clamped_log_times": str(self.clamped)})
            self._emit(_record(DataEnd(data_section_crc=0)))
            summary_start = self._pos
            groups: list[tuple[Opcode, list[bytes]]] = [
                (Opcode.SCHEMA, [_record(s) for s in self._schemas.values()]),
                (Opcode.CHANNEL, [_record(c) for c in self._channels.values()]),
                (Opcode.STATISTICS, [_record(Statistics(
                    message_count=sum(self._counts.values()),
                    schema_count=len(self._schemas),
                    channel_count=len(self._channels),
                    attachment_count=len(self._attachment_indexes),
                    metadata_count=len(self._metadata_indexes),
                    chunk_count=len(self._chunk_indexes),
                    message_start_time=self._t_min or 0,
                    message_end_time=self._t_max,
                    channel_message_counts=dict(self._counts),
                ))]),
                (Opcode.CHUNK_INDEX, self._chunk_indexes),
                (Opcode.ATTACHMENT_INDEX, [_record(a) for a in self._attachment_indexes]),
                (Opcode.METADATA_INDEX, [_record(m) for m in self._metadata_indexes]),
            ]
            summary = bytearray()
            offsets = []
            for opcode, recs in groups:
                if recs:
                    start = summary_start + len(summary)
                    for r in recs:
                        summary += r
                    offsets.append(SummaryOffset(group_opcode=opcode, group_start=start,
                                                 group_length=summary_start + len(summary)
                                                 - start))
            summary_offset_start = summary_start + len(summary)
            for o in offsets:
                summary += _record(o)
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                         summary_offset_start), crc)
            self._emit(bytes(summary))
            self._emit(_record(Footer(summary_start=summary_start,
                                      summary_offset_start=summary_offset_start,
                                      summary_crc=crc)) + _MAGIC)
            self._out.flush()
            if sync:
                with contextlib.suppress(OSError, ValueError):
                    os.fsync(self._out.fileno())
        finally:
            self._out.close()


def _demote() -> None:
    """Run the calling thread at normal (non-real-time) priority.

    Threads and child processes inherit SCHED_FIFO from the control loop that may
    create the log; the writer must never compete with the loop at real-time priority.
    (A real-time program then raises the sender thread alone to one priority below its
    loop, which still preempts it: :attr:`McapLog.sender_thread_id`.)
    """
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _child_main(argv: list[str]) -> int:
    """Child writer process: argv ``<fd> <parent pid> <chunk size> <flush interval>``;
    wire records arrive on stdin."""
    out_fd, parent_pid = int(argv[0]), int(argv[1])
    chunk_size, flush_interval = int(argv[2]), float(argv[3])
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _demote()
    with contextlib.suppress(OSError):
        os.nice(5)  # the writer yields to the control loops on a busy machine
    term_deadline: list[float] = []

    def on_term(signum: int, frame: Any) -> None:
        if not term_deadline:
            term_deadline.append(time.monotonic() + TERM_GRACE_S)

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGHUP, on_term)

    fw = _FileWriter(os.fdopen(out_fd, "wb", buffering=1 << 16), chunk_size, flush_interval)
    in_fd = sys.stdin.fileno()
    os.set_blocking(in_fd, False)
    poller = select.poll()
    poller.register(in_fd, select.POLLIN | select.POLLHUP | select.POLLERR)
    backlog = bytearray()
    eof = False
    try:
        while not eof:
            poller.poll(100)
            # drain what is available (bounded per round so flushes stay on time)
            for _ in range(64):
                try:
                    data = os.read(in_fd, _PIPE_SIZE)
                except BlockingIOError:
                    break
                if not data:
                    eof = True
                    break
                backlog += data
                if len(backlog) >= 4 * _PIPE_SIZE:
                    break
            if backlog:
                off = fw.feed(backlog)
                del backlog[:off]
            now = time.monotonic()
            fw.maybe_flush(now)
            if os.getppid() != parent_pid:  # parent died; stdin may be held by others
                with contextlib.suppress(BlockingIOError, OSError):
                    while data := os.read(in_fd, _PIPE_SIZE):
                        backlog += data
                break
            if term_deadline and now >= term_deadline[0]:
                break
        if backlog:
            fw.feed(backlog)
    finally:
        fw.finish()
    return 0


_CHILD_CODE = (
    "import importlib.util as u,sys;"
    "s=u.spec_from_file_location('_teleop_mcap_child',sys.argv[1]);"
    "m=u.module_from_spec(s);s.loader.exec_module(m);"
    "sys.exit(m._child_main(sys.argv[2:]))"
)


# --------------------------------------------------------------------------------------
# Caller side
# --------------------------------------------------------------------------------------


def _register_topic(topics: dict[str, tuple[int, str, bytes]], topic: str, schema_name: str,
                    schema: Mapping[str, Any]) -> tuple[int, dict[str, Any] | None]:
    """The channel id of ``topic`` in ``topics`` (registered now if new) and, if new, the
    channel's description for the writer (``_FileWriter._add_channel``).

    Raises ``ValueError`` for a known topic with a different schema."""
    schema_bytes = orjson.dumps(schema, option=orjson.OPT_SORT_KEYS)
    known = topics.get(topic)
    if known is not None:
        cid, name, sb = known
        if name != schema_name or sb != schema_bytes:
            raise ValueError(f"topic {topic!r} is already registered with schema {name!r}; "
                             "use one schema per topic")
        return cid, None
    cid = len(topics) + 1
    topics[topic] = (cid, schema_name, schema_bytes)
    return cid, {"id": cid, "topic": topic, "schema_name": schema_name,
                 "schema": schema_bytes.decode()}


def _metadata_strings(data: Mapping[str, Any]) -> dict[str, str]:
    """A metadata record's values as strings (those that are not are JSON-encoded)."""
    return {str(k): v if isinstance(v, str) else orjson.dumps(v, default=str).decode()
            for k, v in data.items()}


class McapLog:
    """An MCAP file of JSON messages, written off the caller's thread.

    Args:
        path: output file; parent directories are created.
        metadata: written as an MCAP metadata record named ``metadata_name``; values
            that are not strings are JSON-encoded.
        backend: ``"process"`` (default) or ``"thread"``; see the module docstring.
        max_queue: bound of the record queue; beyond it new messages are dropped and
            counted in ``stats["dropped"]``.
        metadata_name: name of the metadata record holding ``metadata``.
        chunk_size: uncompressed MCAP chunk size limit in bytes.
        flush_interval: seconds between chunk ends + file flushes (<= 1 s keeps the
            "lose at most ~1 s on SIGKILL" promise).

    ``write``/``write_raw``/``channel`` may be called from several threads.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, Any] | None = None,
        *,
        backend: str | None = None,
        max_queue: int = 200_000,
        metadata_name: str = "run",
        chunk_size: int = CHUNK_SIZE,
        flush_interval: float = FLUSH_INTERVAL_S,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        backend = backend or DEFAULT_BACKEND
        if backend not in ("process", "thread"):
            raise ValueError(f"backend must be 'process' or 'thread', not {backend!r}")
        self._q: deque[bytes] = deque()
        self._append = self._q.append
        self._max_queue = max_queue
        self._lock = threading.RLock()  # close() may run in a signal handler
        self._topics: dict[str, tuple[int, str, bytes]] = {}
        self._closed = False
        self._stop = threading.Event()
        self._dropped = 0
        self._ctrl_items = 0
        self._ctrl_bytes = 0
        self._sent_items = 0
        self._sent_bytes = 0
        self._error: str | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._pipe_fd = -1
        self._fw: _FileWriter | None = None

        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        if backend == "process":
            try:
                self._start_child(fd, chunk_size, flush_interval)
            except OSError as exc:
                _log.warning("mcap_log: cannot start writer process (%s); using a thread", exc)
                backend = "thread"
        if backend == "thread":
            self._fw = _FileWriter(
                os.fdopen(fd, "wb", buffering=1 << 16), chunk_size, flush_interval
            )
        self.backend = backend
        if metadata:
            self.add_metadata(metadata_name, metadata)
        self._thread = threading.Thread(
            target=self._run, name=f"mcap-log:{self.path.name}", daemon=True
        )
        self._thread.start()
        atexit.register(self.close)

    def _start_child(self, fd: int, chunk_size: int, flush_interval: float) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD_CODE, os.path.abspath(__file__), str(fd),
             str(os.getpid()), str(int(chunk_size)), repr(float(flush_interval))],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            pass_fds=(fd,),
            bufsize=0,
            close_fds=True,
        )
        os.close(fd)
        assert self._proc.stdin is not None
        self._pipe_fd = self._proc.stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._pipe_fd, _F_SETPIPE_SZ, _PIPE_SIZE)

    # -- hot path ------------------------------------------------------------------

    def write(self, ch: int, t_ns: int, msg: Mapping[str, Any]) -> None:
        """Queue ``msg`` (JSON-encoded here with orjson; NaN/inf become null) at ``t_ns``."""
        data = _dumps(msg, None, _OPT)
        if len(self._q) < self._max_queue and not self._closed:
            self._append(_pack(_OP_MESSAGE, _MSG_FIXED + len(data), ch, 0, t_ns, t_ns) + data)
        else:
            self._dropped += 1

    def write_raw(self, ch: int, t_ns: int, payload: bytes) -> None:
        """Queue an already JSON-encoded payload on channel ``ch`` at ``t_ns``."""
        if len(self._q) < self._max_queue and not self._closed:
            self._append(
                _pack(_OP_MESSAGE, _MSG_FIXED + len(payload), ch, 0, t_ns, t_ns) + bytes(payload)
            )
        else:
            self._dropped += 1

    # -- registration ----------------------------------------------------------------

    def channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
        """Register ``topic`` (json messages, jsonschema ``schema``); return its id.

        Registering the same topic again returns the same id; a different schema for
        an existing topic raises ``ValueError``.
        """
        with self._lock:
            cid, info = _register_topic(self._topics, topic, schema_name, schema)
            if info is not None:
                self._ctrl(_K_CHANNEL, orjson.dumps(info))
        return cid

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write an MCAP metadata record (string values; others are JSON-encoded)."""
        with self._lock:
            self._ctrl(_K_METADATA, orjson.dumps({"name": name,
                                                  "data": _metadata_strings(data)}))

    def add_attachment(self, name: str, media_type: str, data: bytes,
                       log_time: int | None = None) -> None:
        """Carry a file in the log as an MCAP attachment (e.g. the arm's URDF)."""
        head = orjson.dumps({"name": name, "media_type": media_type,
                             "log_time": time.time_ns() if log_time is None else log_time})
        with self._lock:
            self._ctrl(_K_ATTACHMENT, head + b"\n" + bytes(data))

    def _ctrl(self, kind: int, payload: bytes) -> None:
        if self._closed:
            raise RuntimeError(f"McapLog {self.path} is closed")
        self._ctrl_items += 1
        self._ctrl_bytes += len(payload) + _REC.size
        self._append(_REC.pack(kind, len(payload)) + payload)

    # -- background --------------------------------------------------------------------

    def _take(self) -> bytes:
        q = self._q
        n = len(q)
        if not n:
            return b""
        pop = q.popleft
        blob = b"".join([pop() for _ in range(n)])
        self._sent_items += n
        self._sent_bytes += len(blob)
        return blob

    def _ship(self, blob: bytes) -> None:
        if not blob or self._error is not None:
            return
        try:
            if self._fw is not None:
                self._fw.feed(blob)
            else:
                view = memoryview(blob)
                while view:
                    view = view[os.write(self._pipe_fd, view):]
        except Exception as exc:  # noqa: BLE001 - report once, keep the caller alive
            self._error = f"{type(exc).__name__}: {exc}"
            _log.error("mcap_log: writing %s failed: %s; further messages are dropped",
                       self.path, self._error)

    def _run(self) -> None:
        _demote()
        stop = self._stop
        while True:
            stopping = stop.wait(SEND_INTERVAL_S)
            self._ship(self._take())
            if self._fw is not None and self._error is None:
                try:
                    self._fw.maybe_flush(time.monotonic())
                except Exception as exc:  # noqa: BLE001
                    self._error = f"{type(exc).__name__}: {exc}"
            if stopping:
                self._ship(self._take())
                return

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def sender_thread_id(self) -> int | None:
        """The native id of the thread that ships the queue (a real-time program raises it
        just below its loop: :func:`common.realtime.rate_loop.lock_holder_priority`)."""
        return self._thread.native_id

    @property
    def stats(self) -> dict[str, Any]:
        """Messages and payload bytes accepted so far, messages dropped, backend."""
        pending = list(self._q)
        items = self._sent_items + len(pending) - self._ctrl_items
        total = self._sent_bytes + sum(len(b) for b in pending)
        payload = total - self._ctrl_bytes - _HDR_SIZE * items
        return {
            "messages": max(items, 0),
            "bytes": max(payload, 0),
            "dropped": self._dropped,
            "backend": self.backend,
            "error": self._error,
        }

    def close(self, timeout: float = 30.0) -> None:
        """Drain the queue and finish the file (summary, indexes, footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._fw is not None:
            try:
                self._fw.finish()
            except Exception as exc:  # noqa: BLE001
                self._error = self._error or f"{type(exc).__name__}: {exc}"
                _log.error("mcap_log: finishing %s failed: %s", self.path, exc)
        if self._proc is not None:
            with contextlib.suppress(OSError):
                os.close(self._pipe_fd)
            if self._proc.stdin is not None:
                with contextlib.suppress(OSError):
                    self._proc.stdin.close()
            try:
                rc = self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                rc = self._proc.wait()
                self._error = self._error or "writer process did not finish in time; killed"
            if rc != 0 and self._error is None:
                self._error = f"writer process exited with status {rc}"
            if self._error:
                _log.error("mcap_log: %s: %s", self.path, self._error)
        if self._dropped:
            _log.warning("mcap_log: %s: %d messages dropped (queue full or closed)",
                         self.path, self._dropped)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"McapLog({str(self.path)!r}, backend={self.backend!r})"


class InlineMcapLog:
    """An MCAP file written in the caller's thread, by a caller that writes in log-time order.

    The interface (``channel``, ``write``, ``write_raw``, ``add_metadata``, ``close``) and
    the files of :class:`McapLog`, without its queue, thread or child process: ``write``
    serializes the message and appends it to the open chunk
    (:meth:`_FileWriter.write_message`). For a process whose only job is one file, the
    lock-step writers of :mod:`common.logs.lockstep_log` (~1.7 us per message with zstd,
    where McapLog's queue and its parsing writer thread cost ~1.8 us more). A control loop uses
    :class:`McapLog`, which keeps the file work out of its thread.

    A message with a log time older than one already written is logged at the newest
    written time and counted in a ``log_order`` metadata record. Nothing is flushed
    between chunks (one per ``chunk_size`` bytes of messages) before :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: Mapping[str, Any] | None = None,
                 *, metadata_name: str = "run", chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._fw = _FileWriter(os.fdopen(fd, "wb", buffering=1 << 16), chunk_size)
        self._write_message = self._fw.write_message
        self._topics: dict[str, tuple[int, str, bytes]] = {}
        self._closed = False
        if metadata:
            self.add_metadata(metadata_name, metadata)

    def write(self, ch: int, t_ns: int, msg: Mapping[str, Any]) -> None:
        """Write ``msg`` (JSON-encoded with orjson; NaN/inf become null) at ``t_ns``."""
        self._write_message(ch, t_ns, _dumps(msg, None, _OPT))

    def write_raw(self, ch: int, t_ns: int, payload: bytes) -> None:
        """Write an already JSON-encoded payload on channel ``ch`` at ``t_ns``."""
        self._write_message(ch, t_ns, bytes(payload))

    def channel(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> int:
        """Register ``topic`` (as :meth:`McapLog.channel`); return its id."""
        cid, info = _register_topic(self._topics, topic, schema_name, schema)
        if info is not None:
            self._fw._add_channel(info)
        return cid

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write an MCAP metadata record (string values; others are JSON-encoded)."""
        if self._closed:
            raise RuntimeError(f"InlineMcapLog {self.path} is closed")
        self._fw._add_metadata(name, _metadata_strings(data))

    def add_attachment(self, name: str, media_type: str, data: bytes,
                       log_time: int | None = None) -> None:
        """Carry a file in the log as an MCAP attachment (as :meth:`McapLog.add_attachment`)."""
        if self._closed:
            raise RuntimeError(f"InlineMcapLog {self.path} is closed")
        self._fw._add_attachment(name, media_type, bytes(data),
                                 time.time_ns() if log_time is None else log_time)

    def close(self, sync: bool = True) -> None:
        """Finish the file (summary, indexes, footer); ``sync``: and fsync it (False: the
        caller does, :func:`fsync_path`). Idempotent."""
        if not self._closed:
            self._closed = True
            self._fw.finish(sync)

    def __enter__(self) -> InlineMcapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def fsync_path(path: str | os.PathLike[str]) -> None:
    """Flush a closed file's data to its disk (errors ignored: the file is complete)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


# --------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------


def _work(k: int) -> float:
    """About 10 us of plain-Python arithmetic (a stand-in for a lock-step tick's work)."""
    acc = 0.0
    for i in range(k):
        acc += (i * 0.5) * (i * 0.25) - acc * 1e-3
    return acc


def bench_logging(
    n_msgs: int = 30_000,
    backends: tuple[str, ...] = ("process", "thread"),
    work_iters: int = 150,
    repeats: int = 3,
    directory: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Measure what logging costs the caller, per message, for each backend.

    Per backend, ``repeats`` rounds of: a loop doing ``work_iters`` iterations of
    plain-Python arithmetic (~12 us, like a lock-step tick) without logging, then the
    same loop with one ``write`` per iteration (``n_msgs`` iterations each). Reported,
    per message:

    - ``loaded_us_per_msg``: extra wall time (best round of each; includes waiting
      for the GIL that a background thread holds). Noisy on a shared machine.
    - ``cpu_us_per_msg``: extra CPU time of the caller's process (all its threads;
      with the thread backend this includes the writer, which takes turns with the
      caller for the GIL). Robust to other load on the machine.
    - ``writer_cpu_us_per_msg``: CPU time of the child writer process (process
      backend; it runs on another core).
    - ``tight_us_per_msg``: a loop of bare ``write`` calls.

    Also ``loaded_overhead_pct`` (wall), ``close_s`` (drain and finish the file),
    ``file_bytes`` and ``dropped``. Speed is reported here, never asserted.
    """
    import resource
    import tempfile

    msg: dict[str, Any] = {
        "t": 0.0, "seq": 0, "q": [0.1, -0.2], "qd": [0.01, 0.02], "tau": [1.5, -0.5],
        "q_hat": [0.1, -0.2], "delay_ms": 12.5, "mode": "run",
    }
    schema = {"type": "object", "properties": {k: {} for k in msg}}
    out: dict[str, Any] = {"n_msgs": n_msgs, "repeats": repeats}
    perf, cpu = time.perf_counter, time.process_time

    def loop(write: Any, ch: int) -> tuple[float, float]:
        w0, c0 = perf(), cpu()
        if write is None:
            for i in range(n_msgs):
                _work(work_iters)
                msg["seq"] = i
        else:
            for i in range(n_msgs):
                _work(work_iters)
                msg["seq"] = i
                write(ch, i * 1000, msg)
        return perf() - w0, cpu() - c0

    bases: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        for backend in backends:
            children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            log = McapLog(Path(tmp) / f"bench_{backend}.mcap", {"program": "bench"},
                          backend=backend)
            ch = log.channel("/bench", "bench.Msg", schema)
            time.sleep(0.3)  # let the writer start up
            base_r, loaded_r = [], []
            for _ in range(repeats):
                time.sleep(0.3)  # the writer is idle again
                base_r.append(loop(None, ch))
                loaded_r.append(loop(log.write, ch))
            time.sleep(0.3)
            t0 = perf()
            for i in range(n_msgs):
                msg["seq"] = i
                log.write(ch, i * 1000, msg)
            tight = perf() - t0
            t0 = perf()
            log.close()
            close_s = perf() - t0
            children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            bases += base_r
            base_w = min(w for w, _ in base_r)
            base_c = min(c for _, c in base_r)
            extra_w = min(w for w, _ in loaded_r) - base_w
            extra_c = min(c for _, c in loaded_r) - base_c
            n_written = n_msgs * (repeats + 1)
            child_cpu = (children1.ru_utime + children1.ru_stime
                         - children0.ru_utime - children0.ru_stime)
            out[backend] = {
                "loaded_us_per_msg": extra_w / n_msgs * 1e6,
                "cpu_us_per_msg": extra_c / n_msgs * 1e6,
                "writer_cpu_us_per_msg": child_cpu / n_written * 1e6,
                "tight_us_per_msg": tight / n_msgs * 1e6,
                "loaded_overhead_pct": extra_w / base_w * 100.0,
                "close_s": close_s,
                "file_bytes": log.path.stat().st_size,
                "dropped": log.stats["dropped"],
            }
    out["baseline_us_per_iter"] = min(w for w, _ in bases) / n_msgs * 1e6
    return out


if __name__ == "__main__":
    print(orjson.dumps(bench_logging(), option=orjson.OPT_INDENT_2).decode())
