"""Benchmark of the delay relay: transport latency through it and its release error.

:func:`bench_relay` starts a relay process (``python -m netem``) on a free loopback port
and a subscriber process (``python -m common.bench.transport sink``) on ``teleop/m2s/rx``, then
publishes ``n`` encoded :class:`~common.net.wire.StateMsg` at ``rate_hz`` on ``teleop/m2s/tx``
from this process. Reported per configured delay:

- ``oneway_*_ms``: receive time minus send stamp (shared CLOCK_REALTIME), i.e. two Zenoh
  hops plus the relay plus the configured delay;
- ``excess_*_us``: the same minus the configured delay of each packet (from the relay's
  log), i.e. what the relay and transport add;
- ``release_err_*_us``: the relay's actual minus intended release time (from
  ``relay.mcap`` via :func:`~common.review.relay_log.relay_stats`).

Run ``python -m netem.relay_bench [--n N] [--delays-ms 0,100] [--lowlatency]`` for JSON.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.compiled import tree_env

ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    return tree_env()


def _wait_line(proc: subprocess.Popen[str], prefix: str, timeout_s: float = 20.0) -> str:
    import selectors

    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and sel.select(max(0.0, t_end - time.monotonic())):
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith(prefix):
                return line
    proc.kill()
    raise RuntimeError(f"process did not print {prefix!r} within {timeout_s} s")


def _pct(a: np.ndarray, scale: float) -> dict[str, float]:
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    p50, p99 = np.percentile(a * scale, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(a.max() * scale)}


def bench_one(delay_ms: float, n: int = 3000, rate_hz: float = 1000.0,
              lowlatency: bool = False, rt_priority: int = 0,
              relay_args: tuple[str, ...] = ()) -> dict[str, Any]:
    """One relay run at constant ``delay_ms`` (see the module docstring)."""
    from common.logs.mcap_read import read_mcap
    from common.net.wire import StateMsg, encode
    from common.net.zenoh_io import (
        close_session,
        declare_state_publisher,
        free_port,
        make_config,
        open_session,
    )
    from common.realtime.rate_loop import RateLoop
    from common.review.relay_log import relay_stats

    env = _env()
    ep = f"tcp/127.0.0.1:{free_port()}"
    ll = ["--lowlatency"] if lowlatency else []
    with tempfile.TemporaryDirectory() as tmp:
        relay = subprocess.Popen(
            [sys.executable, "-m", "netem", "--listen", ep, "--out", tmp, "--delay-ms",
             str(delay_ms), "--rt", str(rt_priority), *ll, *relay_args],
            stdout=subprocess.PIPE, text=True, env=env)
        sink = session = pub = None
        try:
            _wait_line(relay, "relay: listening")
            sink = subprocess.Popen(
                [sys.executable, "-m", "common.bench.transport", "sink", "--key", "teleop/m2s/rx",
                 "--n", str(n), "--connect", ep, "--timeout", "60", *ll],
                stdout=subprocess.PIPE, text=True, env=env)
            _wait_line(sink, "ready")
            session = open_session(make_config(connect=[ep], lowlatency=lowlatency))
            pub = declare_state_publisher(session, "teleop/m2s/tx")
            t_end = time.monotonic() + 10
            while not pub.matching_status.matching and time.monotonic() < t_end:
                time.sleep(0.01)
            time.sleep(0.5)
            msg = StateMsg(kind="m2s", seq=0, k=0, t_ns=0)
            loop = RateLoop(period_ns=int(1e9 / rate_hz))
            loop.start()
            for i in range(n):
                msg.seq, msg.k = i, loop.wait()
                msg.t_ns = time.time_ns()
                pub.put(encode(msg))
            out, _ = sink.communicate(timeout=60)
            res = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
        finally:
            if session is not None:
                close_session(session, pub)
            if sink is not None and sink.poll() is None:
                sink.kill()
            relay.send_signal(signal.SIGTERM)
            relay.communicate(timeout=30)
        st = relay_stats(tmp)
        delay_by_seq = {m["seq"]: m["delay_ns"][0]
                        for _, m in read_mcap(Path(tmp) / "relay.mcap").topics["/link/m2s"]
                        if m["delay_ns"]}
    d = np.asarray(res["delays_ns"], dtype=np.float64)
    cfg = np.asarray([delay_by_seq.get(s, np.nan) for s in res["seqs"]], dtype=np.float64)
    m2s = st["m2s"]
    return {
        "delay_ms": delay_ms, "lowlatency": lowlatency, "sent": n,
        "received": len(res["seqs"]),
        "oneway_ms": _pct(d, 1e-6),
        "excess_us": _pct(d - cfg, 1e-3),
        "release_err_us": {"p50": m2s["release_err_p50_us"], "p99": m2s["release_err_p99_us"],
                           "max": m2s["release_err_max_us"]},
        "sender_loop": loop.stats.summary(),
    }


def bench_relay(delays_ms: tuple[float, ...] = (0.0, 100.0), n: int = 3000,
                lowlatency: bool = False, rt_priority: int = 0) -> dict[str, Any]:
    """:func:`bench_one` for each delay, plus the hypervisor steal-time fraction."""
    from common.realtime.rate_loop import cpu_times, steal_time_fraction

    before = cpu_times()
    runs = [bench_one(dm, n, lowlatency=lowlatency, rt_priority=rt_priority)
            for dm in delays_ms]
    return {"runs": runs, "steal_frac": steal_time_fraction(before)}


def main(argv: list[str] | None = None) -> int:
    """``python -m netem.relay_bench``: print :func:`bench_relay` as JSON."""
    ap = argparse.ArgumentParser(prog="python -m netem.relay_bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--delays-ms", default="0,100")
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--rt", type=int, default=0, help="relay SCHED_FIFO priority (0: off)")
    a = ap.parse_args(argv)
    delays = tuple(float(x) for x in a.delays_ms.split(",") if x)
    print(json.dumps(bench_relay(delays, a.n, a.lowlatency, a.rt), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
