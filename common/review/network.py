"""Network and loop metrics of real-time runs (a metric group of ``common.review.report``).

Runs written by the real-time programs (:mod:`common.realtime.runner`) carry, besides the node
topics, ``/<role>/loop`` (one message per tick: ``lateness_us``, ``missed``; runs from
before the per-role topic name have ``/loop/timing``, read the same way) and
``/<role>/rx`` (one message per arrival: ``seq``, ``t_send_ns``, ``t_recv_ns``,
``delay_s``, ``accepted``, ``reason``), both read as columns
(:func:`common.review.run_data.tables_of`). From them the review adds:

* ``delay_m2s``, ``delay_s2m``: ``{"p50", "p99", "max", "mean", "n"}`` in seconds, the
  one-way delay measured by the receiver of that direction (accepted messages);
* ``loop``: per role ``lateness_p50_us``, ``lateness_p99_us``, ``lateness_p999_us``,
  ``lateness_max_us``, ``missed_ticks`` (ticks run late to catch up) and ``missed_frac``;
* ``messages``: per role (the receiver) ``sent`` (by that role), ``received``,
  ``rejected`` (by reason in ``rejected_by``) and ``lost`` (sequence numbers of the
  peer's up to its newest accepted one that never arrived intact);
* ``relay``: the relay's per-direction figures (``common.review.relay_log.relay_stats``) when the
  run folder holds ``relay.mcap``.

Lock-step runs have none of these topics and get nothing added.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.review.run_data import RunData, SideData

PEER = {"master": "slave", "slave": "master"}
DIRECTION_INTO = {"slave": "m2s", "master": "s2m"}  # the direction a role receives


def in_window(table: dict[str, np.ndarray], window: tuple[float, float]) -> dict[str, np.ndarray]:
    """The rows of a table topic (:data:`~common.review.run_data.RX_TABLE`, ...) whose
    message time ``t`` lies in ``window`` (ragged columns are not cut)."""
    lo, hi = window
    t = table["t"]
    keep = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    if keep.all():
        return table
    return {k: v[keep] for k, v in table.items() if len(v) == len(t)}


def _pcts(x: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    if not x.size:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan"), "n": 0}
    p50, p99 = np.percentile(x, [50, 99])
    return {"p50": float(p50) * scale, "p99": float(p99) * scale,
            "max": float(x.max()) * scale, "mean": float(x.mean()) * scale, "n": int(x.size)}


def loop_table(side: SideData, role: str) -> dict[str, np.ndarray] | None:
    """Columns (``t``, ``k``, ``lateness_us``, ``missed``) of a program's loop-timing
    topic: ``/<role>/loop``, or the ``/loop/timing`` of runs written before the
    per-role name; None if the log has neither."""
    from common.logs.topics import LEGACY_LOOP_TOPIC, loop_topic

    return side.tables.get(loop_topic(role)) or side.tables.get(LEGACY_LOOP_TOPIC)


def loop_summary(timing: dict[str, np.ndarray]) -> dict[str, float | int]:
    """Lateness percentiles and missed ticks of one program's loop-timing columns."""
    late = np.asarray(timing["lateness_us"], dtype=float)
    missed = int(np.count_nonzero(timing["missed"]))
    if late.size:
        p50, p99, p999 = np.percentile(late, [50, 99, 99.9])
        mx = float(late.max())
    else:
        p50 = p99 = p999 = mx = float("nan")
    return {"lateness_p50_us": float(p50), "lateness_p99_us": float(p99),
            "lateness_p999_us": float(p999), "lateness_max_us": mx,
            "missed_ticks": missed, "missed_frac": missed / late.size if late.size else 0.0}


def rx_summary(rx: dict[str, np.ndarray], peer_sent: int) -> dict[str, Any]:
    """Counts of one receiver's ``/<role>/rx`` columns."""
    accepted, seq, reason = rx["accepted"], rx["seq"], rx["reason"]
    names, counts = np.unique(reason[~accepted], return_counts=True)
    rejected = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    newest = int(seq[accepted].max()) if accepted.any() else -1
    # seqs that arrived intact (accepted, or late/duplicate copies), each once (sorted
    # and compared with the neighbour: np.unique costs 40x more on 600k integers)
    intact = np.sort(seq[accepted | (reason == "stale") | (reason == "duplicate")])
    intact = intact[np.concatenate([[True], intact[1:] != intact[:-1]])] if intact.size else intact
    arrived = int(np.count_nonzero((intact >= 0) & (intact <= newest)))
    return {"sent": peer_sent, "received": int(seq.size), "rejected": sum(rejected.values()),
            "rejected_by": rejected, "lost": newest + 1 - arrived}


def empty_rx() -> dict[str, np.ndarray]:
    """An ``/<role>/rx`` table with no rows (a receiver that logged nothing)."""
    from common.logs.mcap_read import empty_table
    from common.review.run_data import RX_TABLE

    return empty_table(RX_TABLE)


def _sent(side: SideData, window: tuple[float, float]) -> int:
    t = side.t
    return int(np.count_nonzero((t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)))


def network_metrics(run: RunData, window: tuple[float, float]) -> dict[str, Any]:
    """The metric groups of the module docstring (empty for lock-step runs)."""
    sides = {"master": run.master, "slave": run.slave_raw}
    if not any(f"/{r}/rx" in s.tables for r, s in sides.items()):
        return {}
    out: dict[str, Any] = {}
    loop: dict[str, Any] = {}
    messages: dict[str, Any] = {}
    for role, side in sides.items():
        rx = in_window(side.tables.get(f"/{role}/rx") or empty_rx(), window)
        delays = rx["delay_s"][rx["accepted"]]
        out[f"delay_{DIRECTION_INTO[role]}"] = _pcts(delays[np.isfinite(delays)])
        timing = loop_table(side, role)
        if timing is not None:
            timing = in_window(timing, window)
            if timing["t"].size:
                loop[role] = loop_summary(timing)
        msgs = rx_summary(rx, _sent(sides[PEER[role]], window))
        messages[role] = msgs
    out["loop"] = loop
    out["messages"] = messages
    relay_file = run.path / "relay.mcap"
    if relay_file.exists():
        try:
            from common.review.relay_log import relay_stats
        except ImportError:  # pragma: no cover - the relay is part of the package
            relay_stats = None
        if relay_stats is not None:
            try:
                st = relay_stats(relay_file)
            except Exception as exc:  # noqa: BLE001 - a broken relay log must not stop review
                out["relay"] = {"error": str(exc)}
            else:
                out["relay"] = {d: {k: v for k, v in st[d].items() if k != "model"}
                                for d in ("m2s", "s2m")}
                out["relay"]["complete"] = st["complete"]
    return out
