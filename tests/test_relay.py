"""The delay relay with real processes and real Zenoh on 127.0.0.1.

Each test starts ``python -m netem`` as a subprocess, one subscriber process per
``.../rx`` key (``python -m common.bench.transport sink``) and publishes time-stamped
:class:`~common.net.wire.StateMsg` packets at 1 kHz from this process; the one-way delay is
the subscriber's receive time minus the sender's stamp (shared CLOCK_REALTIME).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import kill_process_groups

from common.cli import build_parser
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
from netem.relay import describe_link, peek_header
from netem.relay_cli import options_from_args

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}

pytestmark = pytest.mark.net


def _readline(proc: subprocess.Popen[str], prefix: str, timeout_s: float = 20.0) -> str:
    """Read stdout lines until one starts with ``prefix`` (bounded by ``timeout_s``)."""
    import selectors

    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    t_end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < t_end:
            if not sel.select(timeout=max(0.0, t_end - time.monotonic())):
                break
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith(prefix):
                return line
    finally:
        sel.close()
    proc.kill()
    raise RuntimeError(f"process did not print {prefix!r} within {timeout_s} s")


class Bench:
    """A relay subprocess on a free port plus sink subprocesses and publishers."""

    def __init__(self, tmp: Path, *relay_args: str, prefix: str = "teleop") -> None:
        self.prefix = prefix
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.out = tmp / "run"
        self.relay = subprocess.Popen(
            [sys.executable, "-m", "netem", "--listen", self.ep, "--out", str(self.out),
             "--duration", "60", "--prefix", prefix, *relay_args],
            stdout=subprocess.PIPE, text=True, env=ENV, cwd=tmp)
        self.startup = _readline(self.relay, "relay: listening")
        self.sinks: dict[str, subprocess.Popen[str]] = {}
        self.session: Any = None
        self.pubs: dict[str, Any] = {}

    def sink(self, direction: str, n: int) -> None:
        proc = subprocess.Popen(
            [sys.executable, "-m", "common.bench.transport", "sink", "--key",
             f"{self.prefix}/{direction}/rx", "--n", str(n), "--connect", self.ep,
             "--timeout", "30"], stdout=subprocess.PIPE, text=True, env=ENV)
        _readline(proc, "ready")
        self.sinks[direction] = proc

    def publishers(self, *directions: str) -> None:
        self.session = open_session(make_config(connect=[self.ep]))
        for d in directions:
            self.pubs[d] = declare_state_publisher(self.session, f"{self.prefix}/{d}/tx")
        t_end = time.monotonic() + 10
        while not all(p.matching_status.matching for p in self.pubs.values()):
            assert time.monotonic() < t_end, "relay subscriber not matched"
            time.sleep(0.01)
        time.sleep(0.5)  # let the sinks' subscriptions reach the relay

    def send(self, n: int, extra: dict[str, bytes] | None = None) -> None:
        """``n`` packets per publisher at 1 kHz; ``extra`` payloads go out first."""
        for d, payload in (extra or {}).items():
            self.pubs[d].put(payload)
        msgs = {d: StateMsg(kind=d, seq=0, k=0, t_ns=0) for d in self.pubs}
        loop = RateLoop(period_ns=1_000_000)
        loop.start()
        for i in range(n):
            k = loop.wait()
            for d, pub in self.pubs.items():
                m = msgs[d]
                m.seq, m.k, m.t_ns = i, k, time.time_ns()
                pub.put(encode(m))

    def result(self, direction: str) -> dict[str, Any]:
        proc = self.sinks[direction]
        out, _ = proc.communicate(timeout=40)
        return json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])

    def stop(self) -> dict[str, Any]:
        """SIGTERM the relay; it must exit 0 leaving a complete relay.mcap."""
        if self.session is not None:
            close_session(self.session, *self.pubs.values())
            self.session = None
        self.relay.send_signal(signal.SIGTERM)
        out, _ = self.relay.communicate(timeout=20)
        assert self.relay.returncode == 0, out
        assert "relay: stopped" in out
        st = relay_stats(self.out)
        assert st["complete"]
        assert st["final"] is not None
        return st

    def kill(self) -> None:
        if self.session is not None:
            close_session(self.session, *self.pubs.values())
        kill_process_groups(self.relay, *self.sinks.values())  # and their writer children


@pytest.fixture
def bench_factory(tmp_path: Path):
    made: list[Bench] = []

    def make(*args: str, prefix: str = "teleop") -> Bench:
        b = Bench(tmp_path, *args, prefix=prefix)
        made.append(b)
        return b

    yield make
    for b in made:
        b.kill()


def _ms(res: dict[str, Any]) -> np.ndarray:
    return np.asarray(res["delays_ns"], dtype=np.float64) / 1e6


# --- no network ------------------------------------------------------------------------


def _args(*argv: str):
    return build_parser().parse_args(["relay", *argv])


def test_cli_flags_override_scenario_links() -> None:
    o = options_from_args(_args("--m2s-delay-ms", "300", "--jitter-ms", "5", "--loss", "0.01",
                                "--reorder", "--set", "link.s2m.duplicate=0.2",
                                "--prefix", "lab/", "--lowlatency"))
    m2s, s2m = o.links["m2s"], o.links["s2m"]
    assert m2s.delay_ms == 300 and s2m.delay_ms == 500  # paper-sim keeps 500 ms on s2m
    assert m2s.jitter.sigma_ms == 5 and s2m.jitter.sigma_ms == 5
    assert m2s.loss.p == 0.01 and not m2s.in_order and s2m.duplicate == 0.2
    assert o.seed == 1 and o.prefix == "lab" and o.lowlatency and o.listen
    assert "300 ms" in describe_link(m2s) and "reordering" in describe_link(m2s)
    o = options_from_args(_args("--set", "link.m2s.profile={kind='ramp',start_ms=1,end_ms=2,"
                                "t1_s=1}", "--seed", "7"))
    assert o.seed == 7 and "ramp" in describe_link(o.links["m2s"])
    with pytest.raises(ValueError):
        options_from_args(_args("--set", "link.m2s.jitter.sigma_ms=-1"))


def test_peek_header() -> None:
    assert peek_header(encode(StateMsg(kind="m2s", seq=42, k=1, t_ns=123))) == (42, 123)
    assert peek_header(b"\xc1garbage") == (None, None)
    assert peek_header(b"\x01") == (None, None)  # msgpack int, not a map


# --- real processes --------------------------------------------------------------------


def test_zero_and_fixed_delay(bench_factory) -> None:
    """m2s 0 ms: small delay; s2m 100 ms: 100 ms + transport; both in order, lossless."""
    n = 1500
    b = bench_factory("--m2s-delay-ms", "0", "--s2m-delay-ms", "100")
    assert "teleop/m2s/tx -> teleop/m2s/rx [0 ms" in b.startup
    b.sink("m2s", n + 1)
    b.sink("s2m", n)
    b.publishers("m2s", "s2m")
    b.send(n, extra={"m2s": b"not msgpack \xc1"})
    r0, r100 = b.result("m2s"), b.result("s2m")
    st = b.stop()
    d0, d100 = _ms(r0), _ms(r100)
    assert r0["rejected"] == ["undecodable"]  # relayed unchanged, rejected by the receiver
    assert r0["seqs"] == list(range(n)) and r100["seqs"] == list(range(n))
    # A 0 ms link adds no delay: the median stays far below the 100 ms of the other
    # direction. The bound (20 ms) is one a correct relay meets on a saturated 2-vCPU
    # machine, where any of the three processes can stall for tens of ms; the idle
    # figures (p99 ~1.5 ms) are measured by `teleop bench net`, not asserted here.
    assert np.median(d0) < 20.0, np.percentile(d0, [50, 95, 99])
    # the 100 ms link: 100 ms on top of the same transport, never less (medians: stalls
    # hit both directions alike)
    transport = np.median(d0)
    assert abs(np.median(d100) - 100.0 - transport) < 10.0, np.percentile(d100, [0, 50, 99])
    assert d100.min() >= 100.0
    assert st["m2s"]["packets"] == n + 1 and st["m2s"]["undecodable"] == 1
    assert st["m2s"]["delivered"] == n + 1 and st["s2m"]["delivered"] == n
    assert st["final"]["m2s"]["received"] == n + 1
    # the release error figure belongs to the benchmark (`teleop bench net`); here only
    # bounds a correct relay meets on a saturated machine: the median release within
    # 20 ms of its intended time, and no packet held anywhere near a second delay
    assert st["s2m"]["release_err_p50_us"] < 20_000
    assert st["s2m"]["release_err_p99_us"] < 100_000


def test_jitter_distribution_and_ordering(bench_factory) -> None:
    """Normal jitter sigma 10 ms on 50 ms: m2s may reorder, s2m keeps order."""
    n = 2000
    b = bench_factory("--delay-ms", "50", "--jitter-ms", "10", "--jitter-dist", "normal",
                      "--set", "link.m2s.in_order=false", "--set", "link.s2m.in_order=true")
    b.sink("m2s", n)
    b.sink("s2m", n)
    b.publishers("m2s", "s2m")
    b.send(n)
    free, ordered = b.result("m2s"), b.result("s2m")
    st = b.stop()
    d = _ms(free)
    assert len(free["seqs"]) == n and sorted(free["seqs"]) == list(range(n))
    # received: the jittered 50 ms plus transport. Stalls of a saturated 2-vCPU machine
    # (tens of ms, on any of the three processes) shift a receiver-side mean and std, so
    # the distribution itself is checked on the relay's log below; here the median is
    # bounded loosely (+20 ms) and the jitter must be there (not flattened)
    assert 49.0 < float(np.median(d)) < 70.0, np.percentile(d, [1, 50, 99])
    assert d.std() > 8.0, d.std()
    s = np.asarray(free["seqs"])
    assert np.count_nonzero(np.diff(s) < 0) > 50  # reordered
    assert ordered["seqs"] == list(range(n))  # never decreases
    assert _ms(ordered).min() >= 50.0 - 4 * 10.0
    # the relay's own log of the delays it applied: normal(50, 10) over 2000 packets
    # (standard errors 0.22 ms for the mean, 0.16 ms for the std)
    assert abs(st["m2s"]["delay_mean_ms"] - 50.0) < 1.5, st["m2s"]
    assert abs(st["m2s"]["delay_std_ms"] - 10.0) < 1.0, st["m2s"]
    assert st["m2s"]["delivered"] == n and st["s2m"]["delivered"] == n


def test_loss_and_duplication_match_model_and_log(bench_factory, tmp_path: Path) -> None:
    """m2s random loss 10 %: binomial tolerance; s2m duplicates 10 %; log matches."""
    n = 2000
    b = bench_factory("--delay-ms", "5", "--m2s-loss", "0.1",
                      "--set", "link.s2m.duplicate=0.1", "--seed", "3")
    b.sink("m2s", n)
    b.sink("s2m", 2 * n)
    b.publishers("m2s", "s2m")
    b.send(n)
    lossy, dup = b.result("m2s"), b.result("s2m")
    st = b.stop()
    got = set(lossy["seqs"])
    loss = 1 - len(got) / n
    assert abs(loss - 0.1) < 4 * np.sqrt(0.1 * 0.9 / n), loss
    mc = read_mcap(tmp_path / "run" / "relay.mcap")
    assert mc.complete
    m2s = [m for _, m in mc.topics["/link/m2s"]]
    assert len(m2s) == n and st["m2s"]["dropped"] == n - len(got)
    assert {m["seq"] for m in m2s if not m["dropped"]} == got
    assert all(m["actual_release_ns"] == [] for m in m2s if m["dropped"])
    extra = len(dup["seqs"]) - n
    assert sorted(set(dup["seqs"])) == list(range(n))
    assert extra == st["s2m"]["duplicated"] and abs(extra / n - 0.1) < 0.03
    s2m = [m for _, m in mc.topics["/link/s2m"]]
    assert sum(len(m["actual_release_ns"]) for m in s2m) == len(dup["seqs"])
    for m in s2m[:50]:
        assert m["copies"] == len(m["intended_release_ns"]) == len(m["actual_release_ns"])
        assert m["t_send_ns"] < m["t_arrival_ns"] <= m["intended_release_ns"][0]


def test_sigterm_leaves_complete_mcap(bench_factory) -> None:
    """SIGTERM with packets in flight: exit 0, complete MCAP, pending copies counted
    (with a custom key prefix)."""
    b = bench_factory("--delay-ms", "1000", prefix="lab/arm1")
    assert "lab/arm1/m2s/tx -> lab/arm1/m2s/rx" in b.startup
    b.sink("m2s", 10_000)
    b.publishers("m2s")
    b.send(300)
    time.sleep(0.5)  # the last packets reach the relay (ms on loopback; a loaded machine
    st = b.stop()    # held the 300th past an immediate SIGTERM)
    assert st["m2s"]["packets"] == 300
    assert st["m2s"]["unreleased"] > 0
    assert st["final"]["m2s"]["received"] == 300
    assert st["m2s"]["delivered"] + st["m2s"]["unreleased"] == 300
