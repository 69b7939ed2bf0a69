"""Read the project's MCAP logs, including files cut short by a killed writer.

:func:`read_mcap` returns every JSON message per topic in log-time order, the
jsonschema of each topic and the file's metadata records.

- A complete file (valid footer and summary) is read through its summary: the mcap
  library parses the summary (schemas, channels, chunk indexes); the chunks it points
  at, when zstd-compressed or uncompressed as this project writes them, are read by
  :func:`_read_chunks` (one decompression and a flat scan of the records per chunk,
  CRC checked: the record reading costs a fraction of the library's, which builds an
  object per record; the JSON decoding is the same). Any other layout is read with the
  library's indexed reader.
- ``tables`` names topics to decode into columns (:data:`TableSpec`: field -> kind)
  instead of message dicts: each chunk's messages become numpy arrays as soon as they
  are parsed, so a long run's high-rate topics (a message per tick) cost their arrays,
  not a Python object per value; ``skip`` names topics not decoded at all.
- A file without a valid footer (the writer was killed, the disk filled, the copy
  was cut) is streamed record by record from the start with ``mcap.stream_reader``
  until the first incomplete or corrupt record. Every message of every chunk that is
  complete and passes its CRC is kept; the broken tail is dropped and described in
  :attr:`McapContents.note`.

Problems the caller can act on raise :class:`McapReadError` with the file, what is
wrong and what to do: a missing file, a file that is not MCAP, and channels that are
not JSON-encoded.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

__all__ = ["INT_NONE", "McapContents", "McapReadError", "TableSpec", "empty_table",
           "read_mcap"]

#: field -> kind of a topic decoded into columns: ``"f"`` float (null -> NaN), ``"v"``
#: float vector of one length (rows x length; a scalar is a vector of length 1), ``"i"``
#: int64 (null, or out of range -> :data:`INT_NONE`), ``"?"`` bool, ``"s"`` str,
#: ``"r"`` ragged list of numbers: its values concatenated as float64 in ``field``, and
#: the length of each message's list in ``field + "#"``. Every table also has
#: ``"log_time"`` (int64 ns).
TableSpec = dict[str, str]
INT_NONE = np.iinfo(np.int64).min

MAGIC = b"\x89MCAP0\r\n"
_OP_CHUNK = 0x06
_OP_MESSAGE = 0x05
_REC = struct.Struct("<BQ")
_CHUNK_FIXED = struct.Struct("<QQQI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time (then publish time)


class McapReadError(Exception):
    """An MCAP log cannot be read; the message says which file, why, and what to do."""


@dataclass
class McapContents:
    """Decoded contents of one MCAP log.

    Attributes:
        path: the file read.
        topics: topic -> [(log_time_ns, message dict)] in log-time order (every
            channel of the file appears, possibly with an empty list, except those
            read into ``tables`` or skipped).
        tables: topic -> field -> numpy array, rows in log-time order, for the topics
            the caller asked to read as columns.
        schemas: topic -> (schema name, jsonschema dict); ``("", {})`` if none.
        metadata: metadata record name -> key/value strings.
        complete: True if the file has a valid footer and summary (closed properly).
        recovered_messages: number of messages read.
        note: human-readable description of what was read (and what was lost).
        profile: MCAP header profile; library: MCAP header library string.
    """

    path: Path
    topics: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    tables: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    recovered_messages: int = 0
    note: str = ""
    profile: str = ""
    library: str = ""

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time over all topics, or None if there are no messages."""
        firsts = [m[0][0] for m in self.topics.values() if m]
        lasts = [m[-1][0] for m in self.topics.values() if m]
        return (min(firsts), max(lasts)) if firsts else None


class _StrictStream:
    """File wrapper whose short reads raise ``EndOfFile`` (the mcap stream reader
    otherwise parses a record cut by truncation from whatever bytes remain)."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.pos = 0

    def read(self, size: int = -1) -> bytes:
        data = self._f.read(size)
        if size >= 0 and len(data) < size:
            raise EndOfFile()
        self.pos += len(data)
        return data


class _Builder:
    """Accumulates channels, schemas and decoded messages of one file."""

    def __init__(self, path: Path, tables: dict[str, TableSpec] | None = None,
                 skip: frozenset[str] = frozenset()) -> None:
        self.path = path
        self.contents = McapContents(path=path)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, tuple[str, list[tuple[int, dict[str, Any]]]]] = {}
        self._specs = dict(tables or {})
        self._skip = skip
        self._parts: dict[str, list[dict[str, np.ndarray]]] = {}  # table topic -> chunks
        self.count = 0

    def add_schema(self, schema: Schema) -> None:
        self._schemas[schema.id] = schema

    def add_channel(self, channel: Channel, schema: Schema | None = None) -> None:
        if channel.id in self._channels:
            return
        if channel.message_encoding != "json":
            raise McapReadError(
                f"{self.path}: channel {channel.topic!r} uses message encoding "
                f"{channel.message_encoding!r}, but this reader decodes only 'json' "
                "channels (as written by common.logs.mcap_log). Open this file in Foxglove, "
                "or re-record it with common.logs.mcap_log."
            )
        if schema is None and channel.schema_id:
            schema = self._schemas.get(channel.schema_id)
        name, sdict = "", {}
        if schema is not None:
            name = schema.name
            if schema.data:
                try:
                    sdict = orjson.loads(schema.data)
                except orjson.JSONDecodeError as exc:
                    raise McapReadError(
                        f"{self.path}: schema {schema.name!r} of channel {channel.topic!r} "
                        f"is not valid JSON ({exc}); the file was not written by "
                        "common.logs.mcap_log or is corrupt."
                    ) from exc
        c = self.contents
        c.schemas.setdefault(channel.topic, (name, sdict))
        if channel.topic in self._skip:
            msgs: list[tuple[int, dict[str, Any]]] = []  # read, counted, not kept
        elif channel.topic in self._specs:
            msgs = []  # a staging list: its batches become columns (_flush_tables)
            self._parts.setdefault(channel.topic, [])
        else:
            msgs = c.topics.setdefault(channel.topic, [])
        self._channels[channel.id] = (channel.topic, msgs)

    def add_messages(self, messages: list[Message]) -> None:
        loads = orjson.loads
        chans = self._channels
        for m in messages:
            entry = chans.get(m.channel_id)
            if entry is None:
                continue
            if entry[0] in self._skip:
                continue
            try:
                entry[1].append((m.log_time, loads(m.data)))
            except orjson.JSONDecodeError as exc:
                raise McapReadError(
                    f"{self.path}: message on {entry[0]!r} at log time {m.log_time} ns is "
                    f"not valid JSON ({exc}); the file is corrupt or was not written by "
                    "common.logs.mcap_log."
                ) from exc
        self.count += len(messages)
        self._flush_tables()

    def add_raw(self, channel_id: int, times: list[int], datas: list[bytes]) -> None:
        """Decode one channel's messages (log times and JSON payloads) in one pass."""
        entry = self._channels.get(channel_id)
        if entry is None:
            return
        if entry[0] in self._skip:
            self.count += len(times)
            return
        try:
            entry[1].extend(zip(times, map(orjson.loads, datas), strict=True))
        except orjson.JSONDecodeError:
            entry[1].clear()
            self.add_messages([Message(channel_id, 0, t, t, d)
                               for t, d in zip(times, datas, strict=True)])  # names the bad one
            return
        self.count += len(times)
        self._flush_tables()

    def _flush_tables(self) -> None:
        """Turn the staged messages of every table topic into one part of columns."""
        for topic, msgs in self._channels.values():
            if msgs and topic in self._parts:
                self._parts[topic].append(_columns(self.path, topic, msgs, self._specs[topic]))
                msgs.clear()

    def reset_messages(self) -> None:
        """Forget every message read so far (the caller reads them again another way)."""
        for _topic, msgs in self._channels.values():
            msgs.clear()
        for parts in self._parts.values():
            parts.clear()
        self.count = 0

    def add_metadata(self, md: Metadata) -> None:
        self.contents.metadata[md.name] = dict(md.metadata)

    def done(self) -> McapContents:
        key = itemgetter(0)
        for msgs in self.contents.topics.values():
            msgs.sort(key=key)
        for topic, parts in self._parts.items():
            self.contents.tables[topic] = _concat(parts, self._specs[topic])
        self.contents.recovered_messages = self.count
        return self.contents


def _column(values: list[Any], kind: str) -> np.ndarray:
    if kind == "f":
        return np.array(values, dtype=np.float64)
    if kind == "v":
        arr = np.array(values, dtype=np.float64)
        return arr.reshape(len(values), -1) if arr.ndim == 1 else arr
    if kind == "i":
        try:
            return np.array(values, dtype=np.int64)
        except (TypeError, ValueError, OverflowError):  # a null, or beyond int64
            return np.array([v if isinstance(v, int) and -2**63 < v < 2**63 else INT_NONE
                             for v in values], dtype=np.int64)
    if kind == "?":
        return np.array(values, dtype=bool)
    if kind == "s":
        return np.array(["" if v is None else str(v) for v in values], dtype=np.str_)
    raise ValueError(f"unknown column kind {kind!r}")


def _columns(path: Path, topic: str, msgs: list[tuple[int, dict[str, Any]]],
             spec: TableSpec) -> dict[str, np.ndarray]:
    """One batch of a table topic's messages as columns (see :data:`TableSpec`)."""
    out = {"log_time": np.fromiter((t for t, _ in msgs), np.int64, len(msgs))}
    for name, kind in spec.items():
        values = [m.get(name) for _, m in msgs]
        try:
            if kind == "r":
                lengths = [len(v) if isinstance(v, list) else 0 for v in values]
                flat = [x for v in values if isinstance(v, list) for x in v]
                out[name] = np.array(flat, dtype=np.float64)
                out[name + "#"] = np.array(lengths, dtype=np.int64)
            else:
                out[name] = _column(values, kind)
        except (TypeError, ValueError) as exc:
            raise McapReadError(
                f"{path}: field {name!r} of {topic!r} does not hold the {kind!r} values its "
                f"readers expect ({exc}); the file was not written by this testbed's "
                "programs, or by another version of them.") from exc
    return out


_EMPTY_DTYPES = {"f": np.float64, "v": np.float64, "i": np.int64, "?": bool, "s": np.str_,
                 "r": np.float64}


def empty_table(spec: TableSpec) -> dict[str, np.ndarray]:
    """A table of ``spec`` with no rows (a topic the file does not have), same dtypes."""
    out = {"log_time": np.zeros(0, np.int64)}
    for name, kind in spec.items():
        out[name] = np.zeros((0, 1) if kind == "v" else 0, _EMPTY_DTYPES[kind])
        if kind == "r":
            out[name + "#"] = np.zeros(0, np.int64)
    return out


def _concat(parts: list[dict[str, np.ndarray]], spec: TableSpec) -> dict[str, np.ndarray]:
    """A table's parts joined and put in log-time order (stable: equal times keep
    their file order)."""
    if not parts:
        return empty_table(spec)
    table = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    t = table["log_time"]
    if t.size > 1 and bool(np.any(t[1:] < t[:-1])):
        order = np.argsort(t, kind="stable")
        for name, kind in spec.items():
            if kind == "r":  # move each row's run of values along with the row
                lengths = table[name + "#"]
                starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
                moved = lengths[order]
                new_starts = np.concatenate([[0], np.cumsum(moved)[:-1]])
                idx = (np.arange(int(moved.sum())) - np.repeat(new_starts, moved)
                       + np.repeat(starts[order], moved))
                table[name] = table[name][idx]
                table[name + "#"] = moved
            else:
                table[name] = table[name][order]
        table["log_time"] = t[order]
    return table


def _check_path(path: Path) -> int:
    if not path.exists():
        raise McapReadError(
            f"MCAP log not found: {path}. Check the path; each program writes "
            "logs/<run-id>/<program>.mcap."
        )
    if path.is_dir():
        raise McapReadError(
            f"{path} is a directory, not an MCAP file; pass one of the .mcap files in it."
        )
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if size == 0:
        raise McapReadError(
            f"{path} is empty (0 bytes): the writer was stopped before it wrote anything. "
            "Re-run the program; there is nothing to recover."
        )
    if head != MAGIC[: len(head)] or len(head) < len(MAGIC):
        what = "is too short to be" if head == MAGIC[: len(head)] else "is not"
        raise McapReadError(
            f"{path} {what} an MCAP file (starts with {head!r}, expected the MCAP magic "
            f"{MAGIC!r}). Pass a .mcap log written by the programs."
        )
    return size


def _read_chunks(f: IO[bytes], chunk_indexes: list[Any], known: set[int],
                 expected: int | None, b: _Builder) -> bool:
    """Read every chunk of a summary's index straight from the file into ``b``.

    Handles the layout this project (and the mcap library) writes: zstd or no
    compression, Message records plus Schema/Channel records that the summary also
    lists; ``expected`` is the summary's message count, if it has statistics. Returns
    False, having added nothing, for anything else (another compression, a message on
    a channel the summary does not list, a length that does not add up, a CRC
    mismatch, fewer or more messages than the statistics count): the caller then uses
    the library's reader.
    """
    if not _scan_chunks(f, chunk_indexes, known, expected, b):
        b.reset_messages()
        return False
    return True


def _scan_chunks(f: IO[bytes], chunk_indexes: list[Any], known: set[int],
                 expected: int | None, b: _Builder) -> bool:
    """:func:`_read_chunks`' work: each chunk's messages are decoded into ``b`` as soon
    as the chunk is read (a long log is never held raw); False at the first problem."""
    import zstandard

    unpack_rec, unpack_msg = _REC.unpack_from, _MSG_HEAD.unpack_from
    dctx = zstandard.ZstdDecompressor()
    total = 0
    for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
        per_channel: dict[int, tuple[list[int], list[bytes]]] = {}
        if ci.compression not in ("zstd", ""):
            return False
        f.seek(ci.chunk_start_offset)
        raw = f.read(ci.chunk_length)
        if len(raw) != ci.chunk_length or len(raw) < 9 + _CHUNK_FIXED.size + 4:
            return False
        op, length = unpack_rec(raw, 0)
        if op != _OP_CHUNK or 9 + length != len(raw):
            return False
        _start, _end, size, crc = _CHUNK_FIXED.unpack_from(raw, 9)
        off = 9 + _CHUNK_FIXED.size
        (n_comp,) = _U32.unpack_from(raw, off)
        compression = raw[off + 4:off + 4 + n_comp].decode()
        off += 4 + n_comp
        (n_rec,) = _U64.unpack_from(raw, off)
        off += 8
        payload = raw[off:off + n_rec]
        if compression != ci.compression or len(payload) != n_rec:
            return False
        try:
            data = dctx.decompress(payload, max_output_size=size) if compression else payload
        except zstandard.ZstdError:
            return False
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            return False
        pos, end = 0, len(data)
        while pos < end:
            if pos + 9 > end:
                return False
            op, length = unpack_rec(data, pos)
            nxt = pos + 9 + length
            if nxt > end:
                return False
            if op == _OP_MESSAGE:
                if length < 22:
                    return False
                cid, _seq, log_time = unpack_msg(data, pos + 9)
                lists = per_channel.get(cid)
                if lists is None:
                    if cid not in known:
                        return False
                    lists = per_channel[cid] = ([], [])
                lists[0].append(log_time)
                lists[1].append(data[pos + 31:nxt])
            pos = nxt
        for cid, (times, datas) in per_channel.items():
            b.add_raw(cid, times, datas)
            total += len(times)
    return expected is None or total == expected  # else messages outside the chunks:
    # let the library find them


def _read_complete(path: Path, tables: dict[str, TableSpec] | None,
                   skip: frozenset[str]) -> McapContents | None:
    """Indexed read; None if the file has no valid footer/summary or is damaged."""
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), os.SEEK_END)
        if f.read(len(MAGIC)) != MAGIC:
            return None
        f.seek(0)
        try:
            reader = SeekingReader(f, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
        except (McapError, EndOfFile, ValueError, OSError, KeyError, IndexError):
            return None
        b = _Builder(path, tables, skip)
        b.contents.profile, b.contents.library = header.profile, header.library
        if summary is not None:
            for s in summary.schemas.values():
                b.add_schema(s)
            for ch in summary.channels.values():
                b.add_channel(ch)  # McapReadError for non-json propagates
        try:
            fast = (summary is not None and bool(summary.chunk_indexes)
                    and _read_chunks(f, summary.chunk_indexes, set(summary.channels),
                                     summary.statistics.message_count
                                     if summary.statistics is not None else None, b))
            batch: list[Message] = []
            for schema, channel, message in (() if fast else
                                             reader.iter_messages(log_time_order=False)):
                if channel.id not in b._channels:
                    b.add_channel(channel, schema)
                batch.append(message)
                if len(batch) >= 4096:
                    b.add_messages(batch)
                    batch = []
            b.add_messages(batch)
            for md in reader.iter_metadata():
                b.add_metadata(md)
        except McapReadError:
            raise
        except Exception:  # noqa: BLE001 - damaged indexed data: stream instead
            return None
    c = b.done()
    c.complete = True
    n_topics = len({topic for topic, _ in b._channels.values()})
    n_chunks = len(summary.chunk_indexes) if summary is not None else 0
    c.note = (
        f"complete file: {c.recovered_messages} messages on {n_topics} topics "
        f"in {n_chunks} chunks"
    )
    return c


def _read_stream(path: Path, size: int, tables: dict[str, TableSpec] | None,
                 skip: frozenset[str]) -> McapContents:
    """Stream records from the start, keeping everything up to the first broken record."""
    b = _Builder(path, tables, skip)
    chunks = 0
    problem = ""
    saw_footer = False
    cut_off = False  # the problem is the end of the file (not corrupt bytes)
    with open(path, "rb") as f:
        f.seek(len(MAGIC))  # checked by _check_path
        raw = _StrictStream(f)
        raw.pos = len(MAGIC)
        reader = StreamReader(
            raw,  # type: ignore[arg-type]
            skip_magic=True,
            emit_chunks=True,
            record_size_limit=size,
        )
        records = reader.records
        while True:
            start = raw.pos
            try:
                record = next(records)
            except StopIteration:
                break
            except (EndOfFile, RecordLengthLimitExceeded):
                cut_off = True
                if start >= size:
                    problem = f"the file ends after the last complete record (byte {size})"
                else:
                    problem = f"the file ends inside a record at byte {start} of {size}"
                break
            except McapReadError:
                raise
            except Exception as exc:  # noqa: BLE001 - corrupt bytes: stop here
                problem = f"corrupt record at byte {start} of {size} ({type(exc).__name__}: {exc})"
                break
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # noqa: BLE001
                    problem = (
                        f"chunk at byte {start} of {size} is damaged "
                        f"({type(exc).__name__}: {exc})"
                    )
                    break
                msgs: list[Message] = []
                for r in inner:
                    if isinstance(r, Schema):
                        b.add_schema(r)
                    elif isinstance(r, Channel):
                        b.add_channel(r)
                    elif isinstance(r, Message):
                        msgs.append(r)
                b.add_messages(msgs)
                chunks += 1
            elif isinstance(record, Schema):
                b.add_schema(record)
            elif isinstance(record, Channel):
                b.add_channel(record)
            elif isinstance(record, Message):
                b.add_messages([record])
            elif isinstance(record, Metadata):
                b.add_metadata(record)
            elif isinstance(record, Header):
                b.contents.profile, b.contents.library = record.profile, record.library
            elif isinstance(record, Footer):
                saw_footer = True
    c = b.done()
    c.complete = False
    if problem and not cut_off:
        c.note = (
            f"damaged file: recovered {c.recovered_messages} messages from {chunks} "
            f"intact chunks before the damage; {problem}"
        )
    elif problem:
        c.note = (
            f"truncated file: recovered {c.recovered_messages} messages from {chunks} "
            f"complete chunks; {problem}; the writer was probably killed before it "
            "closed the file"
        )
    elif saw_footer:
        c.note = (
            f"damaged summary: recovered {c.recovered_messages} messages from {chunks} "
            "chunks by streaming the data section"
        )
    else:
        c.note = (
            f"truncated file: recovered {c.recovered_messages} messages from {chunks} "
            "complete chunks; the file has no footer (the writer was probably killed "
            "before it closed the file)"
        )
    return c


def read_mcap(path: str | os.PathLike[str], tables: dict[str, TableSpec] | None = None,
              skip: frozenset[str] | set[str] = frozenset()) -> McapContents:
    """Read an MCAP log of JSON messages; recover what is complete from a cut file.

    ``tables``: topics to read as columns (:data:`TableSpec`), into
    :attr:`McapContents.tables`; ``skip``: topics not to decode.

    Raises:
        McapReadError: the file is missing, empty, not MCAP, or has a channel that is
            not JSON-encoded (or holds JSON that does not parse).
    """
    p = Path(path)
    size = _check_path(p)
    skip = frozenset(skip)
    contents = _read_complete(p, tables, skip)
    if contents is None:
        contents = _read_stream(p, size, tables, skip)
    return contents
