"""End-to-end real-time tests: real processes, real Zenoh on 127.0.0.1, the real relay.

* ``teleop up`` on a shortened paper scenario (200 ms each way, operator on 1..3 s),
  with malformed packets injected straight into the slave's receive key during the run;
* the three-terminal start (no ``--t0-ns``: the master negotiates t0 through the relay),
  with the master stopped by SIGTERM mid-run: clean files, the slave carries on and
  counts the lost peer;
* ``teleop bench net`` (short) reports the documented layout.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import communicate_or_dump, kill_process_groups, raw_mcap_series
from rt_procs import (
    finish,
    launch,
    machine_disturbed,
    skip_if_disturbed,
    skip_if_slow_start,
)

from common.control.bounds import scenario_bounds
from common.logs.mcap_read import read_mcap
from common.net.wire import StateMsg, encode
from common.net.zenoh_io import close_session, free_port, make_config, open_session
from common.review.report import review
from common.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 180  # a whole run, on a saturated machine; then every launched group is killed
DELAY_S = 0.2
T_END = 3.0
SETS = [f"link.m2s.delay_ms={DELAY_S * 1e3:g}", f"link.s2m.delay_ms={DELAY_S * 1e3:g}",
        f"operator.t_end={T_END:g}"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    return env


def _bad_messages() -> list[bytes]:
    """One malformed packet per rejection reason the slave can see from outside."""
    import msgpack

    now = time.time_ns()
    good = StateMsg(kind="m2s", seq=0, k=0, t_ns=now)
    body = msgpack.unpackb(encode(good))
    return [
        b"\x00\x01 not msgpack",  # undecodable
        msgpack.packb({**body, "v": 3}),  # version
        msgpack.packb({**body, "r": [0.0, 1.0, 2.0]}),  # length
        encode(StateMsg(kind="m2s", seq=5, k=5, t_ns=now, r=[math.nan, 0.0])),  # nonfinite
        encode(StateMsg(kind="s2m", seq=5, k=5, t_ns=now)),  # kind
        encode(StateMsg(kind="m2s", seq=10**9, k=10**9, t_ns=now - 60 * 10**9)),  # absurd
        encode(StateMsg(kind="m2s", seq=10**9, k=10**9, t_ns=now + 5 * 10**9)),  # negative
        # stale: older than the newest real message, or sent before t0
        encode(StateMsg(kind="m2s", seq=0, k=0, t_ns=now - 300_000_000)),
        # scheme: a well-formed version-2 message of another scheme than the slave's
        encode(StateMsg(kind="m2s", seq=10**8, k=10**8, t_ns=now, v=2, scheme="wave",
                        x={"q": [0.0, 0.5], "u": [0.1, 0.0], "E": [0.0, 0.0]})),
    ]


def _inject(endpoint: str, stop: threading.Event, sent: list[int], auth: Path) -> None:
    """Publish malformed packets on the slave's rx key, straight to the slave (whose
    listener accepts only the relay's credentials of the run: the injector uses them)."""
    cfg = make_config(listen=[], connect=[endpoint])
    creds = json.loads((auth / "relay.json").read_text())
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(creds["user"]))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(creds["password"]))
    session = open_session(cfg)
    pub = session.declare_publisher("teleop/m2s/rx")
    try:
        while not stop.is_set():
            for data in _bad_messages():
                pub.put(data)
                sent[0] += 1
            stop.wait(0.25)
    finally:
        close_session(session, pub)


@pytest.mark.net
@pytest.mark.slow
def test_up_paper_short_with_malformed_injection(tmp_path: Path) -> None:
    out = tmp_path / "run"
    slave_ep = f"tcp/127.0.0.1:{free_port()}"
    cmd = ["up", "--duration", "7", "--out", str(out), "--start-delay", "4",
           "--slave-listen", slave_ep, "--quiet"]
    for kv in SETS:
        cmd += ["--set", kv]
    proc = launch("common.cli", *cmd, env=_env(), cwd=tmp_path)
    stop, sent = threading.Event(), [0]
    # the slave is listening once its log exists (a second on a quiet machine; a loaded
    # one can take several before teleop up has even written the run's credentials)
    deadline = time.monotonic() + 60
    while not (out / "slave.mcap").exists() and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.05)
    injector = threading.Thread(target=_inject, args=(slave_ep, stop, sent, out / "auth"),
                                daemon=True)
    injector.start()
    try:  # teleop up, and the relay, slave and master it launched, killed at the end
        output = finish(proc, TIMEOUT_S, "teleop up")
    finally:
        stop.set()
        injector.join(10)
    # no program printed PyBullet's import banner; the run ends with the short summary
    assert "pybullet build time" not in output
    lines = output.splitlines()
    start = max(i for i, ln in enumerate(lines) if ln.startswith(("run VALID", "run NOT VALID")))
    assert len(lines) - start <= 25, lines[start:]
    assert any(ln.split()[:1] == ["pos_sync_err_max"] for ln in lines[start:]), lines[start:]
    m = json.loads((out / "metrics.json").read_text())
    # every key of a networked review is in the documentation's metrics reference
    from docs_checks import undocumented_metric_keys

    assert undocumented_metric_keys(m) == []
    # the three programs' CPU from /proc over most of the run, beside the loops' figures
    cpu = m["realtime"]["cpu_ms_per_s"]
    assert m["realtime"]["cpu_window_s"] > 3.0
    for name in ("master", "slave", "relay"):  # a 1 kHz loop costs CPU, two cores at most
        assert 10 < cpu[name] < 2000, cpu
    assert cpu["total"] == pytest.approx(sum(cpu[n] for n in (
        "master", "slave", "relay", "log_writers")))
    assert f"all {cpu['total']:.0f} ({cpu['total'] / 1e3:.2f} cores)" in output
    # malformed packets were rejected and counted by reason; the run went on
    rej = m["messages"]["slave"]["rejected_by"]
    assert sent[0] > 0
    for reason in ("undecodable", "version", "length", "nonfinite", "kind", "absurd_delay",
                   "negative_delay", "stale", "scheme"):
        assert rej.get(reason, 0) > 0, (reason, rej)
    # what follows depends on the loops keeping their deadlines: skipped, with the measured
    # figures, when the machine disturbed them (missed ticks, a side in safe mode)
    skip_if_disturbed(m, "teleop up with malformed injection")
    # measured delay = the configured 200 ms, applied once, at p50. The margin is loose
    # (50 ms): a median needs stalls on most ticks to move, which a saturated 2-vCPU
    # machine does not cause in a correct program; a delay missing (0) or applied twice
    # (400 ms) fails. The transport figure itself is `teleop bench net`'s. Nothing lost.
    for d in ("delay_m2s", "delay_s2m"):
        assert DELAY_S <= m[d]["p50"] < DELAY_S + 0.05, (d, m[d])
    for role in ("master", "slave"):
        assert m["messages"][role]["lost"] == 0, m["messages"]
        assert m["messages"][role]["sent"] == 7000
    # the master rejects nothing but the slave's start-up hellos that arrive after t0
    rej_m = m["messages"]["master"]["rejected_by"]
    assert set(rej_m) <= {"late_hello"}, rej_m
    assert 0 < rej_m.get("late_hello", 0) <= DELAY_S / 0.02 + 5, rej_m
    # the loops ran on their deadlines: the median tick is late by well under the
    # 200 ms delay (loose: the scheduler of a saturated machine delays single wake-ups
    # by ms; the lateness figures belong to `teleop bench net`)
    for role in ("master", "slave"):
        assert 0 <= m["loop"][role]["lateness_p50_us"] < 20_000, m["loop"][role]
    assert set(m["relay"]) >= {"m2s", "s2m"}
    assert m["relay"]["m2s"]["dropped"] == 0

    # The theory's premise: 1 kHz loops and a (near) constant delay. A machine where
    # other programs take the CPUs (real-time-priority processes, dozens of runnable
    # jobs) makes the loops skip ticks and the delay swing by tens of ms; the replicas
    # are then not exact and Lemma 2 does not apply. Checked, and the theory tested only
    # when it held during this run (measured on the run itself, reported when it did not).
    missed = max(m["loop"][role]["missed_frac"] for role in ("master", "slave"))
    spread = max(m[d]["p99"] - m[d]["p50"] for d in ("delay_m2s", "delay_s2m"))
    if missed > 0.05 or spread > 0.05:
        pytest.skip(f"premise of Lemma 2/3 not met on this machine during the run: "
                    f"{missed:.1%} ticks missed, delay p99 - p50 = {spread * 1e3:.0f} ms")
    # ... nor after a stall of the loops long enough for the link watchdog (50 ms) to put
    # the arms in safe mode, which restarts the generators. A loss without such a stall
    # is not excused: the injected junk must never silence the link.
    stall_ms = max(m["loop"][role]["lateness_max_us"] for role in ("master", "slave")) / 1e3
    losses = sum(m["realtime"]["peer_lost_events"].values())
    if losses and stall_ms >= 40:
        pytest.skip(f"premise of Lemma 2/3 not met on this machine during the run: the "
                    f"loops stalled {stall_ms:.0f} ms and the peer was lost {losses} time(s)")
    sc = load_scenario("paper-sim", SETS)
    b = scenario_bounds(sc)
    # Lemma 2 and Lemma 3 hold over the network
    assert m["pred_err_md_max"] <= b["pred_err_md"], m["pred_err_md_max"]
    assert m["pos_sync_err_max"] <= b["pos_err"], m["pos_sync_err_max"]
    # prediction error ~ 0 once the force has been constant for one delay (+ 0.5 s)
    t_late = T_END + DELAY_S + 0.5
    late = review(out, (t_late, math.inf))
    assert late["pred_err_md_max"] < 1e-3, late["pred_err_md_max"]
    assert late["pred_err_sd_max"] < 1e-3, late["pred_err_sd_max"]
    # ... where no prediction would still be wrong: its error there is r(t) - r(t - T),
    # computed from the master's raw log. On the wire the proposed error is not exactly
    # zero (the delay varies by a tick or more, so replicas differ for a few ticks): ~50x
    # below none's when measured on a loaded 2-vCPU machine; 5x tells them apart (none
    # itself would give 1x) with room for a saturated one
    gen = raw_mcap_series(out / "master.mcap")["/master/generator"]
    t, r = gen["t"], gen["r"]
    i_late = np.searchsorted(t, t_late)
    i_past = np.searchsorted(t, t[i_late:] - DELAY_S)
    none_err = np.sqrt(((r[i_late:] - r[i_past]) ** 2).sum(axis=1)).max()
    assert none_err > 5 * late["pred_err_md_max"], (none_err, late["pred_err_md_max"])


#: the master's SCHED_FIFO priority in the three-terminal test
RT_PRIORITY = 20


def _thread_policies(pid: int) -> dict[int, tuple[int, int]]:
    """Every thread of process ``pid``: its scheduling policy and priority."""
    out = {}
    for name in os.listdir(f"/proc/{pid}/task"):
        tid = int(name)
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
    return out


@pytest.mark.net
@pytest.mark.slow
def test_negotiated_start_and_sigterm(tmp_path: Path) -> None:
    """Three-terminal mode: t0 through the relay; SIGTERM leaves complete logs."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sets = [x for kv in SETS for x in ("--set", kv)]
    env = _env()
    relay = subprocess.Popen([sys.executable, "-m", "netem", *sets, "--listen", ep, "--out",
                              str(tmp_path), "--duration", "40"], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    procs = []
    try:
        assert relay.stdout is not None
        assert relay.stdout.readline().startswith("relay: listening")
        common = [*sets, "--connect", ep, "--out", str(tmp_path), "--quiet"]
        slave = subprocess.Popen([sys.executable, "-m", "slave_app", *common,
                                  "--duration", "5"], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(slave)
        time.sleep(1.0)
        master = subprocess.Popen([sys.executable, "-m", "master_app", *common,
                                   "--duration", "5", "--rt-priority", str(RT_PRIORITY)],
                                  env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(master)
        # wait for the master's log to show ticks, then stop it ~1.5 s into the run
        deadline = time.monotonic() + 40
        f = tmp_path / "master.mcap"
        while time.monotonic() < deadline and not f.exists():
            time.sleep(0.1)
        time.sleep(3.0)  # start margin (1 s + delay) plus ~1.5 s of running
        policies = _thread_policies(master.pid)
        master.send_signal(signal.SIGTERM)
        m_out, m_err = master.communicate(timeout=60)
        s_out, s_err = slave.communicate(timeout=60)
        relay.send_signal(signal.SIGINT)
        r_out, _ = communicate_or_dump(relay, 30, "the relay")
    finally:  # after a timeout or failure: nothing left running
        kill_process_groups(relay, *procs)
    assert master.returncode in (0, 130), m_err[-2000:]
    assert slave.returncode == 0, s_err[-2000:]
    assert "starting together" in m_err and "start announced" in s_err
    # the master's loop ran SCHED_FIFO, and the thread that ships its log (it takes the
    # interpreter lock) one below it, not under the normal scheduler where any process
    # could preempt it while the loop waits for the lock (lock_holder_priority)
    if f"SCHED_FIFO priority {RT_PRIORITY} enabled" in m_err:
        assert policies[master.pid] == (os.SCHED_FIFO, RT_PRIORITY), policies
        assert (os.SCHED_FIFO, RT_PRIORITY - 1) in policies.values(), policies
    else:
        warnings.warn("SCHED_FIFO not permitted here: the threads' priorities are not "
                      "checked", stacklevel=1)
    assert "relay: stopped after" in r_out, r_out[-2000:]
    summary = json.loads(next(ln for ln in s_out.splitlines()
                              if ln.startswith("SUMMARY "))[8:])
    assert summary["ticks"] == 5000
    # the slave loses the master once for good, when it stops; a loss before that (the
    # machine stalling the master or the relay for more than silence_ms) must have ended
    lost = s_err.count("[slave] safe mode (")
    assert "safe mode (silence): no message from the master" in s_err
    back = s_err.count("the master is back")
    assert summary["counters"]["peer_lost_events"] == lost >= 1, s_err[-2000:]
    assert lost - back == 1, s_err[-2000:]
    if lost > 1:
        warnings.warn(f"sigterm: the machine stalled the link {lost - 1} time(s) before the "
                      "master's stop", stacklevel=1)
    mm, ss = read_mcap(tmp_path / "master.mcap"), read_mcap(tmp_path / "slave.mcap")
    assert mm.complete and ss.complete
    n_master = len(mm.topics["/master/state"])
    assert 500 < n_master < 5000  # stopped mid-run
    assert len(ss.topics["/slave/state"]) == 5000
    # the slave's ticks line up with the master's: same t0 (t = k dt on both)
    t0 = {int(c.metadata["start"]["t0_ns"]) for c in (mm, ss)}
    assert len(t0) == 1
    # the real-time programs run their sources (common.compiled), and their logs say so
    from common.compiled import build_info

    builds = {(c.metadata["run"]["build"], c.metadata["run"]["build_reason"]) for c in (mm, ss)}
    if build_info()["build"] == "compiled":  # this process (pytest) runs the compiled build
        assert builds == {("python", "a real-time program (TELEOP_PURE_PYTHON=0 runs it "
                                     "compiled)")}, builds
    else:
        assert {b for b, _ in builds} == {"python"}, builds


@pytest.mark.net
@pytest.mark.slow
def test_bench_net_layout(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    _teleop(tmp_path, "bench", "net", "--json", "--duration", "4", "--output", str(out))
    res = json.loads(out.read_text())
    for name in ("master", "slave", "relay"):
        assert set(res["loop"][name]) >= {"lateness_p50_us", "lateness_p99_us",
                                          "lateness_p999_us", "missed_frac"}
        assert res["rss_mb"][name] > 10
    assert set(res["transport_0ms"]) >= {"p50_us", "p99_us", "max_us"}
    assert 0 < res["transport_0ms"]["p50_us"] <= res["transport_0ms"]["p99_us"] \
        <= res["transport_0ms"]["max_us"]
    assert set(res["relay_release_error"]) >= {"p50_us", "p99_us"}
    assert "steal_frac" in res
    # the floor was measured in the same run (two republisher runs) and divides the figure
    t = res["transport_0ms"]
    assert len(t["floor_runs"]) == 2 and all(f["received"] == f["sent"] for f in t["floor_runs"])
    assert 0 < t["floor_p50_us"] <= t["floor_p99_us"]
    assert t["ratio_to_floor"]["p50"] == pytest.approx(t["p50_us"] / t["floor_p50_us"])
    assert t["ratio_to_floor"]["p99"] == pytest.approx(t["p99_us"] / t["floor_p99_us"])
    # timed from the senders' hand-off to Zenoh, as the floor; a sample's age adds the
    # sender's work before the hand-off (> 0 for every message), so every percentile of
    # the age is above the transport's
    age = t["sample_age"]
    for key in ("p50_us", "p99_us", "max_us"):
        assert age[key] > t[key], key
    assert age["ratio_to_floor"]["p50"] == pytest.approx(age["p50_us"] / t["floor_p50_us"])
    # the loops' floor: two bare loops, before and after; the better measurement of each
    # figure, and the programs' figures over it
    lf = res["loop_floor"]
    assert len(lf["runs"]) == 2 and all(len(m["loops"]) == 2 for m in lf["runs"])
    for key in ("lateness_p99_us", "missed_frac"):
        assert lf[key] == min(max(loop[key] for loop in m["loops"]) for m in lf["runs"])
    assert lf["lateness_p99_us"] > 0 and 0 <= lf["missed_frac"] < 0.5
    for name in ("master", "slave"):
        ratio = res["loop"][name]["ratio_to_floor"]
        assert ratio["p99"] == pytest.approx(res["loop"][name]["lateness_p99_us"]
                                             / lf["lateness_p99_us"])
        assert ratio["missed"] == (None if lf["missed_frac"] == 0 else pytest.approx(
            res["loop"][name]["missed_frac"] / lf["missed_frac"]))
    # the CPU floor: bare arms and a republisher, before and after, every tick run and
    # every message crossing it; the lower total is the floor, and it divides the
    # programs' CPU. The programs do strictly more work per tick than their bare
    # counterparts (control, filters, logs), so each costs more than its floor.
    cf = res["cpu_floor"]
    assert len(cf["runs"]) == 2
    for run in cf["runs"]:
        for role in ("master", "slave"):
            side = run["sides"][role]
            assert side["ticks"] + side["missed"] >= int(run["seconds"] * 1000) - 1
            assert side["ticks"] >= 0.95 * run["seconds"] * 1000, (role, side)
            assert side["received"] >= 0.95 * side["ticks"], (role, side)
    assert cf["cpu_ms_per_s"]["total"] == min(r["cpu_ms_per_s"]["total"] for r in cf["runs"])
    cpu = res["cpu_ms_per_s"]
    for name in ("master", "slave", "relay"):
        assert 0 < cf["cpu_ms_per_s"][name] < cpu[name], name
        assert cf["ratio_to_floor"][name] == pytest.approx(cpu[name] / cf["cpu_ms_per_s"][name])
    assert cf["ratio_to_floor"]["total"] == pytest.approx(cpu["total"]
                                                         / cf["cpu_ms_per_s"]["total"])
    # stages of the messages matched in the relay's and receivers' logs, in causal order
    st = res["stages"]
    for name in ("send", "hop1", "relay", "hop2", "drain"):
        assert st[name]["p50_us"] > 0, name
    assert st["send"]["p50_us"] < t["p50_us"]
    lost = res["messages"]["slave"]["lost"]
    stalled = {n: res["loop"][n]["missed_frac"] for n in ("master", "slave", "relay")
               if res["loop"][n]["missed_frac"] > 0.001}
    if lost and stalled:  # lost beside stalled loops: the stall's, as rt_procs judges a run
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        pytest.skip(f"bench net: {lost} message(s) lost while the machine stalled the loops "
                    f"({', '.join(f'{n} missed {v:.2%}' for n, v in stalled.items())}; load "
                    f"average {load})")
    assert lost == 0


def test_hello_is_recognized_and_parsed() -> None:
    from common.net.hello import encode_hello, is_hello, parse_hello

    state = StateMsg(kind="m2s", seq=3, k=3, t_ns=time.time_ns(), r=[0.5, -0.25])
    hello = encode_hello(state, t0_ns=123_456_789, offset_ns=-42)
    assert is_hello(hello)
    m = parse_hello(hello)
    assert m is not None and m["h"] == -42 and m["t0"] == 123_456_789
    assert m["sq"] == 3 and m["r"] == [0.5, -0.25]  # the state fields ride along
    assert not is_hello(encode(state))  # an ordinary state message is not a hello


@pytest.mark.parametrize(("data", "looks_like_hello"), [
    (b"", False),
    (b"\x8f", False),
    (b"\x8f\xa1h\x00", True),  # a hello's first bytes, cut short
    (b"\x82\xa1h\xa1x\xa2t0\x00", True),  # complete map, h of the wrong type
])
def test_malformed_hello_never_crashes(data: bytes, looks_like_hello: bool) -> None:
    from common.net.hello import is_hello, parse_hello

    assert is_hello(data) is looks_like_hello
    assert parse_hello(data) is None


def _teleop(tmp_path: Path, *args: str) -> str:
    """``teleop ARGS`` in its own session, in ``tmp_path``: what it printed (stdout and
    stderr). The test fails, with that output, unless it exits 0 within TIMEOUT_S, or is
    skipped when the launcher measured that the machine could not start its programs
    before the start time (:func:`rt_procs.skip_if_slow_start`); every process it
    launched is killed afterwards."""
    proc = launch("common.cli", *args, cwd=tmp_path, env=_env())
    output = finish(proc, TIMEOUT_S, f"teleop {args[0]}", check=False)
    if proc.returncode != 0:
        skip_if_slow_start(output.splitlines(), f"teleop {args[0]}")
    assert proc.returncode == 0, f"teleop {args[0]} exited {proc.returncode}:\n{output[-3000:]}"
    return output


def _up(tmp_path: Path, *flags: str) -> tuple[Path, str]:
    """``teleop up --quiet`` of the shortened scenario with ``flags``: its run folder and
    what it printed."""
    out = tmp_path / "run"
    sets = [x for kv in SETS for x in ("--set", kv)]
    return out, _teleop(tmp_path, "up", "--out", str(out), "--quiet", *flags, *sets)


@pytest.mark.net
def test_up_with_clock_sync_measures_the_offset_over_the_authenticated_link(
        tmp_path: Path) -> None:
    """``teleop up --clock-sync`` (authenticated, the default): each side measures the
    other's clock offset on the direct link before the run, and keeps doing so; both run
    on this host's clock, so the true offset is 0 and must lie within the estimate's
    uncertainty."""
    # 3 s + the 1 s that clock sync adds to the start (SYNC_STARTUP_S): the 4 s of before
    out, _ = _up(tmp_path, "--duration", "2", "--start-delay", "3", "--clock-sync")
    assert (out / "auth" / "sync.dict").is_file()
    meta = {}
    for values in read_mcap(out / "master.mcap").metadata.values():
        meta.update(values)
    clock = json.loads(meta["clock"])
    assert clock["mode"] == "continuous clock sync" and clock["n"] >= 3, clock
    assert abs(clock["offset_ns"]) <= clock["uncertainty_ns"], clock
    # the uncertainty is half the shortest round trip the sync measured on the loopback
    # link (tens of us on a quiet machine): a millisecond is the machine delaying the
    # exchanges, measured by the exchanges themselves
    if clock["uncertainty_ns"] >= 1_000_000:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        pytest.skip(f"the machine delayed the clock-sync exchanges: shortest round trip "
                    f"{2 * clock['uncertainty_ns'] / 1e6:.2f} ms over {clock['n']} exchanges "
                    f"(load average {load}); the offset {clock['offset_ns'] / 1e3:.0f} us was "
                    f"within its uncertainty")
    m = json.loads((out / "metrics.json").read_text())
    assert m["clock"]["master"]["sync"] and m["clock"]["slave"]["sync"]
    skip_if_disturbed(m, "teleop up --clock-sync")
    assert m["messages"]["master"]["received"] > 1000


@pytest.mark.net
def test_up_with_emulated_clocks_measures_the_delay_right(tmp_path: Path) -> None:
    """Issue 27 in real time: the master's clock 250 ms ahead and 80 ppm fast, the
    slave's 40 ppm slow. With the continuous synchronization every measured one-way delay
    is right to well within a tick (p99 below 200 us on a quiet machine, docs/clocks.md);
    the bound here (2 ms) is one a correct program meets on a loaded one, and 100 times
    smaller than the error of an unsynchronized pair (250 ms)."""
    out, _ = _up(tmp_path, "--duration", "3", "--start-delay", "3",
                 "--set", "clock.master.offset_ms=250.0",
                 "--set", "clock.master.drift_ppm=80.0", "--set", "clock.slave.drift_ppm=-40.0")
    m = json.loads((out / "metrics.json").read_text())
    for d in ("m2s", "s2m"):
        assert m["delay_meas_err"][d]["n"] > 1000, m["delay_meas_err"]
    worst = max(m["delay_meas_err"][d]["p99"] for d in ("m2s", "s2m"))
    offset_err = max(c["offset_err_max_s"] for c in m["clock"].values())
    if max(worst, offset_err) >= 2e-3:  # skipped only on a disturbance the run measured
        disturbed = machine_disturbed(m) + [
            f"the {role}'s clock filter refused {c['rejected']['rtt']} exchange(s) for their "
            f"round trip" for role, c in m["clock"].items() if c["rejected"]["rtt"]]
        if disturbed:
            load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
            pytest.skip(f"measured delay error p99 {worst * 1e3:.2f} ms, offset error max "
                        f"{offset_err * 1e3:.2f} ms on a disturbed run "
                        f"({'; '.join(disturbed)}; load average {load})")
    for d in ("m2s", "s2m"):
        err = m["delay_meas_err"][d]
        assert err["p99"] < 2e-3, (d, err)
    for role in ("master", "slave"):
        assert m["clock"][role]["offset_err_max_s"] < 2e-3, m["clock"][role]
    # each loop's ticks fell where its clock message says (the review pairs the sides
    # by it): tick k at tick0 + k period of true time, the period its clock's rate
    # (80 ppm fast: 1 ms / 1.00008), against the host's stamp of each tick (the state's
    # log time: the tick's start, its lateness later)
    for role, ppm in (("master", 80.0), ("slave", -40.0)):
        msgs = read_mcap(out / f"{role}.mcap", {f"/{role}/state": {"k": "i"}},
                         skip=set()).tables[f"/{role}/state"]
        clock = next(msg for topic, msg in _clock_messages(out, role))
        assert clock["tick_period_true_ns"] == round(1e6 / (1 + ppm * 1e-6)), clock
        late = msgs["log_time"] - (clock["tick0_true_ns"]
                                   + msgs["k"] * clock["tick_period_true_ns"])
        assert 0 <= np.median(late) < 1e6, (role, np.median(late))  # lateness, not ms off
        # the rate: the log times' slope against k, from the first and last 500 ticks'
        # medians (robust to catch-up ticks), within 25 ppm of the clock's
        k_lo, k_hi = np.median(msgs["k"][:500]), np.median(msgs["k"][-500:])
        lt_lo = np.median(msgs["log_time"][:500] - msgs["k"][:500] * 1_000_000)
        lt_hi = np.median(msgs["log_time"][-500:] - msgs["k"][-500:] * 1_000_000)
        slope_ppm = (lt_hi - lt_lo) / ((k_hi - k_lo) * 1e6) * 1e6
        assert abs(slope_ppm + ppm) < 25, (role, slope_ppm)


def _clock_messages(out: Path, role: str) -> list[tuple[str, dict]]:
    from mcap.reader import make_reader

    with (out / f"{role}.mcap").open("rb") as f:
        return [(c.topic, json.loads(msg.data)) for _s, c, msg in
                make_reader(f).iter_messages(topics=[f"/{role}/clock"])]


@pytest.mark.net
def test_a_run_beside_another_says_it_is_not_to_be_trusted(tmp_path: Path) -> None:
    """A second run on the same machine (here a process that looks like another run's
    relay) is warned about at the start and marked ``run.valid = false`` with the
    reason, in metrics.json and in the first line of the printed table."""
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)",
                              "-m", "netem"], start_new_session=True)
    try:
        out, output = _up(tmp_path, "--duration", "1", "--all")
    finally:
        kill_process_groups(other)
    assert "another run is going on on this machine" in output
    m = json.loads((out / "metrics.json").read_text())
    assert m["run"]["valid"] is False
    assert any(str(other.pid) in r and "another run" in r for r in m["run"]["invalid_reasons"])
    lines = output.splitlines()
    first = lines[next(i for i, ln in enumerate(lines) if ln.startswith("  window ")) - 1]
    assert first.startswith("  run NOT VALID") and "another run" in first, first
    # and the short summary after the table (--all) opens with the same verdict
    summary = next(ln for ln in lines if ln.startswith(("run VALID", "run NOT VALID")))
    assert summary.startswith("run NOT VALID") and "another run" in summary, summary


@pytest.mark.net
@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["tdpa"])
def test_up_classic_scheme_over_the_network(tmp_path: Path, scheme: str) -> None:
    """A classic scheme in real time: version-2 messages cross Zenoh and the relay both
    ways, every one accepted, and its energy figure holds over the measured delays."""
    out, _ = _up(tmp_path, "--duration", "6", "--scheme", scheme)
    m = json.loads((out / "metrics.json").read_text())
    assert m["scheme"] == scheme and m["run"]["mode"] == "realtime"
    assert "pred_err_md_max" not in m  # no predictor: absent
    for role in ("master", "slave"):
        # every v2 message accepted: the only rejections allowed are the start-up hellos
        # that the delayed link delivers after t0 (counted as late_hello)
        rejected = dict(m["messages"][role]["rejected_by"])
        rejected.pop("late_hello", None)
        assert not rejected, m["messages"]
    for d in ("delay_m2s", "delay_s2m"):
        assert m[d]["p50"] >= DELAY_S, (d, m[d])
    assert m["tdpa_observer_energy_min"] >= -1e-9
    assert m["pos_sync_err_max"] > 0.01  # the operator moved the master; the slave followed
    meta = read_mcap(out / "slave.mcap").metadata
    assert any(v.get("scheme") == scheme for v in meta.values())
    # the counts and the arms' speeds follow the loops' timing: judged on an undisturbed run
    skip_if_disturbed(m, f"teleop up --scheme {scheme}")
    for role in ("master", "slave"):
        assert m["messages"][role]["received"] > 5000
        assert m["arm_limits"][role]["qd_max"] < 2.0
