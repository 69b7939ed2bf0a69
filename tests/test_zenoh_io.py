"""Real Zenoh on 127.0.0.1: two processes exchange StateMsgs; no discovery without endpoints."""

from __future__ import annotations

import time

import pytest
import zenoh

from common.bench.transport import sink_result, spawn_sink
from common.net.rx_filter import RxFilter
from common.net.wire import StateMsg, encode
from common.net.zenoh_io import (
    LatestSample,
    SampleQueue,
    close_session,
    declare_state_publisher,
    free_port,
    make_config,
    open_session,
    wait_for_peer,
)
from common.realtime.rate_loop import RateLoop

pytestmark = pytest.mark.net


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_until(cond, timeout_s: float = 5.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_make_config_defaults() -> None:
    cfg = make_config()
    assert cfg.get_json("mode") == '"peer"'
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    assert cfg.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert cfg.get_json("connect/endpoints") == "[]"
    ll = make_config(connect=[ep(7447)], lowlatency=True)
    assert ll.get_json("transport/unicast/lowlatency") == "true"
    assert ll.get_json("transport/unicast/qos/enabled") == "false"
    assert ll.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'


def test_make_config_from_file(tmp_path) -> None:
    p = tmp_path / "z.json5"
    p.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7999"] } }')
    cfg = make_config(config_file=str(p))
    assert cfg.get_json("listen/endpoints") == '["tcp/127.0.0.1:7999"]'
    assert cfg.get_json("scouting/gossip/enabled") == "false"
    p.write_text("{ scouting: { gossip: { enabled: true } } }")
    with pytest.warns(UserWarning, match="bypass the relay"):
        make_config(config_file=str(p), listen=[ep(0)])


@pytest.mark.parametrize("lowlatency", [False, True])
def test_two_processes_exchange_state(lowlatency: bool) -> None:
    n = 300
    port = free_port()
    proc = spawn_sink("test/state/m2s", n, listen=[ep(port)], lowlatency=lowlatency)
    session = pub = None
    try:
        session = open_session(make_config(connect=[ep(port)], lowlatency=lowlatency))
        pub = declare_state_publisher(session, "test/state/m2s")
        assert wait_until(lambda: pub.matching_status.matching, 10.0), "subscriber never matched"
        loop = RateLoop()
        loop.start()
        for i in range(n):
            k = loop.wait()
            msg = StateMsg(kind="m2s", seq=i, k=k, t_ns=time.time_ns(), r=[i * 0.5, -1.0])
            pub.put(encode(msg))
        res = sink_result(proc, timeout_s=20.0)
    finally:
        if session is not None:
            close_session(session, pub)
        if proc.poll() is None:
            proc.kill()
    assert res["rejected"] == []
    assert res["seqs"] == list(range(n))  # reliable, BLOCK: none lost, in order
    assert all(0 < d < 1_000_000_000 for d in res["delays_ns"])


def test_latest_sample_and_queue_in_process() -> None:
    port = free_port()
    a = open_session(make_config(listen=[ep(port)]))
    b = open_session(make_config(connect=[ep(port)]))
    latest, queue = LatestSample(), SampleQueue()
    s1 = b.declare_subscriber("test/latest", latest)
    s2 = b.declare_subscriber("test/latest", queue)
    pub = declare_state_publisher(a, "test/latest")
    lonely = declare_state_publisher(a, "test/nobody")  # control: no subscriber anywhere
    try:
        assert latest.take() is None and latest.count == 0
        # publish only once the route exists, or the first samples may be dropped
        assert wait_until(lambda: pub.matching_status.matching, 10.0), "subscriber never matched"
        assert not lonely.matching_status.matching
        sent = 0

        def hello() -> None:
            nonlocal sent
            pub.put(encode(StateMsg(kind="s2m", seq=sent, k=sent, t_ns=time.time_ns())))
            sent += 1

        lines: list[str] = []
        assert wait_for_peer(
            latest, "the test peer on " + ep(port), 5.0, poll=hello, out=lines.append
        )
        assert lines and lines[0].startswith("waiting for the test peer on tcp/127.0.0.1:")
        for _ in range(20):
            hello()
        assert wait_until(lambda: latest.count == sent)
        got = latest.take()
        assert got is not None and latest.take() is None  # nothing new since
        rx = RxFilter("s2m")
        assert rx.offer_bytes(got[0], got[1]) is not None
        assert rx.newest is not None and rx.newest.seq == sent - 1
        assert wait_until(lambda: queue.count == sent)
        items = queue.drain()
        assert len(items) == sent and len(queue) == 0 and queue.overflowed == 0
        rx2 = RxFilter("s2m")
        for data, t in items:
            rx2.offer_bytes(data, t)
        assert rx2.accepted == sent and rx2.rejected == 0
    finally:
        close_session(b, s1, s2)
        close_session(a, pub, lonely)


def test_wait_for_peer_times_out() -> None:
    lines: list[str] = []
    t0 = time.monotonic()
    assert not wait_for_peer(LatestSample(), "nobody", 0.2, out=lines.append)
    assert time.monotonic() - t0 < 2.0
    assert lines[0] == "waiting for nobody ..." and "gave up" in lines[-1]


def _peers(s: zenoh.Session) -> set[str]:
    return {str(z) for z in s.info.peers_zid()}


def _star(gossip: bool) -> tuple[zenoh.Session, zenoh.Session, zenoh.Session]:
    """A 'relay' C and two peers A, B that are only given C's endpoint."""
    pc = free_port()
    cfgs = [make_config(listen=[ep(pc)])]
    cfgs += [make_config(listen=[ep(free_port())], connect=[ep(pc)]) for _ in range(2)]
    if gossip:
        for c in cfgs:
            c.insert_json5("scouting/gossip/enabled", "true")
    c, a, b = (open_session(cfg) for cfg in cfgs)
    return a, b, c


@pytest.mark.parametrize("gossip", [False, True])
def test_peers_only_reach_given_endpoints(gossip: bool) -> None:
    a, b, c = _star(gossip)
    got = SampleQueue()
    sub = b.declare_subscriber("test/bypass", got)
    try:
        assert wait_until(lambda: str(c.zid()) in _peers(a) and str(c.zid()) in _peers(b))
        if gossip:
            # control: with gossip on, A learns B's locator from C and connects directly
            assert wait_until(lambda: str(b.zid()) in _peers(a))
        else:
            time.sleep(1.0)
            assert _peers(a) == {str(c.zid())}
            assert _peers(b) == {str(c.zid())}
        if gossip:
            # put until it arrives: B's subscription reaches A some time after they connect
            def put_and_check() -> bool:
                a.put("test/bypass", b"x")
                return got.count >= 1

            assert wait_until(put_and_check, 10.0)
        else:
            time.sleep(0.2)
            a.put("test/bypass", b"x")
            time.sleep(0.3)
            assert got.count == 0  # C is a peer, it does not route A's data to B
    finally:
        close_session(b, sub)
        close_session(a)
        close_session(c)


def test_unconnected_peers_do_not_find_each_other() -> None:
    a = open_session(make_config(listen=[ep(free_port())]))
    b = open_session(make_config(listen=[ep(free_port())]))
    got = SampleQueue()
    sub = b.declare_subscriber("test/alone", got)
    try:
        time.sleep(1.0)
        a.put("test/alone", b"x")
        time.sleep(0.2)
        assert _peers(a) == set() and _peers(b) == set() and got.count == 0
    finally:
        close_session(b, sub)
        close_session(a)


def test_callback_thread_runs_within_its_priority_budget() -> None:
    """SampleQueue.charge runs in the callback's own thread: with a PriorityBudget that
    thread is SCHED_FIFO one above the loop (where permitted), the samples unchanged."""
    import os

    from common.realtime.rate_loop import PriorityBudget

    port = free_port()
    a = open_session(make_config(listen=[ep(port)]))
    b = open_session(make_config(connect=[ep(port)]))
    queue, policies = SampleQueue(), []
    budget = PriorityBudget(50)

    def charge(t_ns: int) -> None:
        budget.charge(t_ns)
        policies.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    queue.charge = charge
    sub = b.declare_subscriber("test/budget", queue)
    pub = declare_state_publisher(a, "test/budget")
    try:
        assert wait_until(lambda: pub.matching_status.matching, 10.0)
        for i in range(3):
            pub.put(b"sample %d" % i)
        assert wait_until(lambda: queue.count == 3)
        assert [p for p, _ in queue.drain()] == [b"sample 0", b"sample 1", b"sample 2"]
        assert len(policies) == 3 and budget.over == 0
        if not budget.high:
            pytest.skip("SCHED_FIFO not permitted here")
        assert policies == [(os.SCHED_FIFO, 51)] * 3
    finally:
        close_session(b, sub)
        close_session(a, pub)


def test_peer_link_judges_signed_arrivals_in_the_callback_thread() -> None:
    """``PeerLink.judge_arrivals``: each arrival is HMAC-verified and judged in the
    subscriber callback's thread as it arrives, and ``drain`` returns the verdicts; what
    arrived before the call, or after ``prepare_until_ns``, comes out as verified bytes.
    A message with a wrong tag or none is judged ``auth``, a genuine one decodes."""
    import threading

    from common.net.msg_auth import MessageSigner
    from common.net.peer_link import RX_KEY, PeerLink
    from common.net.rx_filter import Decoded, Undecodable

    port = free_port()
    relay = open_session(make_config(listen=[ep(port)]))
    signer, stranger = MessageSigner(b"k" * 32), MessageSigner(b"x" * 32)
    link = PeerLink("slave", connect=ep(port), listen=ep(free_port()), signer=signer)
    pub = declare_state_publisher(relay, RX_KEY["slave"])
    judged_in: set[int] = set()
    rx = RxFilter("m2s")

    def judge(data: bytes) -> object:
        judged_in.add(threading.get_ident())
        return rx.judge_bytes(data)

    def msg(seq: int) -> bytes:
        return encode(StateMsg(kind="m2s", seq=seq, k=seq, t_ns=time.time_ns()))

    def send_three(seq: int) -> list[tuple[object, int]]:
        for payload in (signer.sign(msg(seq)), stranger.sign(msg(seq + 1)), msg(seq + 2)):
            pub.put(payload)
        got: list[tuple[object, int]] = []
        assert wait_until(lambda: bool(got.extend(link.drain())) or len(got) >= 3)
        return got

    try:
        assert wait_until(lambda: pub.matching_status.matching, 10.0)
        before = [p for p, _ in send_three(0)]
        assert type(before[0]) is bytes  # verified: the tag is off
        assert rx.offer_judged(before[0], time.time_ns()).seq == 0
        assert [rx.judge_bytes(p) for p in before[1:]] == [Undecodable("auth")] * 2
        link.judge_arrivals(judge)
        after = [p for p, _ in send_three(10)]
        assert type(after[0]) is Decoded and after[0].msg.seq == 10
        assert after[1:] == [Undecodable("auth")] * 2
        assert judged_in and threading.get_ident() not in judged_in
        # while the loop ticks (prepare_until_ns in the past), arrivals stay bytes
        link.queue.prepare_until_ns = 0
        ticking = [p for p, _ in send_three(20)]
        assert type(ticking[0]) is bytes and rx.judge_bytes(ticking[0]).msg.seq == 20
        assert [rx.judge_bytes(p) for p in ticking[1:]] == [Undecodable("auth")] * 2
    finally:
        close_session(relay, pub)
        link.close()
