"""The CPU floor of ``teleop bench net``: two 1 kHz arms and a relay with the bare libraries.

``teleop bench net`` reports each program's CPU (ms of CPU per second of run, from
``/proc``); this module measures, in the same run, what the same traffic and the same
physics cost with nothing of the project in between, so that the figure can be compared
across machines as a ratio (a 2-vCPU virtual machine's speed alone varies by 10-40 %
within an hour: the same PyBullet step costs 36-52 us a tick).

Three processes, as ``teleop up`` starts them:

* a *republisher* in the relay's place (it listens, the sides connect): the transport
  floor's (:mod:`common.bench.zenoh_floor`), one Zenoh session whose subscriber callbacks
  put every payload of each direction on its ``rx`` key;
* two *bare sides* (master, slave), each for ``seconds``: the scenario's arm in PyBullet
  as the run builds it (:func:`common.world.side.scenario_arm`: the same URDF, joints and
  torque control), the same :class:`~common.realtime.rate_loop.RateLoop` (period, spin,
  timer slack, interpreter switch interval, SCHED_FIFO priority, frozen heap), and per
  tick only the library calls a side cannot do without: read the joint states, command a
  torque, step the simulation, pack its state with msgpack (the programs' message layout
  and size) and ``put`` it, and unpack what arrived (a Python subscriber callback
  stamps and queues each arrival, as the programs' does). No controller, predictor,
  receive filter, safeguard or log.

The parent samples the three processes' CPU (all their threads) with
:class:`~common.realtime.proc_cpu.CpuMeter` from a second after the common start to the
end. :func:`measure_cpu_floor` returns ``{"master", "slave", "relay", "total"}`` in ms
per s, the window, and each side's ticks and arrivals.

Run as ``python -m common.bench.cpu_floor --role R --scenario S --connect EP --seconds
T`` it is a bare side: it prints ``ready`` when its session is up, starts its loop at the
CLOCK_MONOTONIC time it then reads on its standard input, and prints one JSON line at
the end.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import deque
from typing import Any

from common.compiled import tree_env

#: the keys of the floor's two directions: ``<dir>/tx`` from a side, ``<dir>/rx`` to it
FLOOR_PREFIX = "teleop/cpufloor"
SEND_DIR = {"master": "m2s", "slave": "s2m"}
RECV_DIR = {"master": "s2m", "slave": "m2s"}
#: CPU is sampled from this long after the common start (start-up is not counted)
SETTLE_S = 1.0


def _side_main(a: argparse.Namespace) -> int:
    import msgpack

    from common.net.zenoh_io import (
        close_session,
        declare_state_publisher,
        free_port,
        make_config,
        open_session,
    )
    from common.realtime.rate_loop import RateLoop, freeze_gc, set_timer_slack, try_realtime
    from common.scenario import load_scenario
    from common.world.quiet_pybullet import import_pybullet
    from common.world.side import scenario_arm

    pb = import_pybullet()
    sc = load_scenario(a.scenario)
    arm = scenario_arm(sc, a.role)
    body, client, joints = arm.body, arm.client, arm.joints
    get, setm, step, mode = (pb.getJointStates, pb.setJointMotorControlArray,
                             pb.stepSimulation, pb.TORQUE_CONTROL)
    # a torque that keeps the arm where the run's is (the planar arm moves in a horizontal
    # plane: no gravity to hold)
    hold = ([0.0] * len(joints) if sc.arm_model is None
            else list(sc.arm_model.gravity(list(sc.q0[a.role]))))
    session = open_session(make_config(listen=[f"tcp/127.0.0.1:{free_port()}"],
                                       connect=[a.connect], lowlatency=a.lowlatency))
    pub = declare_state_publisher(session, f"{FLOOR_PREFIX}/{SEND_DIR[a.role]}/tx")
    inbox: deque[tuple[bytes, int]] = deque()
    append, time_ns = inbox.append, time.time_ns

    def on_sample(sample: Any) -> None:  # as the programs' SampleQueue: stamp and queue
        append((sample.payload.to_bytes(), time_ns()))

    sub = session.declare_subscriber(f"{FLOOR_PREFIX}/{RECV_DIR[a.role]}/rx", on_sample)
    t_end = time.monotonic() + 10.0
    while not pub.matching_status and time.monotonic() < t_end:
        time.sleep(0.01)
    print("ready", flush=True)
    t0_mono_ns = int(sys.stdin.readline())
    set_timer_slack(1)
    sys.setswitchinterval(1e-4)
    if a.rt:
        try_realtime(a.rt)
    freeze_gc()
    put, packb, unpackb, popleft = pub.put, msgpack.packb, msgpack.unpackb, inbox.popleft
    n_ticks = int(a.seconds * 1000)
    kind = SEND_DIR[a.role]
    loop = RateLoop(period_ns=1_000_000, spin_ns=int(a.spin_us * 1e3), capacity=1)
    loop.start(t0_mono_ns)
    received = ran = 0
    try:
        while (k := loop.wait()) < n_ticks:
            states = get(body, joints, physicsClientId=client)
            q = [s[0] for s in states]
            qd = [s[1] for s in states]
            # the programs' message layout and size (common.net.wire), from what is at hand
            put(packb({"v": 1, "kd": kind, "sq": k, "k": k, "t": time_ns(), "r": q,
                       "q_d": q, "qd_d": qd, "tau": hold, "q": q, "qd": qd, "pd": 0,
                       "ps": k}, use_bin_type=True))
            while inbox:
                unpackb(popleft()[0], raw=False)
                received += 1
            setm(body, joints, mode, forces=[g - 0.1 * v for g, v in zip(hold, qd,
                                                                          strict=True)],
                 physicsClientId=client)
            step(physicsClientId=client)
            ran += 1
    finally:
        close_session(session, sub, pub)
        arm.close()
    print(json.dumps({"role": a.role, "ticks": ran, "missed": loop.missed,
                      "received": received}), flush=True)
    return 0


def measure_cpu_floor(scenario: str = "paper-sim", seconds: float = 6.0,
                      rt_priority: int = 0, spin_us: float = 50.0,
                      lowlatency: bool = True) -> dict[str, Any]:
    """Run the floor's three processes for ``seconds`` (plus start-up); their CPU in ms
    per s of the window (``cpu_ms_per_s``: ``master``, ``slave``, ``relay``, ``total``),
    the window (``cpu_window_s``) and each side's ``ticks`` run, ``missed`` (skipped by a
    late loop) and ``received``."""
    from common.net.zenoh_io import free_port
    from common.realtime.proc_cpu import CpuMeter

    ep = f"tcp/127.0.0.1:{free_port()}"
    env = tree_env()
    base = [sys.executable, "-m", "common.bench.cpu_floor"]
    common = (["--lowlatency"] if lowlatency else []) + ["--rt", str(rt_priority)]
    procs: dict[str, subprocess.Popen[str]] = {}
    try:
        pairs = [arg for d in ("m2s", "s2m")
                 for arg in ("--rx", f"{FLOOR_PREFIX}/{d}/tx", "--tx", f"{FLOOR_PREFIX}/{d}/rx")]
        procs["relay"] = subprocess.Popen(  # the transport floor's republisher, both ways
            [sys.executable, "-m", "common.bench.zenoh_floor", "--listen", ep, *pairs,
             *common], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        _expect_ready(procs["relay"], "relay")
        for role in ("master", "slave"):
            procs[role] = subprocess.Popen(
                [*base, "--role", role, "--scenario", scenario, "--connect", ep,
                 "--seconds", repr(seconds), "--spin-us", repr(spin_us), *common],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        for role in ("master", "slave"):
            _expect_ready(procs[role], role)
        start_ns = time.monotonic_ns() + 300_000_000  # both sides read it before then
        for role in ("master", "slave"):
            stdin = procs[role].stdin
            assert stdin is not None
            stdin.write(f"{start_ns}\n")
            stdin.flush()
        wall_start = time.time_ns() + (start_ns - time.monotonic_ns())
        meter = CpuMeter({r: p.pid for r, p in procs.items()},
                         start_ns=wall_start + int(SETTLE_S * 1e9),
                         end_ns=wall_start + int(seconds * 1e9) - 100_000_000)
        sides: dict[str, Any] = {}
        while procs["master"].poll() is None or procs["slave"].poll() is None:
            meter.sample()
            time.sleep(0.1)
        for role in ("master", "slave"):
            out, _ = procs[role].communicate(timeout=30)
            if procs[role].returncode != 0:
                raise RuntimeError(f"CPU floor: the bare {role} exited with "
                                   f"{procs[role].returncode}")
            sides[role] = json.loads(out.strip().splitlines()[-1])
    finally:
        relay = procs.get("relay")
        if relay is not None and relay.stdin is not None:
            relay.stdin.close()
        for p in procs.values():
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
    figures = meter.figures()
    figures.pop("log_writers", None)  # the floor writes no logs
    return {"cpu_ms_per_s": figures, "cpu_window_s": meter.window_s(), "seconds": seconds,
            "sides": sides}


def _expect_ready(proc: subprocess.Popen[str], name: str) -> None:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("ready"):
        proc.kill()
        raise RuntimeError(f"CPU floor: the bare {name} did not start (got {line!r})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cpu_floor", description="one bare side")
    ap.add_argument("--role", choices=("master", "slave"), required=True)
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--connect", required=True)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--spin-us", type=float, default=50.0)
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--rt", type=int, default=0, help="SCHED_FIFO priority (0: off)")
    return _side_main(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
