"""Faults and attacks against a running pair (``teleop up``, real processes, real Zenoh).

* fuzz: >= 10,000 generated messages in 16 categories (malformed, oversized, 1 MB, future
  tick, huge sequence number, implausible torque and speed, hello look-alikes, replays...)
  published on the relay's input keys during a run: no crash, every category rejected and
  counted by the receivers, zero genuine packets lost, metrics within 10 % of the same
  scenario undisturbed;
* the two forged-packet attacks of issue 10 (seq = 2^62 at t = 3 s; 50 packets with tau =
  [1000, 1000]) plus 1 MB payloads at 700/s, with ``--insecure`` (they reach the
  receivers, whose plausibility checks reject them) and with the other side's credentials
  (the relay's access control refuses them): metrics within 10 %, nothing genuine lost.

The undisturbed reference is the lock-step run of the same scenario: deterministic, and
the networked run matches it to ~0.1 % (docs/experiments.md, the paper scenario table).
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest
from conftest import kill_process_groups, run_lockstep_many
from fuzz_peer import CATEGORIES, Attacker, endpoint_from_stderr
from rt_procs import launch, skip_if_disturbed, skip_if_slow_start

from common.control.bounds import scenario_bounds
from common.logs.mcap_read import read_mcap
from common.review.report import review
from common.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DURATION_S = 6.0
SETS = ["link.m2s.delay_ms=200", "link.s2m.delay_ms=200", "operator.t_end=3"]
#: Compared with the undisturbed run within 10 %: what the attacks of issue 10 blew up
#: (pos_sync_err_max 11x and 2.78 rad). The prediction errors also follow the delay jitter
#: of the loaded machine (+-20 % between undisturbed runs here), so they are held to
#: Lemma 2's bound instead, and the decisive check is that no forged message was accepted.
COMPARED = ("pos_sync_err_max", "vel_sync_err_max", "gen_pos_sync_err_max")
#: the receiver's reason for each fuzz category (either reason where it depends on timing)
EXPECTED_REASONS = {
    "garbage": {"undecodable", "type", "hello_lookalike"}, "truncated": {"undecodable"},
    "wrong_type": {"type"}, "version": {"version"}, "nonfinite": {"nonfinite"},
    "wrong_kind": {"kind"}, "future_tick": {"future"},
    "huge_seq": {"seq_window"}, "implausible_torque": {"implausible"},
    "implausible_speed": {"implausible"}, "hello_lookalike": {"hello_lookalike"},
    "valid_hello": {"hello_lookalike"}, "negative_delay": {"negative_delay"},
    "replay": {"duplicate", "stale"},
}


FUZZ_DURATION_S = 10.0  # time enough for 10,400 messages on a loaded machine


@pytest.fixture(scope="module")
def references(tmp_path_factory) -> dict[float, dict]:
    """The undisturbed lock-step runs of the attacked runs' durations (side by side)."""
    out = {d: tmp_path_factory.mktemp("undisturbed") for d in (DURATION_S, FUZZ_DURATION_S)}
    run_lockstep_many({f"{d:g}": (load_scenario("paper-sim", [*SETS, f"duration_s={d:g}"]),
                                  "proposed", path) for d, path in out.items()})
    return {d: review(path) for d, path in out.items()}


@pytest.fixture(scope="module")
def reference(references: dict[float, dict]) -> dict:
    return references[DURATION_S]


@pytest.fixture(scope="module")
def fuzz_reference(references: dict[float, dict]) -> dict:
    return references[FUZZ_DURATION_S]


class Up:
    """``teleop up`` in the background, its stderr collected."""

    def __init__(self, out: Path, *flags: str, duration_s: float = DURATION_S) -> None:
        args = ["up", "--duration", f"{duration_s:g}", "--out", str(out), "--start-delay",
                "4", *flags]
        for kv in SETS:
            args += ["--set", kv]
        self.stdout = out.parent / f"{out.name}.stdout"
        with open(self.stdout, "w") as stdout:  # stderr alone is read while it runs
            self.proc = launch("common.cli", *args, stdout=stdout, stderr=subprocess.PIPE,
                               cwd=out.parent)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for ln in self.proc.stderr:
            self.lines.append(ln.rstrip("\n"))

    def wait(self) -> int:
        try:
            self.proc.wait(timeout=120)
        except subprocess.TimeoutExpired:
            pass
        finally:
            kill_process_groups(self.proc)
        self.reader.join(5)
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        return -9 if self.proc.returncode is None else self.proc.returncode

    def endpoint(self) -> str:
        """The relay's endpoint (skipped, with the reason, if the loaded machine did not
        start the relay before the start time)."""
        try:
            return endpoint_from_stderr(self.lines)
        except TimeoutError:
            kill_process_groups(self.proc)
            skip_if_slow_start(self.lines, "teleop up")
            raise

    def report(self) -> str:
        """What a failed run printed: the end of its stderr (a traceback included) and
        of its stdout."""
        return "\n".join([*self.lines[-40:], "-- stdout:",
                          *self.stdout.read_text().splitlines()[-15:]])


def forgeries_accepted(out: Path) -> int:
    """Accepted messages at either receiver that the peer never sent: the sender logs
    tick k's state at the very time stamp it puts into message k."""
    logs = {r: read_mcap(out / f"{r}.mcap") for r in ("master", "slave")}
    bad = 0
    for role, peer in (("master", "slave"), ("slave", "master")):
        sent = {(m["k"], t) for t, m in logs[peer].topics[f"/{peer}/state"]}
        bad += sum(1 for _, m in logs[role].topics[f"/{role}/rx"]
                   if m["accepted"] and (m["seq"], m["t_send_ns"]) not in sent)
    return bad


def _assert_undisturbed(out: Path, reference: dict, duration_s: float = DURATION_S) -> dict:
    """Nothing forged accepted (whatever the machine did); then, unless the machine
    disturbed the loops (:func:`rt_procs.machine_disturbed`: on two shared cores the
    attacker's own traffic, 1 MB payloads reassembled by Zenoh, or other programs can
    starve them; the test is then skipped with the measured figures), nothing genuine
    lost, no limit hit, and the sync metrics within 10 % of the undisturbed run."""
    m = json.loads((out / "metrics.json").read_text())
    assert forgeries_accepted(out) == 0
    figures = ", ".join(f"{k} {m[k]:.4g} (undisturbed {reference[k]:.4g})" for k in COMPARED)
    skip_if_disturbed(m, f"{out.name} ({figures})")
    for role in ("master", "slave"):
        assert m["messages"][role]["lost"] == 0, m["messages"]
        assert m["messages"][role]["sent"] == int(duration_s * 1000)
        assert m["limits"][role]["tau_saturated_ticks"] == 0
    for key in COMPARED:
        assert abs(m[key] - reference[key]) <= 0.10 * reference[key], (key, m[key],
                                                                       reference[key])
    bounds = scenario_bounds(load_scenario("paper-sim", SETS))
    assert m["pred_err_md_max"] <= bounds["pred_err_md"]
    return m


def test_fuzz_against_a_running_pair(tmp_path: Path, fuzz_reference: dict) -> None:
    out = tmp_path / "fuzz"
    up = Up(out, "--insecure", duration_s=FUZZ_DURATION_S)
    attacker = None
    try:
        attacker = Attacker(up.endpoint())
        attacker.wait_timeline()
        sent = attacker.fuzz(n=10_400, rate_hz=2500)
    finally:
        if attacker is not None:
            attacker.close()
        code = up.wait()
    assert code == 0, up.report()
    assert sum(sent.values()) >= 10_000 and set(sent) == set(CATEGORIES)
    m = _assert_undisturbed(out, fuzz_reference, FUZZ_DURATION_S)
    seen = {**m["messages"]["master"]["rejected_by"]}
    for r, c in m["messages"]["slave"]["rejected_by"].items():
        seen[r] = seen.get(r, 0) + c
    for cat, reasons in EXPECTED_REASONS.items():
        assert reasons & set(seen), (cat, seen)
    # the relay drops the 4..8 KB payloads on arrival, before copying or decoding them
    # (of the 1 MB ones, those that Zenoh itself does not drop on the way: the sender's
    # congestion control and the 64 KiB message bound); everything else reaches the
    # receivers' filters
    assert sum(m["relay"][d]["oversized"] for d in ("m2s", "s2m")) >= 0.9 * sent["oversized"]
    # (those sent early enough to arrive, 200 ms later, before the receivers stopped)
    assert attacker.t0_ns is not None
    last = attacker.t0_ns + int((FUZZ_DURATION_S - 0.4) * 1e9)
    junk = sum(1 for cat, t in attacker.sent_log if cat not in ("huge", "oversized")
               and t < last)
    reached = sum(seen.values())
    assert reached >= 0.9 * junk, (seen, sent)  # (a disturbed run was skipped above)


def _attack_run(tmp_path: Path, credentials: str | None, flood: bool, forge: bool
                ) -> tuple[bool, int]:
    """One attacked ``teleop up``: ``credentials`` None (``--insecure``: the forgeries
    get in), a role whose credentials the attacker holds (the relay's access control
    refuses them) or ``"hmac"`` (``--insecure --auth-key``: they reach the slave
    unsigned). ``flood``: 1 MB payloads at 700/s for 1 s from t = 1 s; ``forge``: the
    huge sequence number and 50 torques of 1000 at t = 3 s. Returns whether messages
    were signed and how many big payloads went out; the run is in ``tmp_path/attack``."""
    out = tmp_path / "attack"
    flags = ["--insecure"] if credentials in (None, "hmac") else []
    signed = credentials == "hmac"
    if signed:  # signed messages: the forgeries lack the key
        key = tmp_path / "key"
        key.write_bytes(os.urandom(32))
        flags += ["--auth-key", str(key)]
        credentials = None
    up = Up(out, *flags)
    attacker = None
    flooded = 0
    try:
        endpoint = up.endpoint()
        attacker = Attacker(endpoint, auth_dir=str(out / "auth") if credentials else None,
                            role=credentials)
        attacker.wait_timeline(directions=1)  # (the other side's rx key alone, if role)
        while time.time_ns() < attacker.t0_ns + 1_000_000_000:
            time.sleep(0.001)
        if flood:  # 1 s at 700/s, on for up to 2 s more until 60 went out
            flooded = attacker.flood(seconds=1.0, rate_hz=700, at_least=60, max_seconds=3.0)
        if forge:
            attacker.attack(at_s=3.0)
    finally:
        if attacker is not None:
            attacker.close()
        code = up.wait()
    assert code == 0, up.report()
    return signed, flooded


@pytest.mark.parametrize("credentials", [None, "slave", "hmac"],
                         ids=["insecure", "other-side", "insecure-with-hmac"])
def test_forged_packets_leave_the_run_undisturbed(
        tmp_path: Path, reference: dict, credentials: str | None) -> None:
    """The huge sequence number and the 1000 N m torques: nothing forged accepted,
    nothing genuine lost, and the sync metrics within 10 % of the undisturbed run."""
    signed, _ = _attack_run(tmp_path, credentials, flood=False, forge=True)
    m = _assert_undisturbed(tmp_path / "attack", reference)
    at_slave = m["messages"]["slave"]["rejected_by"]
    if signed:  # the forgeries reached the slave and failed the tag check first
        assert at_slave.get("auth", 0) >= 51 and "implausible" not in at_slave, at_slave
    elif credentials is None:  # the forgeries reached the slave, which rejected them
        assert at_slave.get("seq_window", 0) >= 1 and at_slave.get("implausible", 0) >= 50
    else:  # the relay's access control never let them through
        assert not {"seq_window", "implausible"} & set(at_slave), at_slave


@pytest.mark.parametrize("credentials", [None, "slave"], ids=["insecure", "other-side"])
def test_big_payloads_cost_no_genuine_packet(tmp_path: Path, reference: dict,
                                             credentials: str | None) -> None:
    """1 MB payloads at 700/s on the relay's input keys: zero genuine packets lost. On a
    two-core machine the flood's own CPU (Zenoh reassembling 700 MB/s) can cost the 1 kHz
    loops their ticks; the sync metrics of such a run are not compared (the forged-packet
    test compares them, without the flood)."""
    _, flooded = _attack_run(tmp_path, credentials, flood=True, forge=False)
    m = _assert_undisturbed(tmp_path / "attack", reference)
    if flooded <= 50:  # measured: this process could not send the flood it was to send
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        pytest.skip(f"the machine let the attacker send only {flooded} 1 MB payloads in "
                    f"3 s (2100 asked; load average {load}): no flood to judge the run by")
    assert flooded > 50
    if credentials is not None:
        assert m["relay"]["m2s"]["oversized"] == 0  # refused on the master's key too
    # those that reached the relay were dropped there on arrival, the rest Zenoh dropped
    # on the way (how many of each depends on the load: not asserted)
