"""The delay relay's log (``relay.mcap``) read back: per-direction packet and release figures."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from common.logs.mcap_read import TableSpec, read_mcap

#: Direction names and the file name the relay writes into a run folder.
DIRECTIONS = ("m2s", "s2m")
LOG_NAME = "relay.mcap"
#: The fields of a ``/link/<direction>`` packet record the figures need, read as columns.
PACKET_TABLE: TableSpec = {"decodable": "?", "dropped": "?", "duplicated": "?",
                           "unreleased": "i", "delay_ns": "r", "actual_release_ns": "r",
                           "release_error_ns": "r"}


def relay_stats(path: str | os.PathLike[str], cache: bool = True) -> dict[str, Any]:
    """Summary of a ``relay.mcap`` (or of the run folder holding it).

    Returns ``{"complete": bool, "m2s": {...}, "s2m": {...}, "final": {...} | None}``; per
    direction: ``packets``, ``delivered`` (copies released), ``dropped``, ``duplicated``,
    ``undecodable``, ``unreleased``, ``oversized`` (dropped on arrival, from the final
    stats), release error ``release_err_p50_us`` /
    ``release_err_p99_us`` / ``release_err_max_us`` and the configured delay
    ``delay_mean_ms`` / ``delay_std_ms`` over delivered copies. ``final`` is the
    relay's own ``/relay/stats`` message (absent if the relay was killed).

    The figures of a complete file are cached beside it
    (:func:`common.review.run_cache.save_summary`, keyed like the review's cache and
    never used stale); ``cache=False`` reads the file regardless.
    """
    from common.review import run_cache

    p = Path(path)
    if p.is_dir():
        p = p / LOG_NAME
    key = run_cache.file_key(p) if cache and p.is_file() else None
    hit = run_cache.load_summary(p, key) if key is not None else None
    if hit is not None:
        return hit
    out = _read_relay_stats(p)
    if key is not None and out["complete"]:
        run_cache.save_summary(p, key, out)
    return out


def _read_relay_stats(p: Path) -> dict[str, Any]:
    mc = read_mcap(p, tables={f"/link/{d}": PACKET_TABLE for d in DIRECTIONS})
    out: dict[str, Any] = {"complete": mc.complete}
    for d in DIRECTIONS:
        pk = mc.tables[f"/link/{d}"]
        errs = pk["release_error_ns"]
        released = pk["actual_release_ns#"]
        per_copy = pk["delay_ns#"]  # the configured delay of the copies actually released
        row = np.repeat(np.arange(per_copy.size), per_copy)
        first = np.concatenate([[0], np.cumsum(per_copy)[:-1]]).astype(np.int64)
        delays = pk["delay_ns"][np.arange(row.size) - first[row] < released[row]] / 1e6
        res: dict[str, Any] = {
            "packets": int(pk["log_time"].size),
            "delivered": int(released.sum()),
            "dropped": int(np.count_nonzero(pk["dropped"])),
            "duplicated": int(np.count_nonzero(pk["duplicated"])),
            "undecodable": int(np.count_nonzero(~pk["decodable"])),
            "unreleased": int(pk["unreleased"].sum()),
        }
        if errs.size:
            p50, p99 = np.percentile(errs / 1e3, [50, 99])
            res.update(release_err_p50_us=float(p50), release_err_p99_us=float(p99),
                       release_err_max_us=float(errs.max() / 1e3))
        else:
            res.update(release_err_p50_us=float("nan"), release_err_p99_us=float("nan"),
                       release_err_max_us=float("nan"))
        res.update(delay_mean_ms=float(delays.mean()) if delays.size else float("nan"),
                   delay_std_ms=float(delays.std()) if delays.size else float("nan"))
        out[d] = res
    final = mc.topics.get("/relay/stats", [])
    out["final"] = final[-1][1] if final else None
    for d in DIRECTIONS:  # dropped on arrival, never logged per packet
        out[d]["oversized"] = (out["final"] or {}).get(d, {}).get("oversized", 0)
    return out
