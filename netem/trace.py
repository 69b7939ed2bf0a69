"""Reading a one-way delay trace (CSV) for replay by the ``trace`` delay profile.

Format: a header row naming a ``time_s`` column and either a ``delay_ms`` or a
``delay_s`` column (other columns are ignored), then one row per sample. Times are in
seconds and strictly increasing; delays are >= 0. Blank lines and lines starting with
``#`` are skipped. Such a file is what a ping/OWAMP-style measurement of a real path
reduces to, and what the review tools can export from a logged run.

Example::

    time_s,delay_ms
    0.0,120.0
    1.0,180.5
    2.0,150.0
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from netem._config import ConfigError, TraceFileError


@dataclass(frozen=True)
class DelayTrace:
    """Samples of a one-way delay trace: ``times_s`` increasing, ``delays_s`` >= 0."""

    times_s: tuple[float, ...]
    delays_s: tuple[float, ...]


def read_trace(path: str | Path, key: str = "trace.path") -> DelayTrace:
    """Parse the CSV trace at ``path``; errors name ``key``, the file and the line."""
    p = Path(path)
    where = f"{key} ({str(path)!r})"
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TraceFileError(key, f"delay trace file not found: {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise TraceFileError(key, f"cannot read delay trace file {str(path)!r}: {err}") from None

    rows = [
        (lineno, row)
        for lineno, row in enumerate(csv.reader(text.splitlines()), start=1)
        if row and "".join(row).strip() and not row[0].lstrip().startswith("#")
    ]
    if not rows:
        raise ConfigError(where, "empty trace: expected a header `time_s,delay_ms`")
    header_line, header = rows[0]
    cols = [c.strip().lower() for c in header]
    if "time_s" not in cols or not ({"delay_ms", "delay_s"} & set(cols)):
        raise ConfigError(
            where,
            f"line {header_line}: header must name columns time_s and delay_ms (or delay_s), "
            f"got {header!r}",
        )
    i_t = cols.index("time_s")
    if "delay_ms" in cols:
        i_d, scale = cols.index("delay_ms"), 1e-3
    else:
        i_d, scale = cols.index("delay_s"), 1.0

    times: list[float] = []
    delays: list[float] = []
    for lineno, row in rows[1:]:
        try:
            t = float(row[i_t])
            d = float(row[i_d]) * scale
        except (IndexError, ValueError):
            raise ConfigError(
                where, f"line {lineno}: expected two numbers (time, delay), got {row!r}"
            ) from None
        if not (math.isfinite(t) and math.isfinite(d)):
            raise ConfigError(where, f"line {lineno}: values must be finite, got {row!r}")
        if d < 0.0:
            raise ConfigError(where, f"line {lineno}: delay must be >= 0, got {row[i_d]!r}")
        if times and t <= times[-1]:
            raise ConfigError(
                where, f"line {lineno}: time_s must increase strictly, {t!r} after {times[-1]!r}"
            )
        times.append(t)
        delays.append(d)
    if not times:
        raise ConfigError(where, "trace has a header but no samples")
    return DelayTrace(tuple(times), tuple(delays))
