"""The transport floor of ``teleop bench net``: Zenoh's own latency through a republisher.

Three Python processes on loopback, with the transport settings of a real run (peer
mode, explicit endpoints, Zenoh's lowlatency transport when asked, congestion control
BLOCK, SCHED_FIFO where permitted): this process publishes encoded ``StateMsg``
samples at 1 kHz (stamped with ``time.time_ns()`` just before encode and ``put``, the
instant the master and slave log as their hand-off to the transport); a *republisher*
process (in the relay's place: it listens, the others connect) puts every payload it
receives on a second key from inside its subscriber callback; a subscriber process
(``python -m common.bench.transport sink``) stamps each arrival in its callback. The
one-way delay is ``t_recv - t_send`` on the shared clock, over the same two Zenoh hops
as master -> relay -> slave, with nothing of the project in between: the floor the
project's transport figure is divided by.

Run as ``python -m common.bench.zenoh_floor --listen ENDPOINT --rx KEY --tx KEY`` it is
the republisher (prints ``ready``, exits when its standard input closes); ``--rx`` and
``--tx`` repeated in pairs republish several keys from one session (the CPU floor's two
directions, :mod:`common.bench.cpu_floor`).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from typing import Any

import numpy as np

from common.compiled import tree_env

FLOOR_TX = "teleop/floor/tx"
FLOOR_RX = "teleop/floor/rx"


def _republisher_main(argv: list[str]) -> int:
    import zenoh

    from common.net.zenoh_io import close_session, declare_state_publisher, make_config
    from common.realtime.rate_loop import set_timer_slack, try_realtime

    ap = argparse.ArgumentParser(prog="zenoh_floor")
    ap.add_argument("--listen", required=True)
    ap.add_argument("--rx", action="append",
                    help=f"key to subscribe to (repeated: one per --tx; default {FLOOR_TX})")
    ap.add_argument("--tx", action="append",
                    help=f"key to republish the --rx of the same place on (default {FLOOR_RX})")
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--rt", type=int, default=0, help="SCHED_FIFO priority (0: off)")
    a = ap.parse_args(argv)
    rx, tx = a.rx or [FLOOR_TX], a.tx or [FLOOR_RX]
    if len(rx) != len(tx):
        ap.error(f"{len(rx)} --rx for {len(tx)} --tx: give them in pairs")
    sys.setswitchinterval(1e-4)  # as the relay
    set_timer_slack(1)
    if a.rt:
        try_realtime(a.rt)
    session = zenoh.open(make_config(listen=[a.listen], lowlatency=a.lowlatency))
    entities: list[Any] = []
    for rx_key, tx_key in zip(rx, tx, strict=True):
        pub = declare_state_publisher(session, tx_key)

        def republish(sample: zenoh.Sample, put: Any = pub.put) -> None:
            put(sample.payload.to_bytes())

        entities += [session.declare_subscriber(rx_key, republish), pub]
    print("ready", flush=True)
    try:
        sys.stdin.read()  # until the parent closes the pipe (or dies)
    finally:
        close_session(session, *entities)
    return 0


def measure_floor(n: int = 5000, rate_hz: float = 1000.0, lowlatency: bool = True,
                  rt_priority: int = 0, warmup: int = 200) -> dict[str, Any]:
    """One-way delay publisher -> republisher -> subscriber; percentiles in us.

    ``n`` samples at ``rate_hz`` after ``warmup`` samples that are not counted.
    """
    from common.bench.transport import sink_result, spawn_sink
    from common.net.wire import StateMsg, encode
    from common.net.zenoh_io import (
        close_session,
        declare_state_publisher,
        free_port,
        make_config,
        open_session,
    )
    from common.realtime.rate_loop import RateLoop, reset_scheduler, try_realtime

    ep = f"tcp/127.0.0.1:{free_port()}"
    env = tree_env()
    cmd = [sys.executable, "-m", "common.bench.zenoh_floor", "--listen", ep]
    if lowlatency:
        cmd.append("--lowlatency")
    if rt_priority:
        cmd += ["--rt", str(rt_priority)]
    rep = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                           env=env)
    sink = session = pub = None
    rt_msg = ""
    try:
        assert rep.stdout is not None
        line = rep.stdout.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"floor republisher did not start (got {line!r})")
        total = n + warmup
        # own listen ports (a session without one would listen on Zenoh's default port)
        sink = spawn_sink(FLOOR_RX, total, listen=[f"tcp/127.0.0.1:{free_port()}"],
                          connect=[ep], lowlatency=lowlatency, rt_priority=rt_priority)
        session = open_session(make_config(listen=[f"tcp/127.0.0.1:{free_port()}"],
                                           connect=[ep], lowlatency=lowlatency))
        pub = declare_state_publisher(session, FLOOR_TX)
        t_end = time.monotonic() + 10.0
        while not pub.matching_status and time.monotonic() < t_end:
            time.sleep(0.01)
        if not pub.matching_status:
            raise RuntimeError("floor republisher not matched")
        time.sleep(0.3)  # the republisher's publisher meets the sink
        if rt_priority:
            rt_msg = try_realtime(rt_priority)
        msg = StateMsg(kind="m2s", seq=0, k=0, t_ns=0, r=[0.1, 0.2], q_d=[0.3, 0.4],
                       qd_d=[0.5, 0.6], tau=[0.7, 0.8], q=[0.9, 1.0], qd=[1.1, 1.2],
                       peer_delay_steps=0, peer_seq=0)
        loop = RateLoop(period_ns=int(1e9 / rate_hz), spin_ns=100_000)
        loop.start()
        for i in range(total):
            k = loop.wait()
            msg.seq, msg.k, msg.t_ns = i, k, time.time_ns()
            pub.put(encode(msg))
        if rt_priority:
            reset_scheduler()
        res = sink_result(sink)
    finally:
        if session is not None:
            close_session(session, pub)
        for proc in (sink, rep):
            if proc is not None and proc.poll() is None:
                if proc is rep and rep.stdin is not None:
                    rep.stdin.close()
                    try:
                        rep.wait(5.0)
                        continue
                    except subprocess.TimeoutExpired:
                        pass
                proc.kill()
                proc.wait()
    delays = np.array([d for s, d in zip(res["seqs"], res["delays_ns"], strict=True)
                       if s >= warmup], dtype=np.float64) / 1e3
    out: dict[str, Any] = {"sent": n, "received": int(delays.size), "lowlatency": lowlatency,
                           "realtime": rt_msg or "off"}
    if delays.size:
        p50, p99, p999 = np.percentile(delays, [50, 99, 99.9])
        out.update(p50_us=float(p50), p99_us=float(p99), p999_us=float(p999),
                   max_us=float(delays.max()))
    else:
        out.update(p50_us=float("nan"), p99_us=float("nan"), p999_us=float("nan"),
                   max_us=float("nan"))
    return out


if __name__ == "__main__":
    sys.exit(_republisher_main(sys.argv[1:]))
