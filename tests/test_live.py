"""Live view (``common.logs.live``): the loop's hand-over object publishes the newest
values at the live rate, and a Foxglove WebSocket client receives both arms' frames
with the logged schemas. The server tests need the ``live`` extra (``foxglove-sdk``)
and the ``websockets`` client of the dev extra."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from common.control.node import TickRecord
from common.logs.live import DEFAULT_RATE_HZ, LiveView, foxglove_available
from common.world.urdf import load_link_params

OFFICIAL = Path(__file__).parent / "data" / "foxglove"


def _rec(k: int, q: tuple[float, float]) -> TickRecord:
    z = [0.0, 0.0]
    return TickRecord(k, list(q), z, z, z, z, list(q), z, z, z, z, z, 5, 5, k - 5,
                      [0.1, 0.0, 0.0])


class _Recorder:
    def __init__(self) -> None:
        self.snaps: list[dict[str, Any]] = []
        self.closed = False

    def publish(self, snap: dict[str, Any]) -> None:
        self.snaps.append(snap)

    def close(self) -> None:
        self.closed = True


def test_live_view_publishes_newest_values_at_its_rate() -> None:
    sink = _Recorder()
    live = LiveView("master", sink, rate_hz=DEFAULT_RATE_HZ)
    t_start = time.monotonic()
    k = 0
    spike_k = 300
    while time.monotonic() - t_start < 0.7:
        late = 5000.0 if k == spike_k else 10.0
        live.offer(k * 1_000_000, k * 1e-3, _rec(k, (0.001 * k, 0.2)), late, 0.2,
                   float("nan"), 0, False, safety={"mode": "run"} if k > 100 else None)
        k += 1
        time.sleep(0.001)
    time.sleep(0.1)
    live.close()
    assert sink.closed
    n = len(sink.snaps)
    elapsed = time.monotonic() - t_start
    assert 3 <= n <= elapsed * DEFAULT_RATE_HZ + 2, n  # rate-limited, not one per tick
    ks = [s["k"] for s in sink.snaps]
    assert ks == sorted(set(ks)) and ks[-1] >= k - 40  # newest values, each once
    last = sink.snaps[-1]
    assert last["q"] == [pytest.approx(0.001 * last["k"]), 0.2]
    assert last["t_ns"] == last["k"] * 1_000_000 and last["delay_ms"] == pytest.approx(200)
    assert last["sync_err"] is None  # NaN is sent as null
    assert last["safety"] == {"mode": "run"}
    # the lateness peak of each interval reaches the snapshot, whichever tick it was
    peaks = [s["late_max_us"] for s in sink.snaps]
    assert peaks.count(5000.0) == 1 and all(p in (10.0, 5000.0) for p in peaks)


needs_live = pytest.mark.skipif(
    not foxglove_available(),
    reason="the live extra is not installed (pip install -e '.[live]')")


def _has_websockets() -> bool:
    try:
        import websockets.sync.client  # noqa: F401
    except ImportError:
        return False
    return True


needs_client = pytest.mark.skipif(not _has_websockets(),
                                  reason="the websockets client (dev extra) is not installed")


def check_frame_transforms(messages: dict[str, list[tuple[int, Any]]]) -> None:
    """At least one FrameTransforms of each arm, valid against the official schema, with
    the arm's frame chain."""
    official = json.loads((OFFICIAL / "FrameTransforms.json").read_text())
    for role in ("master", "slave"):
        got = messages[f"/{role}/tf"]
        assert got, f"no FrameTransforms of the {role}"
        for _t, msg in got:
            jsonschema.validate(msg, official)
            frames = [(tf["parent_frame_id"], tf["child_frame_id"]) for tf in msg["transforms"]]
            assert frames == [("world", f"{role}/base"), (f"{role}/base", f"{role}/link1"),
                              (f"{role}/link1", f"{role}/link2"), (f"{role}/link2", f"{role}/ee")]


@needs_live
@needs_client
def test_foxglove_client_receives_both_arms() -> None:
    from common.bench.foxglove_client import collect
    from common.logs.live import FoxgloveSink

    sink = FoxgloveSink(port=0)
    stop = threading.Event()
    q = {"master": (0.3, 0.5), "slave": (-0.2, 0.7)}

    def feed() -> None:
        k = 0
        while not stop.is_set():
            for role in ("master", "slave"):
                live_snap = {**_rec(k, q[role])._asdict(), "role": role, "t_ns": k * 10**6,
                             "t": k * 1e-3, "late_max_us": 12.0, "delay_ms": 200.0,
                             "sync_err": 0.01, "missed": 0, "peer_lost": False,
                             "safety": None}
                sink.publish(live_snap)
            k += 33
            time.sleep(1 / 30)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        topics = {"/master/tf", "/slave/tf", "/slave/scene", "/master/status"}
        got = collect(f"ws://127.0.0.1:{sink.port}", topics, want=2, timeout=20)
    finally:
        stop.set()
        th.join(5)
        sink.close()
    check_frame_transforms(got["messages"])
    # the joints turn the links by the offered angles; link 2 starts at the end of link 1
    link = load_link_params()
    _t, msg = got["messages"]["/slave/tf"][0]
    tf = {t["child_frame_id"]: t for t in msg["transforms"]}
    assert tf["slave/link1"]["rotation"]["z"] == pytest.approx(math.sin(q["slave"][0] / 2))
    assert tf["slave/link2"]["rotation"]["z"] == pytest.approx(math.sin(q["slave"][1] / 2))
    assert tf["slave/link2"]["translation"]["x"] == pytest.approx(link.l1)
    assert tf["slave/ee"]["translation"]["x"] == pytest.approx(link.l2)
    scene = got["messages"]["/slave/scene"][0][1]
    jsonschema.validate(scene, json.loads((OFFICIAL / "SceneUpdate.json").read_text()))
    status = got["messages"]["/master/status"][0][1]
    assert status["delay_ms"] == 200.0 and status["peer_lost"] is False
    ch = got["channels"]
    assert ch["/master/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert ch["/master/tf"]["encoding"] == "json"
    assert {"/master/state", "/slave/prediction", "/slave/generator"} <= set(ch)


ROOT = Path(__file__).resolve().parent.parent


@needs_live
@needs_client
def test_up_live_streams_both_arms_and_writes_ordered_valid_logs(tmp_path: Path) -> None:
    """``teleop up --live``: a Foxglove client receives both arms' FrameTransforms during the
    run; afterwards every file is in log-time order in file order and every message
    validates against its schema."""
    import os
    import subprocess
    import sys

    from log_checks import assert_valid_against_schemas, step_backs

    from common.bench.foxglove_client import collect
    from common.logs.live import live_topics
    from common.net.zenoh_io import free_port

    port = free_port()
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "common.cli", "up", "--duration", "5", "--out", str(out),
           "--quiet", "--live", "--live-port", str(port),
           "--set", "link.m2s.delay_ms=100", "--set", "link.s2m.delay_ms=100"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path)
    try:
        got: dict[str, Any] = {}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            try:  # the server is up once teleop up has checked the scenario
                # until 3 of each arrived or the run's server closed (its 4 s start and
                # 5 s run, with room for a slow start on a loaded machine)
                got = collect(f"ws://127.0.0.1:{port}", {"/master/tf", "/slave/tf"}, want=3,
                              timeout=45)
                break
            except OSError:
                time.sleep(0.2)
        output, errors = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, errors[-3000:]
    assert f"ws://127.0.0.1:{port}" in errors
    from rt_procs import skip_if_disturbed

    metrics = json.loads((out / "metrics.json").read_text())
    if not all(got.get("messages", {}).get(f"/{role}/tf") for role in ("master", "slave")):
        # an arm's frames missing from the 45 s the client listened: excused only when
        # the run measured that the machine disturbed the loops that publish them
        skip_if_disturbed(metrics, "teleop up --live (an arm's live frames missing)")
    check_frame_transforms(got["messages"])
    assert set(live_topics("master")) | set(live_topics("slave")) <= set(got["channels"])
    # the run's own arm angles: the live transforms follow the state of that moment
    for role in ("master", "slave"):
        stamps = [t for t, _m in got["messages"][f"/{role}/tf"]]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    for name in ("master", "slave", "relay"):
        n, back = step_backs(out / f"{name}.mcap")
        assert n > 1000 and back == [], (name, back[:5])
        assert assert_valid_against_schemas(out / f"{name}.mcap") == n
    from common.logs.mcap_read import read_mcap

    logs = {role: read_mcap(out / f"{role}.mcap") for role in ("master", "slave")}
    for role, contents in logs.items():
        assert len(contents.topics[f"/{role}/loop"]) == 5000
        assert "/loop/timing" not in contents.topics
    # what follows times the loops: skipped, with the measured figures, when the machine
    # disturbed them (missed ticks, a side in safe mode)
    skip_if_disturbed(metrics, "teleop up --live")
    for role, contents in logs.items():
        topics = contents.topics
        # the loop's set-up was done before t0 (the start-up hellos end SETUP_LEAD_NS
        # before it), so tick 0 is not a catch-up
        summary = contents.metadata["rt_summary"]
        assert json.loads(summary["setup_end_after_t0_us"]) < 0, summary
        # each tick's hand-off of its sample to Zenoh: after the sample's stamp, within
        # the tick (the sensing and the message building come first)
        send_us = sorted(m["send_us"] for _t, m in topics[f"/{role}/loop"])
        assert send_us[0] > 0 and send_us[len(send_us) // 2] < 500, send_us[::500]
        assert 4 <= len(topics[f"/{role}/status"]) <= 5


def test_without_the_extra_live_is_a_one_line_error_before_anything_starts(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    from common.cli import main
    from common.logs.live import FoxgloveSink, LiveUnavailable

    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove fails
    assert not foxglove_available()
    with pytest.raises(LiveUnavailable, match=r"pip install -e '\.\[live\]'"):
        FoxgloveSink(port=0)
    monkeypatch.chdir(tmp_path)
    for argv in (["up", "--live", "--out", "run"], ["slave", "--live", "--out", "run"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "needs the optional foxglove-sdk package" in err and "Traceback" not in err
        assert not (tmp_path / "run").exists()


@needs_live
@needs_client
def test_bench_net_live_reports_both_runs_and_the_ratio(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    out = tmp_path / "live.json"
    r = subprocess.run([sys.executable, "-m", "common.cli", "bench", "net", "--live", "--json",
                        "--duration", "3", "--repeats", "1", "--output", str(out)],
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True,
                       text=True, timeout=240, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert [run["live"] for run in res["runs"]["off"] + res["runs"]["on"]] == [False, True]
    assert res["live_client_messages"][0] > 0  # the client really received the live view
    for role in ("master", "slave"):
        row = res[role]
        assert row["p99_ratio"] == pytest.approx(row["lateness_p99_us_on"]
                                                 / row["lateness_p99_us_off"])
        assert row["lateness_p99_us_on"] == res["runs"]["on"][0]["loop"][role][
            "lateness_p99_us"]
