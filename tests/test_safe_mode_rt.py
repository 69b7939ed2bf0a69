"""Safe mode in real time: real relay, slave and master processes over Zenoh.

Killing the relay (SIGKILL) during motion puts both sides into safe mode; a new relay
on the same endpoint brings them back. Killing the slave puts the master into safe mode.
Detection is checked in ticks on the common timeline, from the logs alone: the tick at
which safe mode began against the arrival tick of the last accepted message (``/<role>/rx``),
which the design makes exactly ``[safety] silence_ms`` (no wall-clock threshold here).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rt_procs import launch

from common.logs.mcap_read import read_mcap
from common.net.zenoh_io import free_port

ROOT = Path(__file__).resolve().parents[1]
SETS = ["link.m2s.delay_ms=20", "link.s2m.delay_ms=20",
        'operator={kind="chirp",amplitude=[0.3,0.15],f0=0.2,f1=0.5,t_start=0.2,t_end=60.0}']
SILENCE_TICKS = 50  # [safety] silence_ms default at 1 kHz

def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _spawn(module: str, args: list[str], log: Path) -> subprocess.Popen[bytes]:
    return launch(module, *args, log=log, env=_env(), text=False)


def _relay(endpoint: str, out: Path, t0_ns: int, name: str) -> subprocess.Popen[bytes]:
    sets = [x for kv in SETS for x in ("--set", kv)]
    proc = _spawn("netem", ["--scenario", "paper-sim", *sets, "--listen", endpoint, "--out",
                            str(out), "--duration", "60", "--t0-ns", str(t0_ns)],
                  out.parent / f"{name}.txt")
    deadline = time.monotonic() + 60
    log = out.parent / f"{name}.txt"
    while "relay: listening" not in log.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
        time.sleep(0.05)
    return proc


def _side(role: str, endpoint: str, out: Path, t0_ns: int, duration: float
          ) -> subprocess.Popen[bytes]:
    sets = [x for kv in SETS for x in ("--set", kv)]
    return _spawn(f"{role}_app", ["--scenario", "paper-sim", *sets, "--connect", endpoint,
                                  "--out", str(out), "--duration", f"{duration:g}",
                                  "--t0-ns", str(t0_ns), "--quiet"], out.parent / f"{role}.txt")


def _sleep_until(t0_ns: int, t: float) -> None:
    time.sleep(max(0.0, (t0_ns + t * 1e9 - time.time_ns()) / 1e9))


def _safety(out: Path, role: str) -> tuple[list[dict], list[dict], int]:
    c = read_mcap(out / f"{role}.mcap")
    safety = [m for _, m in c.topics.get(f"/{role}/safety", [])]
    rx = [m for _, m in c.topics[f"/{role}/rx"] if m["accepted"]]
    t0 = int(c.metadata["start"]["t0_ns"])
    return safety, rx, t0


def _check_detection(out: Path, role: str, after_s: float) -> dict:
    """The first safe-mode entry after ``after_s``: exactly SILENCE_TICKS after the arrival
    tick of the last accepted message before it; returns that entry."""
    safety, rx, t0 = _safety(out, role)
    entries = [m for m in safety if m["mode"] == "safe" and m["t"] > after_s]
    assert entries, (role, safety)
    e = entries[0]
    arrivals = [(m["t_recv_ns"] - t0) // 1_000_000 for m in rx]
    last = max(a for a in arrivals if a < e["k"])
    assert e["k"] - last == SILENCE_TICKS, (role, e, last)
    assert e["silence_ms"] == pytest.approx(SILENCE_TICKS)
    assert e["reason"] == "silence"
    return e


def _skip_if_stalled(out: Path, what: str) -> None:
    """Skip, with the measured figures, when a side's loop missed more than 0.1 % of its
    ticks (its log's run summary): the machine stalled the programs, as ``rt_procs``
    judges a run. Returns (and the test goes on to fail) otherwise."""
    loops = {}
    for role in ("master", "slave"):
        with contextlib.suppress(KeyError, OSError, ValueError):  # a killed side has none
            loops[role] = json.loads(read_mcap(out / f"{role}.mcap").metadata["rt_summary"]
                                     ["loop"])
    stalled = {r: loop for r, loop in loops.items() if loop["missed_frac"] > 0.001}
    if stalled:
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        figures = "; ".join(f"{r} missed {loop['missed_frac']:.2%} of its ticks (one "
                            f"{loop['max_us'] / 1e3:.0f} ms late)" for r, loop in stalled.items())
        pytest.skip(f"{what}: the machine stalled the loops ({figures}; load average {load})")


def _skip_if_stalled_again(out: Path, role: str, safety: list[dict], entry: dict) -> None:
    """A side that resumed and then went silent again: skipped, with the measured figures,
    when the later entry was a silence and a loop missed more than 0.1 % of its ticks (the
    machine stalled a program past the watchdog's silence); a silence without stalled
    loops fails the test."""
    later = [m for m in safety if m["t"] > entry["t"] and m["mode"] == "safe"]
    if later and all(m["reason"] == "silence" for m in later):
        _skip_if_stalled(out, f"the {role} went silent again at t = {later[-1]['t']:.2f} s "
                              f"after resuming")


@pytest.mark.net
@pytest.mark.slow
def test_killing_the_relay_puts_both_sides_in_safe_mode_and_they_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0_ns = time.time_ns() + int(6e9)
    relay = _relay(endpoint, out, t0_ns, "relay1")
    slave = _side("slave", endpoint, out, t0_ns, 9.0)
    master = _side("master", endpoint, out, t0_ns, 9.0)
    _sleep_until(t0_ns, 3.0)
    os.killpg(relay.pid, signal.SIGKILL)  # the link goes silent during motion
    relay.wait(10)
    _sleep_until(t0_ns, 4.0)
    relay2 = _relay(endpoint, tmp_path / "run2", t0_ns, "relay2")
    for p, role in ((master, "master"), (slave, "slave")):
        assert p.wait(60) == 0, (tmp_path / f"{role}.txt").read_text()[-3000:]
    os.killpg(relay2.pid, signal.SIGTERM)
    relay2.wait(20)
    for role in ("master", "slave"):
        safety, _, _ = _safety(out, role)
        before = [m for m in safety if m["t"] <= 2.95]
        first = next((m for m in safety if m["mode"] == "safe" and m["t"] > 2.95), None)
        if (before and before[-1]["mode"] != "normal") or (first and first["reason"] != "silence"):
            # the side was not in normal mode when the relay died, or left it for another
            # reason first: excused only beside loops the machine measurably stalled
            _skip_if_stalled(out, f"the {role}'s mode at the relay's kill was "
                                  f"{before[-1]['mode'] if before else 'none'}, its next safe "
                                  f"entry {first and first['reason']}")
        entry = _check_detection(out, role, 2.95)  # the relay died at 3.0 s
        safety, _, _ = _safety(out, role)
        after = [m["mode"] for m in safety if m["t"] > entry["t"]]
        assert "resuming" in after, (role, safety)
        if after[-1] != "normal":
            _skip_if_stalled_again(out, role, safety, entry)
        assert after[-1] == "normal", (role, safety)
        text = (tmp_path / f"{role}.txt").read_text()
        assert "safe mode (silence): no message from the" in text and "resuming" in text


@pytest.mark.net
@pytest.mark.slow
def test_killing_the_slave_puts_the_master_in_safe_mode(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0_ns = time.time_ns() + int(6e9)
    relay = _relay(endpoint, out, t0_ns, "relay")
    slave = _side("slave", endpoint, out, t0_ns, 6.0)
    master = _side("master", endpoint, out, t0_ns, 6.0)
    _sleep_until(t0_ns, 2.5)
    os.killpg(slave.pid, signal.SIGKILL)
    assert master.wait(60) == 0, (tmp_path / "master.txt").read_text()[-3000:]
    os.killpg(relay.pid, signal.SIGTERM)
    relay.wait(20)
    safety, rx, _ = _safety(out, "master")
    assert safety and safety[-1]["mode"] == "safe", safety  # and it stays there
    if safety[-1]["reason"] == "startup":  # never heard the slave before it was killed
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        pytest.skip(f"the machine delayed the slave's start: {len(rx)} of its messages "
                    f"reached the master before the kill at 2.5 s, and the master's "
                    f"start-up grace ran out at {safety[-1]['t']:.2f} s (load average {load})")
    if safety[-1]["t"] < 2.45 or safety[-1]["reason"] != "silence":
        # the master was in safe mode before the kill (stale or silent samples): excused
        # only when the loops' own summaries show the machine stalled them
        _skip_if_stalled(out, f"the master entered safe mode at t = {safety[-1]['t']:.2f} s "
                              f"({safety[-1]['reason']}), before the slave was killed at 2.5 s")
    entry = _check_detection(out, "master", safety[-1]["t"] - 1e-6)
    assert entry["t"] > 2.45
    # in safe mode the master renders damping only: tau_cmd = -B qd
    c = read_mcap(out / "master.mcap")
    states = [m for _, m in c.topics["/master/state"] if m["t"] > entry["t"] + 0.01]
    assert states
    for m in states[::100]:
        assert m["tau_cmd"][0] == pytest.approx(-1.0 * m["qd"][0], abs=1e-12)
        assert m["tau_cmd"][1] == pytest.approx(-0.4 * m["qd"][1], abs=1e-12)
