"""``teleop bench logging``: what MCAP logging costs a lock-step run.

Runs the lock-step scenario with logging off (no output folder) and on (both MCAP
files written, including the Foxglove poses), alternating so that a busy machine
affects both alike, and reports the best wall time of each and the overhead
``(on - off) / off`` in percent. The wall time of a run includes closing the logs
(waiting for complete, indexed files), so the figure is the full cost to the user.
The writer runs in a child process on the other core, so the overhead depends on how
busy the machine is; the 1-minute load average is reported with the figures.
"""

from __future__ import annotations

import os
import platform
import tempfile
from pathlib import Path
from typing import Any

from common.lockstep import run_lockstep
from common.scenario import load_scenario


def bench_logging_overhead(scenario: str = "paper-sim", predictor: str = "proposed",
                           repeats: int = 3, overrides: list[str] | None = None
                           ) -> dict[str, Any]:
    """Best-of-``repeats`` lock-step wall time with logging on and off, and the overhead.

    ``overrides`` are scenario ``KEY=VALUE`` overrides (e.g. a shorter ``duration_s``).
    Returns a flat dict (JSON-ready) with ``wall_s_off``, ``wall_s_on``,
    ``overhead_pct`` and the per-run times.
    """
    sc = load_scenario(scenario, overrides)
    repeats = max(1, int(repeats))
    off: list[float] = []
    on: list[float] = []
    sizes: list[int] = []
    for _ in range(repeats):
        off.append(run_lockstep(sc, predictor, None).wall_s)
        with tempfile.TemporaryDirectory() as tmp:
            res = run_lockstep(sc, predictor, Path(tmp))
            on.append(res.wall_s)
            sizes.append(sum(f.stat().st_size for f in Path(tmp).glob("*.mcap")))
    best_off, best_on = min(off), min(on)
    return {
        "benchmark": "logging", "scenario": scenario, "predictor": predictor,
        "sim_s": sc.duration_s, "ticks": sc.n_ticks, "repeats": repeats,
        "wall_s_off": best_off, "wall_s_on": best_on,
        "overhead_s": best_on - best_off,
        "overhead_pct": 100.0 * (best_on - best_off) / best_off,
        "us_per_tick_off": best_off / sc.n_ticks * 1e6,
        "us_per_tick_on": best_on / sc.n_ticks * 1e6,
        "log_bytes": max(sizes),
        "wall_s_off_all": off, "wall_s_on_all": on,
        "load_avg_1min": os.getloadavg()[0], "cpus": os.cpu_count() or 0,
        "python": platform.python_version(), "machine": platform.machine(),
    }
