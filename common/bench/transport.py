"""One-way Zenoh transport latency between processes, and a subscriber process for tests.

- :func:`bench_transport`: one-way latency of encoded state messages between two
  processes on loopback (the bare-Zenoh figure the network benchmarks compare against);
- ``python -m common.bench.transport sink ...`` (:func:`spawn_sink`, :func:`sink_result`):
  a subscriber process that reports what it received, for tests and benchmarks.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import zenoh

from common.compiled import tree_env
from common.net.wire import StateMsg, decode, encode
from common.net.zenoh_io import (
    SampleQueue,
    close_session,
    declare_state_publisher,
    free_port,
    make_config,
    open_session,
)


def run_sink(
    key: str,
    n: int,
    *,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    lowlatency: bool = False,
    timeout_s: float = 30.0,
    idle_s: float = 1.0,
    ready: Callable[[zenoh.Session], None] | None = None,
) -> list[tuple[bytes, int]]:
    """Subscribe to ``key`` and return up to ``n`` received ``(payload, t_recv_ns)``.

    Stops after ``n`` samples, ``idle_s`` without a new sample once one arrived, or
    ``timeout_s``. ``ready(session)`` is called once the subscriber is declared.
    """
    session = open_session(make_config(listen=listen, connect=connect, lowlatency=lowlatency))
    q = SampleQueue(maxlen=n + 16)
    sub = session.declare_subscriber(key, q)
    try:
        if ready is not None:
            ready(session)
        t_end = time.monotonic() + timeout_s
        last_count, last_change = 0, time.monotonic()
        while q.count < n:
            now = time.monotonic()
            if q.count != last_count:
                last_count, last_change = q.count, now
            elif (q.count and now - last_change > idle_s) or now > t_end:
                break
            time.sleep(0.005)
    finally:
        close_session(session, sub)
    return q.drain()


def _sink_main(argv: list[str]) -> int:
    """``python -m common.bench.transport sink ...``: a subscriber process for tests and benches.

    Prints ``ready <zid>`` once subscribed, then one JSON line with ``seqs``, ``delays_ns``
    and ``rejected`` (wire reasons) of the received :class:`StateMsg`.
    """
    import argparse

    from common.net.wire import WireError
    from common.realtime.rate_loop import try_realtime

    ap = argparse.ArgumentParser(prog="python -m common.bench.transport sink")
    ap.add_argument("--key", required=True)
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--listen", action="append")
    ap.add_argument("--connect", action="append")
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--rt", type=int, default=0, help="SCHED_FIFO priority (0: off)")
    ap.add_argument("--timeout", type=float, default=30.0)
    a = ap.parse_args(argv)
    if a.rt:
        try_realtime(a.rt)

    def ready(session: zenoh.Session) -> None:
        print(f"ready {session.zid()}", flush=True)

    items = run_sink(
        a.key,
        a.n,
        listen=a.listen,
        connect=a.connect,
        lowlatency=a.lowlatency,
        timeout_s=a.timeout,
        ready=ready,
    )
    seqs, delays, rejected = [], [], []
    for data, t_recv in items:
        try:
            msg = decode(data)
        except WireError as e:
            rejected.append(e.reason)
            continue
        seqs.append(msg.seq)
        delays.append(t_recv - msg.t_ns)
    print(json.dumps({"seqs": seqs, "delays_ns": delays, "rejected": rejected}), flush=True)
    return 0


def spawn_sink(
    key: str, n: int, *, listen: list[str], lowlatency: bool = False, rt_priority: int = 0,
    connect: list[str] | None = None,
) -> subprocess.Popen[str]:
    """Start ``python -m common.bench.transport sink`` and wait for its ``ready`` line."""
    env = tree_env()
    cmd = [sys.executable, "-m", "common.bench.transport", "sink", "--key", key, "--n", str(n)]
    for ep in listen:
        cmd += ["--listen", ep]
    for ep in connect or []:
        cmd += ["--connect", ep]
    if lowlatency:
        cmd.append("--lowlatency")
    if rt_priority:
        cmd += ["--rt", str(rt_priority)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("ready"):
        proc.kill()
        raise RuntimeError(f"sink process did not start (got {line!r})")
    return proc


def sink_result(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> dict[str, Any]:
    """Wait for a :func:`spawn_sink` process and parse its JSON result line."""
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError("sink process printed no result")
    return json.loads(lines[-1])


def _bench_one(
    n: int, rate_hz: float, lowlatency: bool, express: bool, rt_priority: int
) -> dict[str, Any]:
    from common.realtime.rate_loop import RateLoop, reset_scheduler, try_realtime

    key = "teleop/bench/state"
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = spawn_sink(key, n, listen=[ep], lowlatency=lowlatency, rt_priority=rt_priority)
    session = pub = None
    rt_msg = ""
    try:
        session = open_session(make_config(connect=[ep], lowlatency=lowlatency))
        pub = declare_state_publisher(session, key, express=express)
        t_end = time.monotonic() + 10.0
        while not pub.matching_status and time.monotonic() < t_end:
            time.sleep(0.01)
        if not pub.matching_status:
            raise RuntimeError("benchmark subscriber not matched")
        time.sleep(0.1)
        if rt_priority:
            rt_msg = try_realtime(rt_priority)
        msg = StateMsg(kind="m2s", seq=0, k=0, t_ns=0)
        loop = RateLoop(period_ns=int(1e9 / rate_hz))
        loop.start()
        for i in range(n):
            k = loop.wait()
            msg.seq, msg.k, msg.t_ns = i, k, time.time_ns()
            pub.put(encode(msg))
        if rt_priority:
            reset_scheduler()
        res = sink_result(proc)
    finally:
        if session is not None:
            close_session(session, pub)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    seqs = res["seqs"]
    d = np.asarray(res["delays_ns"], dtype=np.float64) / 1e3
    p50, p99, p999 = np.percentile(d, [50, 99, 99.9]) if d.size else (np.nan,) * 3
    return {
        "lowlatency": lowlatency,
        "express": express,
        "realtime": rt_msg or "off",
        "sent": n,
        "received": len(seqs),
        "lost": n - len(set(seqs)),
        "in_order": bool(all(a < b for a, b in zip(seqs, seqs[1:], strict=False))),
        "p50_us": float(p50),
        "p99_us": float(p99),
        "p999_us": float(p999),
        "max_us": float(d.max()) if d.size else float("nan"),
        "mean_us": float(d.mean()) if d.size else float("nan"),
        "send_loop": loop.stats.summary(),
    }


def bench_transport(
    n: int = 5000,
    rate_hz: float = 1000.0,
    lowlatency: Iterable[bool] = (False, True),
    express: bool = False,
    rt_priority: int = 0,
) -> dict[str, Any]:
    """One-way latency of encoded :class:`StateMsg` between two processes on loopback.

    For each ``lowlatency`` setting a subscriber process is spawned; this process
    publishes ``n`` messages at ``rate_hz`` (congestion control BLOCK) and the delay is
    ``t_recv - t_send`` on the shared CLOCK_REALTIME, taken in the subscriber callback.
    ``rt_priority`` > 0 runs both sides under SCHED_FIFO where permitted.
    Returns ``{"default": {...}, "lowlatency": {...}, "steal_frac": f}``; each entry has
    ``p50_us``, ``p99_us``, ``p999_us``, ``max_us``, ``mean_us``, ``sent``, ``received``,
    ``lost``, ``in_order`` and the sender loop's lateness summary ``send_loop``.
    """
    from common.realtime.rate_loop import cpu_times, steal_time_fraction

    before = cpu_times()
    out: dict[str, Any] = {}
    for ll in lowlatency:
        out["lowlatency" if ll else "default"] = _bench_one(n, rate_hz, ll, express, rt_priority)
    out["steal_frac"] = steal_time_fraction(before)
    return out


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "sink":
        sys.exit(_sink_main(sys.argv[2:]))
    print(json.dumps(bench_transport(), indent=1))
