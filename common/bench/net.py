"""``teleop bench net``: the three real-time programs together, relay delay 0 ms.

Runs relay + slave + master (:func:`common.realtime.launcher.run_up`) on the paper scenario
(``--scenario``: another one, e.g. an arm from a URDF) with
``link.*.delay_ms = 0`` for ``duration`` seconds and reports, from their MCAP logs:

* ``loop``: per program ``lateness_p50_us``, ``lateness_p99_us``, ``lateness_p999_us``,
  ``lateness_max_us``, ``missed_frac``. Master and slave: their 1 kHz loop
  (``/<role>/loop``; missed = ticks run late to catch up). The relay has no fixed-rate
  loop; its figure is its scheduler's release lateness (actual minus intended release
  of every packet), ``missed_frac`` the fraction of releases more than 1 ms late;
* ``transport_0ms``: one-way delay master -> relay -> slave and back (two Zenoh hops,
  on the shared clock) from the sender's hand-off of the sample to Zenoh (just before
  encode and ``put``, where the floor's bare publisher stamps) to the receiver's
  subscriber callback, ``p50_us``, ``p99_us``, ``max_us``, per direction under
  ``by_direction``; ``transport_0ms.sample_age``: the same from the sample's own time
  stamp, the start of the sender's tick (the delay the receiver measures and the
  predictors compensate), which adds the sender's sensing, external torque,
  ``begin_tick`` and message building before the hand-off (``stages.send``);
* ``transport_0ms.floor_p50_us``, ``floor_p99_us`` and ``ratio_to_floor.{p50,p99}``: the
  same two hops with nothing of the project in between (Python publisher -> Python
  process republishing in its subscriber callback -> Python subscriber, same transport
  settings and priority; :mod:`common.bench.zenoh_floor`), measured in the same run
  before and after the programs run (while they are not running), best of the two;
  ``sample_age.ratio_to_floor`` divides the sample age by the same floor;
* ``loop_floor``: the loops' floor (:mod:`common.bench.loop_floor`): two bare 1 kHz loops
  at once, with the programs' period, spin and priority and no work in the tick, before
  and after the programs run; the worse loop of each measurement and, as ``loop_floor``'s
  own figures, the better of the two measurements. ``loop.<master|slave>.ratio_to_floor``
  = the program's figure / the floor's (``p99``, and ``missed`` where the floor missed
  any tick): on a machine that takes the CPU away for milliseconds, a loop doing nothing
  misses ticks too;
* ``stages``: where the transport time goes, per message matched by sequence number
  in the senders' loop logs (``send_us``), the relay's and the receivers' logs: ``send``
  (the sample's stamp -> its hand-off to Zenoh), ``hop1`` (the hand-off -> the relay's
  subscriber callback), ``relay`` (that callback -> the copy is published:
  the link model's decision, and at 0 ms the publish from the callback itself; a
  delayed copy waits for the scheduler thread's sleep and spin), ``hop2`` (relay publish ->
  the receiver's callback) and ``drain`` (receiver's callback -> the start of the
  receiver's next 1 ms tick, which reads it: not part of the transport figure, but
  the control sees the sample only then); p50/p99 in us;
* ``relay_release_error``: ``p50_us``, ``p99_us`` (and ``p999_us``, ``max_us``);
* ``rss_mb``: peak resident memory per program (the programs' own ru_maxrss, or VmHWM
  sampled by the launcher for the relay);
* ``cpu_ms_per_s``: CPU use per program, ms of CPU per second of run, its threads
  included (the Zenoh and writer-feeding threads), ``log_writers`` (the programs' MCAP
  writer processes together) and ``total`` (1000 = one core), from ``/proc`` over the run
  after its first second (:mod:`common.realtime.proc_cpu`; ``cpu_window_s`` the window);
* ``cpu_floor``: the CPU floor (:mod:`common.bench.cpu_floor`): the scenario's two arms
  stepped at 1 kHz by bare loops that pack, put and unpack their state through a bare
  republisher, with the programs' spin, priority and transport and nothing of the
  project, before and after the programs run; the measurement with the lower total, and
  ``cpu_floor.ratio_to_floor``: each program's CPU over its bare counterpart's, and
  ``total`` (the programs and their log writers over the floor's three processes). The
  absolute figures are the machine's as much as the code's (the same code's CPU varies by
  10-40 % within an hour on the 2-vCPU development machine); the ratio travels;
* ``cpu_us_per_tick``: each side's CPU per tick split by where it goes (the tick's steps,
  physics, logs, spin and sleep, the other threads: the runner's ``CpuSplit``, over the
  whole loop, from the programs' own CPU clocks);
* ``steal_frac``: CPU time taken by the hypervisor during the run (``/proc/stat``),
  plus ``cpus`` and the loss/reject counts.

Numbers are reported, never asserted; the machine is shared and noisy, and the same
configuration varies by a factor of two or more between runs. On the 2-vCPU development
machine, quiet, with the defaults (SCHED_FIFO 50 for the loops, 51 for the subscriber
callbacks within their budget, 100 us spin), seven runs: loop p99 20-153 us, 0.0-0.07 %
of ticks caught up late (0.25-0.42 % in three runs with a stall of 23-55 ms of the whole
machine), transport p50 360-430 us and p99 1.1-1.4 ms (1.10-1.29 / 2.39-3.10 times the
floor), relay release error p99 115-133 us; without SCHED_FIFO (``--rt-priority 0``) an
earlier round measured 0.5-0.6 % of ticks late and p99 0.5-0.7 ms. See
docs/benchmarks.md.
"""

from __future__ import annotations

import importlib.util
import json
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.logs.live import DEFAULT_RATE_HZ
from common.logs.mcap_read import empty_table, read_mcap
from common.net.peer_link import KIND, PEER
from common.net.zenoh_io import free_port
from common.realtime import DEFAULT_SPIN_US
from common.realtime.launcher import UpOptions, run_up
from common.realtime.rate_loop import cpu_times, steal_time_fraction
from common.review.network import empty_rx, loop_summary, loop_table, rx_summary
from common.review.run_data import LOOP_TABLE, load_run

LOOP_KEYS = ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us",
             "missed_frac")


def _pcts_us(x: np.ndarray) -> dict[str, float]:
    if not x.size:
        return {"p50_us": float("nan"), "p99_us": float("nan"), "p999_us": float("nan"),
                "max_us": float("nan")}
    p50, p99, p999 = np.percentile(x, [50, 99, 99.9])
    return {"p50_us": float(p50), "p99_us": float(p99), "p999_us": float(p999),
            "max_us": float(x.max())}


def send_us_by_k(side: Any, role: str) -> np.ndarray:
    """A program's ``send_us`` (its sample's stamp -> the hand-off to the transport) by
    tick k, the index; NaN for a tick it did not log (or a log from before the field)."""
    timing = loop_table(side, role)
    if timing is None or not len(timing["k"]):
        return np.zeros(0)
    k = np.asarray(timing["k"], dtype=np.int64)
    ok = k >= 0
    out = np.full(int(k[ok].max()) + 1 if ok.any() else 0, np.nan)
    out[k[ok]] = np.asarray(timing["send_us"], dtype=float)[ok]
    return out


def _at(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values[index]``, NaN where the index is outside ``values``."""
    inside = (index >= 0) & (index < values.size)
    out = np.full(index.shape, np.nan)
    out[inside] = values[index[inside]]
    return out


#: the parts of a side's CPU per tick that the table prints (RealtimeRunner's CpuSplit)
CPU_SPLIT_NAMES = ("steps", "physics", "logs", "spin_sleep", "other_threads", "process")


def analyse(out: Path, rss: dict[str, Any] | None = None) -> dict[str, Any]:
    """The benchmark figures of a finished run folder.

    ``transport_0ms`` is timed from the sender's hand-off to the transport (encode and
    ``put``), where the floor's bare publisher stamps its samples; ``sample_age`` is the
    same from the sample's own stamp (the start of the sender's tick: what the receiver
    measures as the delay), which adds the sender's sensing and controller work before
    the hand-off (``stages.send``)."""
    run = load_run(out)
    sides = {"master": run.master, "slave": run.slave_raw}
    send_us = {role: send_us_by_k(side, role) for role, side in sides.items()}
    loop: dict[str, Any] = {}
    ages: dict[str, np.ndarray] = {}
    delays: dict[str, np.ndarray] = {}
    messages: dict[str, Any] = {}
    for role, side in sides.items():
        timing = loop_table(side, role)
        summ = loop_summary(timing if timing is not None else empty_table(LOOP_TABLE))
        loop[role] = {k: summ[k] for k in LOOP_KEYS} | {"missed_ticks": summ["missed_ticks"]}
        rx = side.tables.get(f"/{role}/rx") or empty_rx()
        peer_role = PEER[role]
        d = KIND[peer_role]  # the direction this side receives
        accepted = rx["accepted"]
        us = rx["delay_s"][accepted] * 1e6
        handoff = us - _at(send_us[peer_role], rx["seq"][accepted])  # the sender's seq = k
        ages[d] = us[np.isfinite(us)]
        delays[d] = handoff[np.isfinite(handoff)]
        messages[role] = rx_summary(rx, len(sides[peer_role].t))
    relay_msgs = read_mcap(out / "relay.mcap").topics
    errs = np.array([e / 1e3 for d in ("m2s", "s2m")
                     for _, m in relay_msgs.get(f"/link/{d}", []) for e in m["release_error_ns"]])
    rel = _pcts_us(errs)
    loop["relay"] = {"lateness_p50_us": rel["p50_us"], "lateness_p99_us": rel["p99_us"],
                     "lateness_p999_us": rel["p999_us"], "lateness_max_us": rel["max_us"],
                     "missed_frac": float(np.mean(errs > 1000.0)) if errs.size else 0.0,
                     "source": "release lateness (no fixed-rate loop)"}

    def figures(per_direction: dict[str, np.ndarray]) -> dict[str, Any]:
        both = np.concatenate([per_direction["m2s"], per_direction["s2m"]])
        fig: dict[str, Any] = {k: v for k, v in _pcts_us(both).items() if k != "p999_us"}
        fig["by_direction"] = {d: _pcts_us(x) for d, x in per_direction.items()}
        return fig

    transport = figures(delays)
    transport["sample_age"] = figures(ages)
    return {"loop": loop, "transport_0ms": transport, "relay_release_error": rel,
            "stages": transport_stages(sides, relay_msgs, send_us), "rss_mb": dict(rss or {}),
            "messages": messages}


def transport_stages(sides: dict[str, Any], relay_msgs: dict[str, list],
                     send_us: dict[str, np.ndarray]) -> dict[str, Any]:
    """p50/p99 [us] of each stage a message passes (see the module doc), both directions;
    ``send_us``: each sender's :func:`send_us_by_k`."""
    parts: dict[str, list[np.ndarray]] = {"send": [], "hop1": [], "relay": [], "hop2": [],
                                          "drain": []}
    for role, side in sides.items():
        d = KIND[PEER[role]]  # the direction this side receives
        sender = send_us[PEER[role]]
        released = {m["seq"]: (m["t_arrival_ns"], m["actual_release_ns"][0])
                    for _, m in relay_msgs.get(f"/link/{d}", [])
                    if m["seq"] is not None and m["actual_release_ns"]}
        t0_ns = int(side.metadata.get("t0_ns", 0) or 0)
        rx = side.tables.get(f"/{role}/rx") or empty_rx()
        rows = [(t_send, *released[seq], t_recv, t, seq) for seq, t_send, t_recv, t, ok
                in zip(rx["seq"].tolist(), rx["t_send_ns"].tolist(), rx["t_recv_ns"].tolist(),
                       rx["t"].tolist(), rx["accepted"].tolist(), strict=True)
                if ok and seq in released]
        if not rows:
            continue
        a = np.array(rows, dtype=np.float64)
        send = _at(sender, a[:, 5].astype(np.int64))
        known = np.isfinite(send)
        parts["send"].append(send[known])
        parts["hop1"].append((a[known, 1] - a[known, 0]) / 1e3 - send[known])
        parts["relay"].append((a[:, 2] - a[:, 1]) / 1e3)
        parts["hop2"].append((a[:, 3] - a[:, 2]) / 1e3)
        if t0_ns:  # the tick that read it started at t0 + k dt + its lateness
            timing = loop_table(side, role)
            late = (dict(zip(timing["k"].tolist(), timing["lateness_us"].tolist(), strict=True))
                    if timing is not None else {})
            k = np.round(a[:, 4] * 1e3).astype(np.int64)
            late_us = np.array([late.get(int(i), 0.0) for i in k])
            parts["drain"].append((t0_ns + np.round(a[:, 4] * 1e9) - a[:, 3]) / 1e3 + late_us)
    out: dict[str, Any] = {}
    for name, xs in parts.items():
        x = np.concatenate(xs) if xs else np.array([])
        out[name] = {"p50_us": float(np.percentile(x, 50)) if x.size else float("nan"),
                     "p99_us": float(np.percentile(x, 99)) if x.size else float("nan")}
    return out


def _live_watcher(port: int, stop: threading.Event, got: dict[str, Any]) -> None:
    """A Foxglove client subscribed to every live topic of both arms until ``stop``."""
    from common.bench.foxglove_client import collect
    from common.logs.live import live_topics

    topics = set(live_topics("master")) | set(live_topics("slave"))
    deadline = time.monotonic() + 60.0
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            got.update(collect(f"ws://127.0.0.1:{port}", topics, want=10**9, timeout=3600,
                               stop=stop))
            return
        except OSError:  # the server is not up yet
            stop.wait(0.2)


def bench_net(duration: float = 15.0, out: Path | None = None, lowlatency: bool = True,
              rt_priority: int = 0, spin_us: float = DEFAULT_SPIN_US, live: bool = False,
              transport_floor: bool = True, scenario: str = "paper-sim") -> dict[str, Any]:
    """Run the benchmark (``duration`` seconds of real time plus start-up); with ``live``
    the live view runs (``teleop up --live``) and, if the ``websockets`` package is
    installed, a Foxglove client subscribes to all its topics. ``transport_floor``: also
    measure bare Zenoh's latency, the bare loops and the CPU of bare arms before and after
    (the floors).
    ``scenario``: the run's scenario (its links set to 0 ms), e.g. an arm from a URDF."""
    from common.bench.cpu_floor import measure_cpu_floor
    from common.bench.loop_floor import measure_loop_floor
    from common.bench.zenoh_floor import measure_floor

    overrides = ["link.m2s.delay_ms=0", "link.s2m.delay_ms=0"]
    floor_n = int(min(5.0, max(1.0, duration / 3)) * 1000)
    cpu_floor_s = min(6.0, max(3.0, duration / 2))  # a CPU window of 2-5 s

    floors: list[dict[str, Any]] = []  # the transport's, before and after the run
    loop_floors: list[dict[str, Any]] = []  # the loops', likewise
    cpu_floors: list[dict[str, Any]] = []  # the CPU of bare arms and a republisher, likewise

    def measure_floors() -> None:
        floors.append(measure_floor(floor_n, lowlatency=lowlatency, rt_priority=rt_priority))
        loop_floors.append(measure_loop_floor(floor_n / 1000, rt_priority, spin_us))
        cpu_floors.append(measure_cpu_floor(scenario, cpu_floor_s, rt_priority, spin_us,
                                            lowlatency))

    if transport_floor:
        measure_floors()
    before = cpu_times()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out) if out else Path(tmp)
        port = free_port() if live else 0
        stop, watched = threading.Event(), {}
        watcher = None
        if live and importlib.util.find_spec("websockets") is not None:
            watcher = threading.Thread(target=_live_watcher, args=(port, stop, watched),
                                       daemon=True)
            watcher.start()
        try:
            res = run_up(UpOptions(scenario=scenario, overrides=overrides,
                                   duration=duration, out=folder, start_delay_s=3.0,
                                   lowlatency=lowlatency, rt_priority=rt_priority,
                                   spin_us=spin_us, quiet=True, review=False, live=live,
                                   live_port=port))
        finally:
            stop.set()
            if watcher is not None:
                watcher.join(10)
        result: dict[str, Any] = {"benchmark": "net", "scenario": scenario,
                                  "duration_s": duration,
                                  "lowlatency": lowlatency, "rt_priority": rt_priority,
                                  "spin_us": spin_us, "live": live}
        if live:
            result["live_client_messages"] = sum(watched.get("counts", {}).values()) \
                if watcher is not None else None
            # CPU time of each program's publishing thread per second of run
            result["live_thread_cpu_ms_per_s"] = {
                role: summ["live"]["cpu_s"] * 1e3 / duration
                for role, summ in res["summaries"].items() if "live" in summ}
        result.update(analyse(folder, res["rss_mb"]))
        result["cpu_ms_per_s"] = res.get("cpu_ms_per_s", {})
        result["cpu_window_s"] = res.get("cpu_window_s", 0.0)
        # each side's CPU per tick, split by where it goes (the runner's CpuSplit)
        result["cpu_us_per_tick"] = {role: summ["cpu_us_per_tick"]
                                     for role, summ in res["summaries"].items()
                                     if "cpu_us_per_tick" in summ}
    result["steal_frac"] = steal_time_fraction(before)
    if transport_floor:
        measure_floors()
        result["loop_floor"] = loop_floor_figures(loop_floors)
        for role in ("master", "slave"):
            result["loop"][role]["ratio_to_floor"] = loop_ratios(result["loop"][role],
                                                                 result["loop_floor"])
        t = result["transport_0ms"]
        t["floor_p50_us"] = min(f["p50_us"] for f in floors)
        t["floor_p99_us"] = min(f["p99_us"] for f in floors)
        t["ratio_to_floor"] = {"p50": t["p50_us"] / t["floor_p50_us"],
                               "p99": t["p99_us"] / t["floor_p99_us"]}
        age = t["sample_age"]
        age["ratio_to_floor"] = {"p50": age["p50_us"] / t["floor_p50_us"],
                                 "p99": age["p99_us"] / t["floor_p99_us"]}
        t["floor_runs"] = floors
        result["cpu_floor"] = cpu_floor_figures(cpu_floors, result["cpu_ms_per_s"])
    result["cpus"] = os.cpu_count()
    result["exit_codes"] = res["exit_codes"]
    return result


def loop_floor_figures(measurements: list[dict[str, Any]]) -> dict[str, Any]:
    """The loop floor: the better of the measurements, figure by figure (each measurement
    is its worse loop's), and every measurement (``runs``)."""
    return {"lateness_p99_us": min(m["lateness_p99_us"] for m in measurements),
            "missed_frac": min(m["missed_frac"] for m in measurements),
            "runs": measurements}


def cpu_floor_figures(measurements: list[dict[str, Any]],
                      program: dict[str, float | None]) -> dict[str, Any]:
    """The CPU floor: the measurement with the lower total (:mod:`common.bench.cpu_floor`),
    every measurement (``runs``), and the programs' CPU over it (``ratio_to_floor``: each
    program's over its bare counterpart's, ``total`` the programs' with their log writers
    over the floor's three processes; None where a figure is missing)."""
    best = min(measurements, key=lambda m: m["cpu_ms_per_s"]["total"] or float("inf"))
    floor = best["cpu_ms_per_s"]
    ratios: dict[str, float | None] = {}
    for name in ("master", "slave", "relay", "total"):
        x, f = program.get(name), floor.get(name)
        ratios[name] = x / f if x is not None and f else None
    return {"cpu_ms_per_s": floor, "cpu_window_s": best["cpu_window_s"],
            "ratio_to_floor": ratios, "runs": measurements}


def loop_ratios(program: dict[str, Any], floor: dict[str, Any]) -> dict[str, float | None]:
    """A program's loop figures over the floor's (None where the floor is 0)."""
    p99, missed = floor["lateness_p99_us"], floor["missed_frac"]
    return {"p99": program["lateness_p99_us"] / p99 if p99 > 0 else None,
            "missed": program["missed_frac"] / missed if missed > 0 else None}


def print_net_table(r: dict[str, Any]) -> None:
    """The benchmark as a readable table."""
    print(f"  net benchmark: {r.get('scenario', 'paper-sim')}, {r['duration_s']:g} s, relay "
          f"0 ms, {r['cpus']} CPUs, steal "
          f"{(r['steal_frac'] or 0) * 100:.2f} %")
    cpu = r.get("cpu_ms_per_s") or {}
    print(f"  {'loop lateness [us]':<22}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}"
          f"{'missed':>9}{'rss MB':>8}{'CPU ms/s':>10}")
    for name in ("master", "slave", "relay"):
        lp = r["loop"][name]
        rss = r["rss_mb"].get(name)
        print(f"  {name:<22}{lp['lateness_p50_us']:9.1f}{lp['lateness_p99_us']:9.1f}"
              f"{lp['lateness_p999_us']:9.1f}{lp['lateness_max_us']:9.0f}"
              f"{lp['missed_frac'] * 100:8.2f}%"
              f"{'       -' if rss is None else format(rss, '8.1f')}{_ms(cpu.get(name))}")
    if cpu:
        print(f"  {'log writers':<22}{'':>53}{_ms(cpu.get('log_writers'))}")
        print(f"  {'all programs':<22}{'':>53}{_ms(cpu.get('total'))}   (1000 ms/s = one "
              f"core; over {r.get('cpu_window_s', 0):.1f} s from /proc)")
    if cpu and "cpu_floor" in r:
        cf = r["cpu_floor"]
        f, ratio = cf["cpu_ms_per_s"], cf["ratio_to_floor"]
        print(f"  {'floor (bare arms)':<22}  CPU ms/s: master {_ms(f.get('master'), 0)}, slave "
              f"{_ms(f.get('slave'), 0)}, republisher {_ms(f.get('relay'), 0)}; all "
              f"{_ms(f.get('total'), 0)}; ratio all programs / floor {_ratio(ratio['total'])} "
              f"(master {_ratio(ratio['master'])}, slave {_ratio(ratio['slave'])}, relay "
              f"{_ratio(ratio['relay'])})")
    for role, split in (r.get("cpu_us_per_tick") or {}).items():
        print(f"  {role + ' CPU us/tick':<22} " + ", ".join(
            f"{name} {split[name]:.0f}" for name in CPU_SPLIT_NAMES if name in split))
    if "loop_floor" in r:
        lf = r["loop_floor"]
        ratios = {role: r["loop"][role]["ratio_to_floor"] for role in ("master", "slave")}
        print(f"  {'floor (bare loops)':<22}{'':>9}{lf['lateness_p99_us']:9.1f}{'':>18}"
              f"{lf['missed_frac'] * 100:8.2f}%   ratio p99 / missed: " + ", ".join(
                  f"{role} {_ratio(x['p99'])} / {_ratio(x['missed'])}"
                  for role, x in ratios.items()))
    t = r["transport_0ms"]
    age = t["sample_age"]
    print(f"  transport 0 ms (2 hops)  p50 {t['p50_us']:.0f} us, p99 {t['p99_us']:.0f} us, "
          f"max {t['max_us']:.0f} us (from the hand-off to Zenoh)")
    print(f"  sample age at arrival    p50 {age['p50_us']:.0f} us, p99 {age['p99_us']:.0f} us, "
          f"max {age['max_us']:.0f} us (from the sample's stamp)")
    if "floor_p50_us" in t:
        print(f"  floor (republisher)      p50 {t['floor_p50_us']:.0f} us, p99 "
              f"{t['floor_p99_us']:.0f} us; ratio p50 {t['ratio_to_floor']['p50']:.2f}, "
              f"p99 {t['ratio_to_floor']['p99']:.2f} (sample age: "
              f"{age['ratio_to_floor']['p50']:.2f}, {age['ratio_to_floor']['p99']:.2f})")
    st = r["stages"]
    print("  stages p50 / p99 [us]    " + ", ".join(
        f"{name} {v['p50_us']:.0f} / {v['p99_us']:.0f}" for name, v in st.items()))
    e = r["relay_release_error"]
    print(f"  relay release error      p50 {e['p50_us']:.1f} us, p99 {e['p99_us']:.1f} us")
    for role, m in r["messages"].items():
        print(f"  {role} received          {m['received']} of {m['sent']}, lost {m['lost']}, "
              f"rejected {m['rejected']}")


def _ms(x: float | None, width: int = 10) -> str:
    """A CPU figure [ms/s], right-aligned in ``width`` (the table's last column)."""
    return f"{'-':>{width}}" if x is None else f"{x:{width}.0f}"


def _ratio(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def bench_live(duration: float, pairs: int, **kw: Any) -> dict[str, Any]:
    """The loop lateness without and with the live view: ``pairs`` runs of each,
    alternating (off first), same settings otherwise; per role the median p50/p99 of
    both and ``p99_ratio`` = with / without (the floor is the run without)."""
    runs: dict[str, list[dict[str, Any]]] = {"off": [], "on": []}
    for _ in range(max(1, pairs)):
        for mode in ("off", "on"):
            runs[mode].append(bench_net(duration=duration, live=mode == "on",
                                        transport_floor=False, **kw))
    out: dict[str, Any] = {"benchmark": "net-live", "duration_s": duration, "pairs": pairs,
                           "live_rate_hz": DEFAULT_RATE_HZ, "cpus": os.cpu_count(),
                           "live_client_messages": [r.get("live_client_messages")
                                                    for r in runs["on"]],
                           "live_thread_cpu_ms_per_s": [r.get("live_thread_cpu_ms_per_s")
                                                        for r in runs["on"]]}
    for role in ("master", "slave"):
        row: dict[str, Any] = {}
        for mode in ("off", "on"):
            for key in ("lateness_p50_us", "lateness_p99_us", "missed_frac"):
                row[f"{key}_{mode}"] = float(np.median([r["loop"][role][key]
                                                        for r in runs[mode]]))
        row["p99_ratio"] = row["lateness_p99_us_on"] / row["lateness_p99_us_off"]
        out[role] = row
    out["runs"] = runs
    return out


def print_live_table(r: dict[str, Any]) -> None:
    """The live-view benchmark as a readable table."""
    print(f"  live-view cost: {r['pairs']} x {r['duration_s']:g} s without / with the live "
          f"view ({r['live_rate_hz']:g} Hz, client messages {r['live_client_messages']}), "
          f"{r['cpus']} CPUs")
    print(f"  live thread CPU [ms per s of run]: {r['live_thread_cpu_ms_per_s']}")
    print(f"  {'loop lateness [us]':<20}{'p50 off':>9}{'p50 on':>9}{'p99 off':>9}"
          f"{'p99 on':>9}{'ratio':>8}")
    for role in ("master", "slave"):
        x = r[role]
        print(f"  {role:<20}{x['lateness_p50_us_off']:9.1f}{x['lateness_p50_us_on']:9.1f}"
              f"{x['lateness_p99_us_off']:9.1f}{x['lateness_p99_us_on']:9.1f}"
              f"{x['p99_ratio']:8.2f}")


def cmd_bench_net(args: Any) -> int:
    """``teleop bench net`` (``--live``: without and with the live view)."""
    kw = {"lowlatency": getattr(args, "lowlatency", True),
          "rt_priority": getattr(args, "rt_priority", 0) or 0,
          "spin_us": getattr(args, "spin_us", DEFAULT_SPIN_US),
          "scenario": getattr(args, "scenario", "paper-sim") or "paper-sim"}
    if getattr(args, "live", False):
        from common.logs.live import LiveUnavailable, foxglove_available

        if not foxglove_available():
            raise LiveUnavailable("bench net --live needs the optional foxglove-sdk package: "
                                  "pip install -e '.[live]'")
        result = bench_live(args.duration or 15.0, args.repeats, **kw)
        print_table = print_live_table
    else:
        result = bench_net(duration=args.duration or 15.0, **kw)
        print_table = print_net_table
    text = json.dumps(result, indent=2)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text + "\n")
    if args.json:
        print(text)
    else:
        print_table(result)
    return 0
