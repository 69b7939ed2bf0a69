"""The real-time loops' floor for ``teleop bench net``: the same 1 kHz loop doing nothing.

Two processes at once, as master and slave, each run :class:`RateLoop` the way the
programs' runner does (same period, spin, timer slack, interpreter switch interval,
SCHED_FIFO priority and frozen GC) for ``seconds`` with no work in the tick, and count
every tick's lateness and the catch-up ticks as the runner does
(``common.realtime.runner``: a tick that starts more than a period late is run at once
with the ones it skipped, and those are the ``missed`` ticks). What a bare loop shows is the
machine's, not the project's: on a virtual machine whose vCPUs the host takes away for
milliseconds at a time, a loop doing nothing already misses ticks.

Run as ``python -m common.bench.loop_floor --seconds S [--rt P] [--spin-us U]``: a line
on stderr as tick 0 begins, then one JSON line with ``lateness_p50_us``,
``lateness_p99_us``, ``lateness_p999_us``, ``lateness_max_us`` and ``missed_frac``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from common.compiled import tree_env


def run_bare_loop(seconds: float, rt_priority: int = 0, spin_us: float = 100.0,
                  period_ns: int = 1_000_000,
                  on_start: Callable[[], None] | None = None) -> dict[str, float]:
    """Run the bare loop in this process; its lateness figures (as ``/<role>/loop``).
    ``on_start`` is called just before tick 0."""
    from common.realtime.rate_loop import RateLoop, freeze_gc, set_timer_slack, try_realtime

    set_timer_slack(1)
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    if rt_priority:
        try_realtime(rt_priority)
    freeze_gc()
    n = max(1, int(seconds * 1e9 / period_ns))
    lateness = np.zeros(n, dtype=np.int64)
    catchup = 0
    loop = RateLoop(period_ns=period_ns, spin_ns=int(spin_us * 1e3), capacity=1)
    if on_start is not None:
        on_start()
    loop.start()
    k = 0
    try:
        while k < n:
            k_wall = min(loop.wait(), n - 1)
            while k <= k_wall:
                lateness[k] = time.monotonic_ns() - loop.deadline_ns(k)
                catchup += k < k_wall
                k += 1
    finally:
        sys.setswitchinterval(old_interval)
    p50, p99, p999 = np.percentile(lateness, [50.0, 99.0, 99.9]) / 1e3
    return {"lateness_p50_us": float(p50), "lateness_p99_us": float(p99),
            "lateness_p999_us": float(p999), "lateness_max_us": float(lateness.max()) / 1e3,
            "missed_frac": catchup / n}


def measure_loop_floor(seconds: float = 5.0, rt_priority: int = 0, spin_us: float = 100.0,
                       loops: int = 2) -> dict[str, Any]:
    """``loops`` bare loops in their own processes at once; the worse loop's figures and
    every loop's (``loops``)."""
    env = tree_env()
    cmd = [sys.executable, "-m", "common.bench.loop_floor", "--seconds", repr(seconds),
           "--rt", str(rt_priority), "--spin-us", repr(spin_us)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env) for _ in range(loops)]
    results = []
    for proc in procs:
        out, err = proc.communicate(timeout=seconds + 60)
        if proc.returncode != 0:
            raise RuntimeError(f"a bare loop of the loop floor failed (exit {proc.returncode}): "
                               f"{err.strip()[-300:]}")
        results.append(json.loads(out.strip().splitlines()[-1]))
    worst = {key: max(r[key] for r in results) for key in results[0]}
    return {**worst, "seconds": seconds, "loops": results}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="loop_floor", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rt", type=int, default=0, help="SCHED_FIFO priority (0: off)")
    ap.add_argument("--spin-us", type=float, default=100.0)
    a = ap.parse_args(argv)
    figures = run_bare_loop(a.seconds, a.rt, a.spin_us, on_start=lambda: print(
        f"bare loop: {a.seconds:g} s at 1 kHz", file=sys.stderr, flush=True))
    print(json.dumps(figures), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
