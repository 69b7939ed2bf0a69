"""Tiny runs built in memory for the review's metric groups (no simulation, no MCAP).

The review reads a run as :class:`~common.review.run_data.RunData`: per-tick arrays of
each side plus its other topics. Tests of the metric functions build one here from a
few ticks of hand-chosen signals, so the expected figure can be worked out by hand.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from common.review.run_data import RunData, SideData

#: The per-tick series a side's log carries (``common.review.run_data._FIELDS``).
SERIES = ("q", "qd", "tau_cmd", "tau_ext", "e", "theta_hat", "q_d", "qd_d", "qdd_d", "r",
          "rhat", "replica", "n", "n_replica", "sample_k")


def side(t: np.ndarray, joints: int = 2, metadata: dict[str, str] | None = None,
         extra_topics: dict[str, list[tuple[int, dict]]] | None = None,
         tables: dict[str, dict[str, np.ndarray]] | None = None,
         **series: Any) -> SideData:
    """A side whose series are zero unless given (arrays of shape (ticks, joints))."""
    t = np.asarray(t, dtype=float)
    full = {name: np.zeros((len(t), joints)) for name in SERIES}
    for name, value in series.items():
        full[name] = np.asarray(value, dtype=float).reshape(len(t), -1)
    return SideData(t, full, dict(metadata or {}), "", True, dict(extra_topics or {}),
                    dict(tables or {}))


def run(master: SideData, slave: SideData, path: Path | str = "no-such-run-folder") -> RunData:
    """A run of two sides on the same time base (the lock-step case: no interpolation)."""
    return RunData(Path(path), master, slave, dict(slave.series), [])


def bound_at(tick: float, end: str) -> float:
    """A window bound one nanosecond beyond ``tick`` whose tolerance (the metric groups
    take ticks within 1e-9 s of a bound) reaches exactly ``tick``: the start
    ``tick + 1e-9`` (``end="lo"``) or the end ``tick - 1e-9`` (``end="hi"``)."""
    bound = tick + 1e-9 if end == "lo" else tick - 1e-9
    reach = bound - 1e-9 if end == "lo" else bound + 1e-9
    assert reach == tick, f"{tick!r}: pick a tick the tolerance reaches exactly"
    return bound
