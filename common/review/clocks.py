"""Clocks and measured delays of a run (a metric group of ``common.review.report``).

From the end-of-run ``/<role>/clock`` message (written with emulated clocks or
continuous synchronization, :mod:`common.world.lockstep_clock` and the real-time runner)
the review adds:

* ``clock.<role>``: this side's estimate of the peer's clock against the truth:
  ``offset_err_max_s`` and ``offset_err_p99_s`` (|estimated - true offset|, sampled ten
  times a second), ``rate_est_ppm`` and ``rate_true_ppm`` (the last estimate of the
  peer's rate minus ours, and the truth), ``resets``, ``steps_s`` (its own clock's steps),
  ``held`` (arrivals not used while the estimate was untrusted, or sent before the
  peer's clock step), ``untrusted_s``, the filter's verdict counters (``rejected``) and,
  in real time, the sync replies dropped before it (``replies_rejected``: forged,
  replayed, malformed);
* ``delay_meas_err.m2s`` / ``.s2m`` (emulated clocks only: with the hosts' own clocks
  the truth is unknown): measured minus true one-way delay of every message the
  receiver used, ``p50`` (signed), ``p99`` and ``max`` of its magnitude, in seconds,
  ``over_tick_s`` (the longest stretch in which every error exceeded one tick) and ``n``.

A run in which a direction's error exceeded one tick for more than
:data:`MAX_OVER_TICK_S` in a row is flagged in ``run.invalid_reasons``
(:func:`clock_invalid_reasons`): its predictors used a wrong horizon (17)(18).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.errors import RunError
from common.review.run_data import RunData

ROLES = ("master", "slave")
DIRECTION_INTO = {"slave": "m2s", "master": "s2m"}
#: The longest stretch (s) in which the delay measurement error may exceed one tick.
MAX_OVER_TICK_S = 1.0


def clock_messages(run: RunData) -> dict[str, dict[str, Any]]:
    """Each side's ``/<role>/clock`` message (absent: no emulated clock, no sync)."""
    out = {}
    for role in ROLES:
        side = run.master if role == "master" else run.slave_raw
        msgs = side.extra_topics.get(f"/{role}/clock", [])
        if msgs:
            out[role] = msgs[-1][1]
    return out


def longest_stretch(t: np.ndarray, bad: np.ndarray) -> float:
    """The longest time span (s) of consecutive ``bad`` samples (first to last)."""
    best, start = 0.0, None
    for i in range(len(bad)):
        if bad[i]:
            if start is None:
                start = t[i]
            best = max(best, float(t[i] - start))
        else:
            start = None
    return best


def sample_lists(m: dict[str, Any], role: str, keys: tuple[str, ...]) -> list[np.ndarray]:
    """The clock message's sample lists ``keys`` as float arrays (a missing list: none).

    The writers (:mod:`common.world.lockstep_clock`, :mod:`common.realtime.clock_service`)
    append to each group's lists together, so they are of one length; anything else (a
    list missing beside full ones, a number for a list) is a damaged message:
    :class:`RunError` naming the file, the topic and each list's length.
    """
    cols = [np.asarray(m.get(k, []), dtype=float) for k in keys]
    if all(c.ndim == 1 for c in cols) and len({c.size for c in cols}) == 1:
        return cols
    sizes = ", ".join(f"{k} {c.size if c.ndim == 1 else 'not a list'}"
                      for k, c in zip(keys, cols, strict=True))
    raise RunError(f"{role}.mcap: /{role}/clock: the lists {', '.join(keys)} must be "
                   f"lists of numbers of one length, one entry per sample ({sizes})")


def _dt(run: RunData) -> float:
    try:
        return float(run.master.metadata.get("dt", "0.001"))
    except ValueError:
        return 0.001


def clock_metrics(run: RunData, window: tuple[float, float]) -> dict[str, Any]:
    """``clock.<role>`` and ``delay_meas_err.<dir>`` (module doc) over ``window``."""
    msgs = clock_messages(run)
    if not msgs:
        return {}
    dt = _dt(run)
    a, b = window
    clock: dict[str, Any] = {}
    meas: dict[str, Any] = {}
    for role, m in msgs.items():
        t, est, true = sample_lists(m, role, ("rec_t", "offset_est_ns", "offset_true_ns"))
        keep = (t >= a - 1e-9) & (t <= b + 1e-9)
        err = np.abs(est - true)[keep] * 1e-9
        filt = m.get("filter") or {}
        rate = m.get("rate_est_ppm") or [float("nan")]
        rate_true = m.get("rate_true_ppm") or [float("nan")]
        # the estimate's trusted flag per sample (a log written before it had none)
        trusted = (sample_lists(m, role, ("rec_t", "trusted"))[1] if "trusted" in m
                   else np.ones_like(t))
        clock[role] = {
            "sync": bool(m.get("sync")),
            "offset_err_max_s": float(err.max()) if err.size else float("nan"),
            "offset_err_p99_s": float(np.percentile(err, 99)) if err.size else float("nan"),
            "rate_est_ppm": float(rate[-1]), "rate_true_ppm": float(rate_true[-1]),
            "resets": int(filt.get("resets", 0)), "steps_s": list(m.get("steps_s", [])),
            "held": int(m.get("held", 0)) + int(m.get("dropped_pre_step", 0)),
            "untrusted_s": int(m.get("untrusted_ticks", 0)) * dt,
            "untrusted_samples": int((trusted[keep] < 0.5).sum()),
            "rejected": {v: int(filt.get(f"n_{v}", 0))
                         for v in ("inconsistent", "rtt", "deviation")},
            # real time: sync replies dropped before the filter (forged, replayed, malformed)
            "replies_rejected": {v: int(filt.get(f"reply_{v}", 0))
                                 for v in ("auth", "replay", "malformed")},
        }
        te, e = sample_lists(m, role, ("err_t", "err_ns"))
        e = e * 1e-9
        keep_e = (te >= a - 1e-9) & (te <= b + 1e-9)
        te, e = te[keep_e], e[keep_e]
        mag = np.abs(e)
        if not e.size and not str(m.get("mode", "")).endswith("emulated"):
            continue  # hosts' own clocks: no truth to compare with
        meas[DIRECTION_INTO[role]] = {
            "p50": float(np.percentile(e, 50)) if e.size else float("nan"),
            "p99": float(np.percentile(mag, 99)) if e.size else float("nan"),
            "max": float(mag.max()) if e.size else float("nan"),
            "over_tick_s": longest_stretch(te, mag > dt) if e.size else 0.0,
            "n": int(e.size),
        }
    return {"clock": clock, **({"delay_meas_err": meas} if meas else {})}


def clock_invalid_reasons(metrics: dict[str, Any], dt: float = 0.001) -> list[str]:
    """The reasons a run's delay measurement cannot be trusted (module doc)."""
    reasons = []
    for d in ("m2s", "s2m"):
        err = (metrics.get("delay_meas_err") or {}).get(d)
        if err and err.get("over_tick_s", 0.0) > MAX_OVER_TICK_S:
            reasons.append(f"delay {d} measured more than one tick ({dt * 1e3:g} ms) wrong "
                           f"for {err['over_tick_s']:.1f} s in a row (> {MAX_OVER_TICK_S:g} "
                           "s): clocks not synchronized")
    return reasons
