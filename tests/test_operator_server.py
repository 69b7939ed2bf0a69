"""The operator's servers in a child process: the shared-memory slots, the master's side
of them in the mailbox, and the child itself on loopback (no run: the mailbox and the
page's view are driven by hand)."""

from __future__ import annotations

import json
import struct
import threading
import time

import orjson
import pytest

from common.errors import TeleopError
from common.realtime.operator_sources.server_process import (
    COUNTS_SLOT,
    INPUT_SLOT,
    OperatorServer,
    RemoteInputs,
)
from common.realtime.operator_sources.slots import Slot, shared_memory
from common.world.live_operator import LiveConfig, LiveOperator


def _slots() -> tuple[Slot, Slot]:
    _fd, mem = shared_memory(64 << 10)
    return Slot(mem, *INPUT_SLOT), Slot(mem, *COUNTS_SLOT)


def test_slot_hands_over_the_newest_whole_value_and_never_a_torn_one() -> None:
    slot, other = _slots()
    assert slot.read() is None and slot.count() == 0  # nothing written yet
    assert slot.write(b"first", 1) and slot.write(b"second, longer", 2)
    assert slot.read() == (2, b"second, longer") and slot.count() == 2
    assert other.read() is None  # slots do not overlap
    assert not slot.write(b"x" * slot.capacity + b"y", 3)  # too big: refused, kept
    assert slot.read() == (2, b"second, longer")
    # a writer caught mid-write (odd sequence): the reader gets nothing rather than a mix
    seq = struct.unpack_from("<Q", slot.mem, slot.offset)[0]
    struct.pack_into("<Q", slot.mem, slot.offset, seq + 1)
    assert slot.read() is None
    struct.pack_into("<Q", slot.mem, slot.offset, seq + 2)
    assert slot.read() == (2, b"second, longer")


def test_mailbox_takes_the_remote_newest_and_counts_what_it_skipped() -> None:
    inputs, counts = _slots()
    op = LiveOperator(LiveConfig())
    mailbox = op.mailbox
    remote = RemoteInputs(inputs, counts)
    mailbox.attach(remote)
    assert mailbox.take() is None
    # the child accepted three inputs before the loop's next tick: the newest is taken,
    # the other two count as superseded (as in one process)
    for k in (1, 2, 3):
        inputs.write(orjson.dumps([1000 + k, "web", [0.1 * k, 0.5], None, True]), k)
    assert mailbox.take() == (1003, "web", ([pytest.approx(0.3), 0.5], None, True))
    assert mailbox.take() is None
    c = mailbox.counts()
    assert (c["accepted"], c["superseded"]) == (3, 2)
    # one more, not yet taken: accepted, not superseded
    inputs.write(orjson.dumps([1010, "foxglove", None, [0.2, 0.0], True]), 4)
    assert (mailbox.counts()["accepted"], mailbox.counts()["superseded"]) == (4, 2)
    # a local (scripted) input arriving later than the remote one wins the tick
    mailbox.submit({"target": [0.0, 0.1], "clutch": True}, "script", arrival_ns=2000)
    arrival, source, _parsed = mailbox.take()
    assert (arrival, source) == (2000, "script")
    c = mailbox.counts()
    assert (c["accepted"], c["superseded"]) == (5, 3)
    # the child's rejections are merged in by reason, and its last error when newer
    mailbox.reject("malformed", "local")
    child = {"accepted": 4, "rejected": {"non_finite": 7, "malformed": 2},
             "last_error": "non_finite: from the page", "last_error_ns": time.time_ns() + 10**9}
    counts.write(orjson.dumps(child), 4)
    c = mailbox.counts()
    assert c["rejected"]["non_finite"] == 7 and c["rejected"]["malformed"] == 3
    assert c["rejected_total"] == 10 and c["last_error"] == "non_finite: from the page"
    remote.freeze()  # the child gone: the counters stay as they were
    counts.write(orjson.dumps({**child, "rejected": {"non_finite": 99}}), 4)
    assert mailbox.counts()["rejected"]["non_finite"] == 7


def test_the_page_server_runs_in_a_child_and_checks_everything_there() -> None:
    """The page and its WebSocket in the child: a flood of junk is rejected and counted
    there, the master's process gets the newest valid setpoint with the child's arrival
    stamp, the counters and the page's view cross, other origins are refused, and the
    master runs no server thread of its own."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    from common.realtime.operator_sources.feedback import OperatorFeedback

    op = LiveOperator(LiveConfig())
    feedback = OperatorFeedback(op)
    feedback.offer(1.5, [0.1, 0.5], [-0.3, 0.1], [0.3, -0.1], [0.05, 0.5], 0.101, "normal")
    server = OperatorServer(op, feedback, web=("127.0.0.1", 0), foxglove=None)
    try:
        assert not [t.name for t in threading.enumerate() if t.name == "operator-web"]
        url = f"ws://127.0.0.1:{server.web_port}/ws"
        with pytest.raises(InvalidStatus, match="403"):
            connect(url, origin="https://evil.example").__enter__()
        before = time.time_ns()
        with connect(url) as ws:
            ws.send('{"target": [0.3, 0.6], "clutch": true}')
            view = json.loads(ws.recv(timeout=10))  # the page's view, from the master
            sent = 0
            try:  # then junk as fast as it goes: the child closes the connection
                for i in range(5000):
                    ws.send(['{"target": [NaN, 0.5]}', '{"target": [9.0, 0.5]}',
                             '{"target": [0.1'][i % 3])
                    sent += 1
            except ConnectionClosed:
                pass
        after = time.time_ns()
        assert view["q_master"] == [0.1, 0.5] and view["delay_ms"] == pytest.approx(101.0)
        deadline = time.monotonic() + 10
        item = None
        while item is None and time.monotonic() < deadline:
            item = op.mailbox.take()
            time.sleep(0.01)
        assert item is not None
        arrival, source, (target, _velocity, clutch) = item
        assert (source, target, clutch) == ("web", [0.3, 0.6], True)
        assert before <= arrival <= after  # stamped in the child as the frame was read
        while time.monotonic() < deadline and op.mailbox.counts()["rejected"][
                "too_frequent"] == 0:
            time.sleep(0.02)
        c = op.mailbox.counts()
        rej = c["rejected"]
        assert rej["non_finite"] > 0 and rej["out_of_range"] > 0 and rej["malformed"] > 1
        assert rej["too_frequent"] > 0  # beyond the connection's budget, unparsed
        assert c["rejected_total"] <= sent + 1 and c["accepted"] == 1
    finally:
        server.close()
    assert server._proc.returncode == 0
    assert op.mailbox.counts()["accepted"] == 1  # kept after the child is gone


def test_a_taken_port_is_one_line_from_the_child() -> None:
    import socket

    op = LiveOperator(LiveConfig())
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        from common.realtime.operator_sources.feedback import OperatorFeedback

        with pytest.raises(TeleopError, match=f"--operator-web: cannot listen on 127.0.0.1:"
                                              f"{port}.*pick another port") as exc:
            OperatorServer(op, OperatorFeedback(op), web=("127.0.0.1", port), foxglove=None)
    assert "\n" not in str(exc.value)


def test_the_child_serves_under_the_normal_scheduler_beside_real_time_loops() -> None:
    """Beside loops under SCHED_FIFO the child's threads, the page's included while it
    reads frames, stay under the normal scheduler at nice CHILD_NICE: a page thread raised
    below the loops while it read a flood cost both loops ticks."""
    import os

    from websockets.sync.client import connect

    from common.realtime.operator_sources.feedback import OperatorFeedback
    from common.realtime.operator_sources.server_process import CHILD_NICE

    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no scheduling classes on this platform")
    op = LiveOperator(LiveConfig())
    server = OperatorServer(op, OperatorFeedback(op), web=("127.0.0.1", 0), foxglove=None,
                            rt_priority=50)
    try:
        seen: dict[int, tuple[int, int]] = {}
        with connect(f"ws://127.0.0.1:{server.web_port}/ws") as ws:
            for i in range(10):  # frames the page's thread reads (within any budget)
                ws.send(f'{{"target": [0.{i}, 0.5], "clutch": true}}')
                time.sleep(0.005)
            deadline = time.monotonic() + 10
            while op.mailbox.take() is None and time.monotonic() < deadline:
                time.sleep(0.01)  # the child has read them
            for task in os.listdir(f"/proc/{server._proc.pid}/task"):
                tid = int(task)
                seen[tid] = (os.sched_getscheduler(tid),
                             os.getpriority(os.PRIO_PROCESS, tid))
    finally:
        server.close()
    assert len(seen) > 1  # the page's thread among them
    assert set(seen.values()) == {(os.SCHED_OTHER, CHILD_NICE)}, seen
