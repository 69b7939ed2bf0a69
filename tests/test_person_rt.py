"""A person in the loop in real time: the operator page in a real headless Chromium
through ``teleop up`` (relay, slave, master), and a Foxglove-protocol client publishing
setpoints and a Twist to the master's client-publish server.

Real-time runs on the shared 2-CPU machine are few and short; a run the machine
disturbed (loops missing ticks, the delay swinging) is skipped with the measured reason.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from cdp_browser import Browser, chromium_path
from conftest import kill_process_groups
from mcap.reader import make_reader

from common.logs.live import foxglove_available

ROOT = Path(__file__).resolve().parents[1]
DELAY_S = 0.1
TARGET_J1 = 0.6
DURATION_S = 8.0
#: what the test needs of the run after the clutch is engaged (the flood's two seconds,
#: the page's samples, the hand's let-go after the page closes)
ENGAGED_S = 5.5
#: how long the client floods: a 0.1 % target over 2000 ticks allows two missed ticks
#: (over one second, one: a rate that short is judged by chance)
FLOOD_S = 2.0
#: the real-time target: missed ticks of a loop (docs/benchmarks.md)
RT_TARGET = 0.001

needs_chromium = pytest.mark.skipif(chromium_path() is None,
                                    reason="no chromium (apt-get install chromium)")


def _topic(path: Path, topic: str) -> list[dict]:
    with path.open("rb") as f:
        return [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def _loop_ticks(path: Path, role: str) -> tuple[np.ndarray, np.ndarray]:
    """Log time (CLOCK_REALTIME ns) and the missed flag of every tick of a program."""
    with path.open("rb") as f:
        rows = [(m.log_time, json.loads(m.data)["missed"])
                for _s, _c, m in make_reader(f).iter_messages(topics=[f"/{role}/loop"])]
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=bool)


def _page_values(b: Browser) -> dict[str, str]:
    return b.evaluate("Object.fromEntries(['time','force','tauop','delay','safety','weight',"
                      "'counts','conn'].map(i => [i, document.getElementById(i).textContent]))")


def _flood(url: str, seconds: float, sent: dict[str, int]) -> None:
    """Three 1 MB frames, each on a connection of its own; then junk as fast as it goes
    (10 kHz at most) for ``seconds``: NaN, out-of-range, malformed JSON, reconnecting
    whenever the server closes the connection (at once) or refuses it (after 1 ms: a
    connection flood too). The flooding thread runs at nice 19: a client floods from its
    own machine, so its CPU is not the loops' (here both share two CPUs); what the test
    judges is what reading the flood costs the master, not what sending it costs."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)

    big = '{"target": [0.1, 0.5], "pad": "' + "x" * (1 << 20) + '"}'
    sent["big"] = 3
    for _ in range(sent["big"]):
        with contextlib.suppress(ConnectionClosed, OSError), connect(url, max_size=None) as ws:
            ws.send(big)
            ws.recv(timeout=5)  # the server closes it
    junk = ['{"target": [NaN, 0.5], "clutch": true}', '{"target": [9.0, 0.5]}',
            '{"target": [0.1, 0.5', '{"velocity": "fast"}']
    sent["start_ns"] = time.time_ns()
    t_end = time.monotonic() + seconds
    i = sent["connections"] = sent["refused"] = 0
    while time.monotonic() < t_end:  # the server closes a flooding connection: again
        sent["connections"] += 1
        try:
            with connect(url) as ws:
                while time.monotonic() < t_end:
                    ws.send(junk[i % len(junk)])
                    i += 1
                    if i % 10 == 0:
                        time.sleep(0.001)  # at most ~10 messages per ms
        except InvalidStatus:  # refused while the server cools down: retry at once
            sent["refused"] += 1
            time.sleep(0.001)
        except (ConnectionClosed, OSError):
            pass
    sent["n"] = i
    sent["end_ns"] = time.time_ns()


@needs_chromium
@pytest.mark.net
def test_browser_page_drives_the_master_and_the_slave_follows(tmp_path: Path) -> None:
    from common.net.zenoh_io import free_port

    port = free_port()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "common.cli", "up", "--duration", str(DURATION_S), "--out",
           str(out),
           "--quiet", "--operator-web", str(port), "--start-delay", "4",
           "--set", f"link.m2s.delay_ms={DELAY_S * 1e3:g}",
           "--set", f"link.s2m.delay_ms={DELAY_S * 1e3:g}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    browser: Browser | None = Browser("about:blank")  # started before the run: it is slow
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, start_new_session=True)
    seen: list[dict[str, str]] = []
    sent: dict[str, int] = {}
    try:
        url = f"http://127.0.0.1:{port}/"
        deadline = time.monotonic() + 60
        while True:  # the page is served once the master has started
            try:
                with urllib.request.urlopen(url, timeout=1) as r:
                    assert b"clutch" in r.read()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    err = proc.stderr.read()[-2000:] if proc.poll() is not None else ""
                    if "longer than --start-delay" in err:  # the machine, not the code
                        pytest.skip(f"teleop up could not start in time on this machine "
                                    f"(load {os.getloadavg()[0]:.1f}): {err.strip()[-300:]}")
                    pytest.fail("the operator page never came up: " + err)
                time.sleep(0.2)
        browser.navigate(url)
        t_wait = time.monotonic()
        try:  # the run is going once the page shows a measured delay
            browser.wait_for("document.getElementById('conn').textContent === 'connected' && "
                             "document.getElementById('delay').textContent !== '-'", timeout=30)
        except TimeoutError:
            if proc.poll() is None:
                raise
            pytest.skip(f"the run ended before the page showed it ({time.monotonic() - t_wait:.0f}"
                        f" s after loading it; machine load {os.getloadavg()[0]:.1f})")
        t_engaged = float(browser.evaluate("document.getElementById('time').textContent"))
        if t_engaged > DURATION_S - ENGAGED_S:
            pytest.skip(f"the page showed the run only at t = {t_engaged:.1f} s of "
                        f"{DURATION_S:g} s (machine load {os.getloadavg()[0]:.1f})")
        browser.evaluate("document.getElementById('clutch').click()")
        browser.evaluate(f"(() => {{ const s = document.getElementById('j1'); s.value = "
                         f"{TARGET_J1}; s.dispatchEvent(new Event('input')); return 1; }})()")
        flood = threading.Thread(target=_flood, args=(f"ws://127.0.0.1:{port}/ws", FLOOD_S, sent))
        time.sleep(0.5)
        flood.start()
        for _ in range(14):
            time.sleep(0.25)
            seen.append(_page_values(browser))
        flood.join(30)
        browser.close()  # the person goes away: the hand must let go by itself
        browser = None
        _, errors = proc.communicate(timeout=120)
    finally:
        if browser is not None:
            browser.close()
        kill_process_groups(proc)
    assert proc.returncode == 0, errors[-3000:]
    assert f"operator page: open http://127.0.0.1:{port}/" in errors
    assert "live operator" in errors  # it said the scenario's operator was replaced

    # the page showed the rendered torque and the measured one-way delay
    shown = [v for v in seen if v["conn"] == "connected" and v["delay"] != "-"]
    assert shown, seen
    delays = [float(v["delay"]) for v in shown]
    # the one-way delay the master measured (never below the relay's; a loaded machine
    # adds to single messages): what the page shows lies within what the master logged
    rx = [x["delay_s"] * 1e3 for x in _topic(out / "master.mcap", "/master/rx")
          if x["accepted"]]
    assert min(delays) >= DELAY_S * 1e3 - 1, delays
    assert all(min(rx) - 0.05 <= d <= max(rx) + 0.05 for d in delays), (delays, min(rx),
                                                                        max(rx))
    forces = [[float(x) for x in v["force"].split(",")] for v in shown]
    assert max(abs(f[0]) for f in forces) > 0.05, shown  # the master renders a force
    assert any(float(v["weight"]) == 1.0 for v in shown), shown  # the hand held

    m = json.loads((out / "metrics.json").read_text())
    master = _topic(out / "master.mcap", "/master/state")
    slave = _topic(out / "slave.mcap", "/slave/state")
    t_m = np.array([x["t"] for x in master])
    q_m = np.array([x["q"] for x in master])
    q_s = np.array([x["q"] for x in slave])
    t_s = np.array([x["t"] for x in slave])
    inputs = _topic(out / "master.mcap", "/operator/input")
    assert inputs and all(x["source"] == "web" for x in inputs)
    t_first = inputs[0]["t"]
    t_last = max(x["t_in"] for x in inputs)
    # the master moved toward the target, and by the end of the engagement it got closer
    assert q_m[-1, 0] > q_m[0, 0] + 0.05, q_m[-1]
    assert abs(TARGET_J1 - q_m[-1, 0]) < abs(TARGET_J1 - q_m[0, 0])
    # the slave followed, and it could not start before the master's motion crossed the
    # relay: its first 5 mrad of joint-1 motion comes at least one delay after the master's
    thr = 0.005
    t_move_m = t_m[np.argmax(np.abs(q_m[:, 0] - q_m[0, 0]) > thr)]
    t_move_s = t_s[np.argmax(np.abs(q_s[:, 0] - q_s[0, 0]) > thr)]
    assert t_move_m >= t_first
    assert t_move_s >= t_move_m + DELAY_S - 0.01, (t_move_m, t_move_s)
    assert q_s[-1, 0] > q_s[0, 0] + 0.05
    # the page stopped: tau_op is zero from timeout + ramp after the last input on
    tau = np.linalg.norm([x["tau_ext"] for x in master], axis=1)
    assert np.all(tau[t_m >= t_last + 0.2 + 0.1 + 0.002] == 0.0)
    # the operator path's latency is in the review
    op = m["operator"]
    assert op["latency_ms"]["n"] == len(inputs) and op["latency_ms"]["p50"] >= 0
    # the flood's junk was rejected and counted by reason; nothing crashed
    rej = op["rejected"]
    # (the server cut the flood after 5 + 20 frames, then refused it for a second)
    assert sent["end_ns"] - sent["start_ns"] >= 0.9 * FLOOD_S * 1e9 and sent["n"] >= 25, sent
    for reason in ("non_finite", "out_of_range", "malformed", "oversize"):
        assert rej[reason] > 0, rej
    assert rej["oversize"] == sent["big"]  # each 1 MB frame closed its connection, counted
    # beyond 500 frames/s on one connection the flood is dropped unparsed, and the
    # connection closed (the flood reconnected, and was closed again)
    assert rej["too_frequent"] > 0, rej
    # every count is one of the flood's frames or refused handshakes (or a page input)
    assert sum(rej.values()) <= sent["n"] + sent["big"] + sent["refused"] + len(inputs), rej
    assert op["accepted"] == len(inputs) + op["superseded"]
    # real-time replay: the logged inputs, offered to the recorded run's hand at the
    # logged ticks with the logged arm states, give the logged tau_op at every tick
    from common.world.live_operator import RecordedConfig, RecordedOperator

    replay = RecordedOperator(RecordedConfig(path=str(out / "master.mcap")))
    tau_replay = [replay.torque(x["t"], x["q"], x["qd"]) for x in master]
    assert tau_replay == [x["tau_ext"] for x in master]
    # the loops while the client flooded, against the rest of the same run: the flood
    # (read by the operator server, a child process) may not make the master miss ticks
    # beyond the real-time target (0.1 %)
    flood_missed = {}
    for role in ("master", "slave"):
        t_ns, miss = _loop_ticks(out / f"{role}.mcap", role)
        during = (t_ns >= sent["start_ns"]) & (t_ns <= sent["end_ns"])
        flood_missed[role] = (miss[during].mean(), miss[~during].mean(), int(during.sum()))
    print("missed ticks (during flood, rest, flood ticks):", flood_missed, "sent:", sent)
    # the control: outside the flood both loops, and during it the slave (which no flood
    # reaches), must have kept the target, or the machine disturbed the run
    rest = max(v[1] for v in flood_missed.values())
    slave_during = flood_missed["slave"][0]
    if rest > RT_TARGET or slave_during > RT_TARGET:
        pytest.skip(f"the machine disturbed this run (load {os.getloadavg()[0]:.1f}): the "
                    f"loops missed up to {rest:.2%} of their ticks outside the flood and the "
                    f"slave, which the flood does not reach, {slave_during:.2%} during it "
                    f"({flood_missed}): the flood's effect on the master is not judged")
    # (the flood's reconnects within its seconds depend on this process keeping up: judged
    # on an undisturbed run, as the loops are)
    assert sent["connections"] > 1 and sent["refused"] > 0, sent
    # what the flood costs the master is what it missed during the flood beyond what the
    # machine cost the loops anyway (the control, at most the target itself): a loaded
    # machine takes a tick or three of 2000 from either loop at random (during the flood,
    # master 0.15 % and slave 0.05 % in one run under two CPU hogs, 0 and 0.15 % in the
    # next), and a test of the master's count alone against 0.1 % judged the machine
    during_frac, _rest, n = flood_missed["master"]
    control = max(rest, slave_during)
    assert n > 0.5 * FLOOD_S * 1000, flood_missed
    assert during_frac - control <= RT_TARGET, (flood_missed, control)


@pytest.mark.skipif(not foxglove_available(), reason="the live extra (foxglove-sdk)")
def test_foxglove_client_setpoints_and_twist_drive_the_master() -> None:
    """A Foxglove-protocol client advertises ``/operator/setpoint`` and publishes targets:
    the master arm (PyBullet, moved by tau_op alone, in a paced loop) goes to them; the
    Twist on ``/cmd_vel`` moves the target at the commanded speed; junk is counted."""
    from common.bench.foxglove_client import ClientPublisher
    from common.realtime.operator_sources.foxglove_input import FoxgloveInput
    from common.world.live_operator import LiveConfig, LiveOperator
    from common.world.sim_arm import PyBulletArm

    op = LiveOperator(LiveConfig(k_h=(4.0, 3.0), b_h=(1.5, 0.8), tau_max=(3.0, 2.0)))
    fox = FoxgloveInput(op, port=0)
    arm = PyBulletArm([0.0, 0.5], 0.001)
    client = ClientPublisher(f"ws://127.0.0.1:{fox.port}")
    stop = threading.Event()
    log: list[tuple[float, list[float], list[float], list[float]]] = []

    def loop() -> None:  # the master's tick: take the newest input, tau_op, one step
        t0 = time.monotonic()
        op.start(time.time_ns())
        k = 0
        while not stop.is_set():
            t = k * 0.001
            q, qd = arm.state()
            tau = op.torque(t, q, qd)
            arm.command(tau)
            arm.advance()
            log.append((t, q, tau, list(op.live.requested or q)))
            k += 1
            ahead = t0 + k * 0.001 - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)

    th = threading.Thread(target=loop, daemon=True)
    try:
        assert "clientPublish" in client.server["capabilities"]
        setpoint = client.advertise("/operator/setpoint", "teleop.Setpoint")
        twist = client.advertise("/cmd_vel", "geometry_msgs/Twist")
        th.start()
        target = [0.4, 0.8]
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            client.publish(setpoint, json.dumps({"target": target, "clutch": True}).encode())
            time.sleep(0.02)
        q_after_setpoints = list(log[-1][1])
        n_before = len(log)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # 0.3 rad/s on joint 1 (angular.z), 0 on joint 2
            client.publish(twist, json.dumps({"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                                              "angular": {"x": 0.0, "y": 0.0,
                                                          "z": 0.3}}).encode())
            time.sleep(0.02)
        twist_ticks = log[n_before:]
        for junk in (b"{not json", json.dumps({"target": [math.inf, 0.0]}).encode(),
                     json.dumps({"target": [0.1, 0.5], "pad": "x" * (1 << 20)}).encode()):
            client.publish(setpoint, junk)
        client.publish(twist, b'{"linear": "fast"}')
        # (a message on a channel never advertised is dropped by foxglove-sdk itself,
        # before the listener: it logs an error and nothing reaches the mailbox)
        client.publish(99, b'{"target": [0.0, 0.5], "clutch": true}')
        time.sleep(0.3)
    finally:
        stop.set()
        th.join(5)
        client.close()
        fox.close()
        arm.close()
    # the master went to the published target (within 0.05 rad on each joint)
    assert np.allclose(q_after_setpoints, target, atol=0.05), q_after_setpoints
    # Twist: the requested target moved at 0.3 rad/s (the ticks' own clock), joint 2 stayed
    fresh = [x for x in twist_ticks if x[0] - twist_ticks[0][0] > 0.1]
    (t_a, _q, _tau, req_a), (t_b, _q2, _tau2, req_b) = fresh[0], fresh[-100]
    speed = (req_b[0] - req_a[0]) / (t_b - t_a)
    assert speed == pytest.approx(0.3, rel=0.1), speed
    assert req_b[1] == pytest.approx(req_a[1], abs=1e-9)
    rej = op.mailbox.counts()["rejected"]
    # (a burst the SDK hands over at once on a loaded machine is within the source's burst)
    assert rej == {"malformed": 2, "non_finite": 1, "out_of_range": 0, "oversize": 1,
                   "too_frequent": 0}, rej


@pytest.mark.skipif(not foxglove_available(), reason="the live extra (foxglove-sdk)")
def test_foxglove_sdk_server_refuses_the_older_subprotocol() -> None:
    """What the docs say about ``foxglove.websocket.v1``-only clients (Lichtblick, older
    Studio builds): foxglove-sdk's server refuses them (HTTP 400 at the handshake); the
    operator page's server speaks that protocol for client publish instead (below)."""
    from websockets.exceptions import InvalidStatus

    from common.bench.foxglove_client import ClientPublisher
    from common.logs.live import FoxgloveSink

    sink = FoxgloveSink(port=0)
    try:
        with pytest.raises(InvalidStatus, match="400"):
            ClientPublisher(f"ws://127.0.0.1:{sink.port}", subprotocols=("foxglove.websocket.v1",))
    finally:
        sink.close()


def test_operator_server_speaks_the_older_foxglove_subprotocol() -> None:
    """A client that offers only ``foxglove.websocket.v1`` (Lichtblick, older Studio
    builds) publishes setpoints to the operator page's server and subscribes to what the
    page shows (``/operator/feedback``)."""
    from common.bench.foxglove_client import ClientPublisher, collect
    from common.realtime.operator_sources.feedback import OperatorFeedback
    from common.realtime.operator_sources.web import FEEDBACK_TOPIC, WebSource
    from common.world.live_operator import LiveConfig, LiveOperator

    op = LiveOperator(LiveConfig())
    feedback = OperatorFeedback(op)
    feedback.offer(1.5, [0.1, 0.5], [-0.3, 0.1], [0.3, -0.1], [0.05, 0.5], 0.101, "normal")
    web = WebSource(op, feedback, port=0)
    try:
        url = f"ws://127.0.0.1:{web.port}/"
        client = ClientPublisher(url, subprotocols=("foxglove.websocket.v1",))
        assert client.subprotocol == "foxglove.websocket.v1"
        assert client.server["capabilities"] == ["clientPublish"]
        ch = client.advertise("/operator/setpoint", "teleop.Setpoint")
        time.sleep(0.1)
        client.publish(ch, b'{"target": [0.3, 0.6], "clutch": true}')
        client.publish(ch, b'{"target": [0.3, NaN]}')
        client.publish(ch + 7, b'{"clutch": true}')  # never advertised
        deadline = time.monotonic() + 5
        while op.mailbox.counts()["rejected_total"] < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        _arrival, source, (target, _vel, clutch) = op.mailbox.take()
        assert (source, target, clutch) == ("foxglove", [0.3, 0.6], True)
        rej = op.mailbox.counts()["rejected"]
        assert rej["non_finite"] == 1 and rej["malformed"] == 1, rej
        client.close()
        got = collect(url, {FEEDBACK_TOPIC}, want=2, timeout=10)
        assert got["subprotocol"] == "foxglove.websocket.v1"
        _t, view = got["messages"][FEEDBACK_TOPIC][0]
        assert view["q_master"] == [0.1, 0.5] and view["delay_ms"] == pytest.approx(101.0)
        assert view["rendered_torque"] == [-0.3, 0.1] and view["q_slave_seen"] == [0.05, 0.5]
    finally:
        web.close()


def test_operator_page_refuses_websockets_from_other_web_pages() -> None:
    """Another web page open in the person's browser must not drive the master: a
    WebSocket with a foreign Origin is refused (403) and counted; the page's own origin,
    a client without one, and the Foxglove web app are let in."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from common.realtime.operator_sources.feedback import OperatorFeedback
    from common.realtime.operator_sources.web import WebSource
    from common.world.live_operator import LiveConfig, LiveOperator

    op = LiveOperator(LiveConfig())
    web = WebSource(op, OperatorFeedback(op), port=0)
    url = f"ws://127.0.0.1:{web.port}/ws"
    try:
        with pytest.raises(InvalidStatus, match="403"):
            connect(url, origin="https://evil.example").__enter__()
        # a DNS name resolving to this host (a rebinding attack): its origin matches its
        # Host header, and is refused all the same
        import socket

        def handshake(host: str) -> bytes:
            with socket.create_connection(("127.0.0.1", web.port), timeout=5) as sock:
                sock.sendall((f"GET /ws HTTP/1.1\r\nHost: {host}\r\nOrigin: http://{host}\r\n"
                              "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                              "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                              "Sec-WebSocket-Version: 13\r\n\r\n").encode())
                return sock.recv(200)

        assert handshake(f"evil.example:{web.port}").startswith(b"HTTP/1.1 403")
        # the page reached at an IP address (``--operator-host 0.0.0.0``): its own origin
        assert handshake(f"10.1.2.3:{web.port}").startswith(b"HTTP/1.1 101")
        for origin in (f"http://127.0.0.1:{web.port}", f"http://localhost:{web.port}", None,
                       "https://app.foxglove.dev"):
            with connect(url, origin=origin) as ws:
                ws.send('{"clutch": false}')
        deadline = time.monotonic() + 5
        def handled() -> int:
            c = op.mailbox.counts()
            return c["accepted"] + c["rejected"]["too_frequent"]

        while handled() < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        counts = op.mailbox.counts()
        assert counts["rejected"]["malformed"] == 2  # the refused handshakes, counted
        # the four let in: accepted (within the source's burst) or refused as too frequent
        assert counts["accepted"] >= 1
        assert counts["accepted"] + counts["rejected"]["too_frequent"] == 4
    finally:
        web.close()
