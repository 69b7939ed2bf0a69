"""A cache of a log's decoded review arrays, next to the log, that is never used stale.

Decoding the JSON messages of a 15 s lock-step log (46k messages per side) takes most
of a review's time. The first review of a complete (closed, indexed) MCAP file stores
what :func:`common.review.run_data.load_side` decoded in ``.<name>.mcap.review-cache``
beside it; later reviews load the arrays from there. The MCAP file stays the single
source of truth:

- the cache is written only by the reader, from what it read out of the MCAP file,
  and only for a complete file (a file still being written, or cut short, has no
  summary and is always read from its records);
- it is keyed on the file's size, its modification time (ns) and a SHA-256 of its
  footer and summary section (schemas, channels, statistics, chunk indexes); the key
  is taken *before* the file is read, so a file that changes during the read leaves a
  cache that its new state never matches;
- a cache whose key, format version or layout does not match, or that cannot be
  parsed, is ignored (and replaced by the next review);
- failing to write it (a read-only run folder) only costs the next review the decode.

File layout: 8-byte magic, then one zstd frame (level 1: the other topics' JSON
shrinks several-fold, decompression costs milliseconds) holding a u64 header length,
the header (JSON: key, arrays with dtype/shape/offset, metadata, note, the other
topics' messages) and the raw bytes of the arrays: the node series, and the columns
of the topics read as tables (named ``<topic>\0<field>``).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import zstandard

#: Bump when the layout or what load_side decodes changes: older caches are ignored.
CACHE_VERSION = 4
_MAGIC = b"TLRCACHE"
_U64 = struct.Struct("<Q")
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, offset start, crc


def cache_path(mcap: Path, kind: str = "review-cache") -> Path:
    """Where the cache of ``mcap`` lives (a hidden file beside it)."""
    return mcap.with_name(f".{mcap.name}.{kind}")


def file_key(mcap: Path) -> dict[str, Any] | None:
    """Size, mtime and summary hash of a complete MCAP file; None if it has no summary."""
    try:
        st = mcap.stat()
        size = st.st_size
        tail = _FOOTER.size + len(_MCAP_MAGIC)
        if size < tail + len(_MCAP_MAGIC):
            return None
        with open(mcap, "rb") as f:
            f.seek(size - tail)
            end = f.read(tail)
            if end[-len(_MCAP_MAGIC):] != _MCAP_MAGIC:
                return None
            opcode, length, summary_start, _offsets, _crc = _FOOTER.unpack_from(end)
            if opcode != 0x02 or length != 20 or not 0 < summary_start < size - tail:
                return None
            f.seek(summary_start)
            summary = f.read(size - summary_start)
    except OSError:
        return None
    return {"version": CACHE_VERSION, "size": size, "mtime_ns": st.st_mtime_ns,
            "summary_sha256": hashlib.sha256(summary).hexdigest()}


def load(mcap: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The cached side of ``mcap`` if its key matches ``key`` exactly, else None."""
    try:
        raw = cache_path(mcap).read_bytes()
        if raw[:len(_MAGIC)] != _MAGIC:
            return None
        blob = zstandard.ZstdDecompressor().decompress(raw[len(_MAGIC):])
        (n,) = _U64.unpack_from(blob, 0)
        start = _U64.size
        header = orjson.loads(blob[start:start + n])
        if header.get("key") != key:
            return None
        data = memoryview(blob)[start + n:]
        series: dict[str, np.ndarray] = {}
        for name, dtype, shape, offset, nbytes in header["arrays"]:
            if offset + nbytes > len(data):
                return None
            arr = np.frombuffer(data[offset:offset + nbytes], dtype=np.dtype(dtype))
            series[name] = arr.reshape(shape)
        extra = {topic: [(int(t), m) for t, m in msgs]
                 for topic, msgs in header["extra_topics"].items()}
        t = series.pop("\0t")
        tables: dict[str, dict[str, np.ndarray]] = {}
        for name in [n for n in series if "\0" in n]:
            topic, column = name.split("\0", 1)
            tables.setdefault(topic, {})[column] = series.pop(name)
    except (OSError, ValueError, KeyError, TypeError, struct.error, orjson.JSONDecodeError,
            zstandard.ZstdError):
        return None
    return {"t": t, "series": series, "metadata": header["metadata"], "note": header["note"],
            "complete": bool(header["complete"]), "extra_topics": extra, "tables": tables}


def save(mcap: Path, key: dict[str, Any], t: np.ndarray, series: dict[str, np.ndarray],
         metadata: dict[str, str], note: str, complete: bool,
         extra_topics: dict[str, list[tuple[int, dict[str, Any]]]],
         tables: dict[str, dict[str, np.ndarray]]) -> bool:
    """Write the cache of ``mcap`` atomically; False if it could not be written."""
    arrays = []
    parts = []
    offset = 0
    columns = [(f"{topic}\0{name}", arr) for topic, table in tables.items()
               for name, arr in table.items()]
    for name, arr in (("\0t", t), *series.items(), *columns):
        arr = np.ascontiguousarray(arr)
        raw = arr.tobytes()
        arrays.append([name, arr.dtype.str, list(arr.shape), offset, len(raw)])
        parts.append(raw)
        offset += len(raw)
    try:
        header = orjson.dumps({"key": key, "arrays": arrays, "metadata": metadata, "note": note,
                               "complete": complete, "extra_topics": extra_topics},
                              option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:
        return False
    target = cache_path(mcap)
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    try:
        frame = zstandard.ZstdCompressor(level=1).compress(
            b"".join([_U64.pack(len(header)), header, *parts]))
        with open(tmp, "wb") as f:
            f.write(_MAGIC + frame)
        os.replace(tmp, target)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        return False
    return True


def load_summary(mcap: Path, key: dict[str, Any]) -> Any | None:
    """A JSON value cached for ``mcap`` by :func:`save_summary` (the figures a reader
    computed from the whole file, e.g. the relay log's) if its key matches, else None."""
    try:
        raw = cache_path(mcap, "review-summary").read_bytes()
        if raw[:len(_MAGIC)] != _MAGIC:
            return None
        doc = orjson.loads(zstandard.ZstdDecompressor().decompress(raw[len(_MAGIC):]))
    except (OSError, orjson.JSONDecodeError, zstandard.ZstdError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key:
        return None
    return _restore_floats(doc.get("value"))


_FLOAT = "\0float"  # {_FLOAT: "nan"}: a float JSON cannot hold


def _keep_floats(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return {_FLOAT: repr(value)}
    if isinstance(value, dict):
        return {k: _keep_floats(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_keep_floats(v) for v in value]
    return value


def _restore_floats(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {_FLOAT}:
            return float(value[_FLOAT])
        return {k: _restore_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_restore_floats(v) for v in value]
    return value


def save_summary(mcap: Path, key: dict[str, Any], value: Any) -> bool:
    """Cache ``value`` (JSON) for ``mcap`` under ``key``, atomically; False on failure."""
    target = cache_path(mcap, "review-summary")
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    try:
        frame = zstandard.ZstdCompressor(level=1).compress(
            orjson.dumps({"key": key, "value": _keep_floats(value)}))
        with open(tmp, "wb") as f:
            f.write(_MAGIC + frame)
        os.replace(tmp, target)
    except (OSError, TypeError):
        with contextlib.suppress(OSError):
            tmp.unlink()
        return False
    return True
