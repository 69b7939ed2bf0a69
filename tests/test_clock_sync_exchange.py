"""The clock-sync exchange without Zenoh: server, client and the continuous protocol.

``ClockSyncServer`` and ``ClockSyncClient`` only call ``declare_queryable`` / ``get`` on
the session they are given, so an in-process session that hands the client's query to the
server's callback (and its replies back) runs the whole exchange of
``common/net/clock_sync.py`` in one thread. The clock is scripted, so every timestamp of
an exchange is known and the offset and round trip are checked against the NTP formulas
computed by hand here (offset = ((t2 - t1) + (t3 - t4)) / 2, delay = (t4 - t1) - (t3 -
t2)). The continuous protocol's bytes are decoded with msgpack and the HMAC recomputed
with the standard library, against the layout the module's comment gives: request
``[1, seq, t1, epoch, step_k, step_ns]``, reply ``[1, seq, t1, t2, t3, epoch, step_k,
step_ns]``.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import msgpack
import pytest

from common.net import clock_sync
from common.net.clock_sync import (
    DEFAULT_KEY,
    MAX_PENDING,
    ClockSyncClient,
    ClockSyncServer,
    OffsetEstimator,
    ReplyChecker,
    decode_request,
    encode_reply,
    encode_request,
)
from common.net.msg_auth import MessageSigner

KEY = bytes(range(32))


# -- an in-process session and a scripted clock ------------------------------------------

@dataclass
class Bytes:
    """What a Zenoh payload offers the code: ``to_bytes()``."""

    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Query:
    payload: Bytes | None
    replies: list[tuple[str, bytes]] = field(default_factory=list)

    def reply(self, key: str, data: bytes) -> None:
        self.replies.append((key, data))


@dataclass
class Queryable:
    undeclared: bool = False

    def undeclare(self) -> None:
        self.undeclared = True


class Session:
    """Routes ``get`` to the queryable declared on the same key; records every call.

    ``tamper`` maps the server's replies to the list of replies the client receives
    (``None`` for a reply whose ``ok`` is None, as Zenoh gives for an error reply)."""

    def __init__(self, tamper: Callable[[bytes], list[bytes | None]] | None = None) -> None:
        self.queryables: dict[str, tuple[Callable[[Any], None], Queryable]] = {}
        self.gets: list[tuple[str, bytes, float]] = []
        self.tamper = tamper or (lambda data: [data])

    def declare_queryable(self, key: str, callback: Callable[[Any], None]) -> Queryable:
        q = Queryable()
        self.queryables[key] = (callback, q)
        return q

    def get(self, key: str, on_reply: Callable[[Any], None], *, payload: bytes,
            timeout: float) -> None:
        self.gets.append((key, payload, timeout))
        if key not in self.queryables:
            return
        query = Query(Bytes(payload))
        self.queryables[key][0](query)
        for _, data in query.replies:
            for delivered in self.tamper(data):
                ok = None if delivered is None else SimpleNamespace(payload=Bytes(delivered))
                on_reply(SimpleNamespace(ok=ok))


class Script(list[int]):
    """The scripted ``time_ns`` values, and the ``sleep`` calls recorded."""

    def __init__(self) -> None:
        super().__init__()
        self.sleeps: list[float] = []


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Iterator[Script]:
    """Script ``time.time_ns`` in clock_sync: append the values it must return, in
    call order; ``sleep`` only records its argument (in ``clock.sleeps``)."""
    script = Script()

    def time_ns() -> int:
        return script.pop(0)

    monkeypatch.setattr(clock_sync, "time", SimpleNamespace(time_ns=time_ns,
                                                            sleep=script.sleeps.append))
    yield script
    # every scripted value was consumed: the code read the clock as often as expected
    assert script == []


def served(session: Session | None = None) -> tuple[Session, ClockSyncClient]:
    """A session (a new one by default) with a clock-sync server up, and a client on it."""
    session = Session() if session is None else session
    ClockSyncServer(session)
    return session, ClockSyncClient(session)


def one_exchange(t1: int, t2: int, t3: int, t4: int) -> list[int]:
    """The clock values of one exchange in the order the code reads them: the client's
    send time, the server's receive and send times, the client's receive time."""
    return [t1, t2, t3, t4]


# -- the estimator's edges ------------------------------------------------------------------

def test_default_window_keeps_the_last_64_exchanges() -> None:
    est = OffsetEstimator()
    for i in range(70):
        assert est.add(0, 10, 10, 100 + i)
    assert est.n == 64
    assert est.delay_ns == 100 + 6  # exchanges 0-5 slid out
    assert ClockSyncClient(Session()).estimator._samples.maxlen == 64


@pytest.mark.parametrize("window, kept", [(1, 1), (0, 1), (-5, 1), (2, 2)])
def test_window_is_at_least_one(window: int, kept: int) -> None:
    est = OffsetEstimator(window)
    for i in range(3):
        est.add(0, 0, 0, 10 - i)
    assert est.n == kept
    assert est.delay_ns == 8  # the newest exchange is always in the window


def test_zero_round_trip_and_equal_stamps_are_consistent() -> None:
    """t4 == t1 and t3 == t2 (a coarse clock) give delay 0: a valid, exact exchange."""
    est = OffsetEstimator()
    assert est.add(5, 905, 905, 5)  # offset 900, delay 0
    assert est.offset_ns == 900 and est.delay_ns == 0 and est.uncertainty_ns == 0
    assert est.add(0, 5, 5, 10) and est.add(0, 7, 9, 9)  # t3 == t2; t4 == t3
    assert est.rejected == 0 and est.n == 3


def test_one_nanosecond_backwards_is_rejected() -> None:
    est = OffsetEstimator()
    assert not est.add(100, 200, 200, 99)  # t4 one ns before t1
    assert not est.add(100, 200, 199, 300)  # t3 one ns before t2
    assert not est.add(0, 0, 101, 100)  # round trip -1
    assert est.rejected == 3 and est.n == 0


def test_equal_round_trips_keep_the_older_exchange() -> None:
    est = OffsetEstimator()
    est.add(0, 100, 100, 100)  # delay 100, offset +50
    est.add(0, 0, 0, 100)  # delay 100, offset -50
    assert est.offset_ns == 50
    # and the smallest round trip wins whatever its position and offset
    est.add(0, -1000, -1000, 10)  # delay 10, offset -1005
    assert est.offset_ns == -1005 and est.delay_ns == 10 and est.uncertainty_ns == 5


def test_uncertainty_rounds_half_the_round_trip_up() -> None:
    est = OffsetEstimator()
    est.add(0, 0, 0, 7)
    assert est.uncertainty_ns == 4  # 3.5 ns rounded up: still a hard bound
    assert est.offset_ns == -4  # round(-3.5) to even


def test_no_exchange_yet_says_so() -> None:
    with pytest.raises(ValueError, match=r"^no clock-sync exchange yet$"):
        OffsetEstimator().summary()


def test_summary_names_every_figure() -> None:
    est = OffsetEstimator()
    est.add(0, 1300, 1350, 450)  # offset ((1300) + (1350 - 450)) / 2 = 1100, delay 400
    est.add(10, 0, 0, 0)  # rejected
    assert est.summary() == {"offset_ns": 1100, "uncertainty_ns": 200, "delay_ns": 400,
                             "n": 1, "rejected": 1}


# -- the server -------------------------------------------------------------------------------

def test_server_declares_its_key_and_answers_t1_t2_t3(clock: list[int]) -> None:
    session = Session()
    server = ClockSyncServer(session)
    assert list(session.queryables) == [DEFAULT_KEY] and server.key == DEFAULT_KEY
    callback, queryable = session.queryables[DEFAULT_KEY]
    for payload, t1 in ((Bytes(msgpack.packb(123_456)), 123_456),
                        (None, 0),  # no payload: t1 unknown, answered as 0
                        (Bytes(b"\xc1"), 0)):  # not msgpack: the same
        query = Query(payload)
        clock += [1_000, 1_250]
        callback(query)
        assert query.replies == [(DEFAULT_KEY, msgpack.packb([t1, 1_000, 1_250]))]
    assert server.served == 3
    assert not queryable.undeclared
    server.close()
    assert queryable.undeclared


def test_server_on_its_own_key() -> None:
    session = Session()
    ClockSyncServer(session, key="lab/clock")
    assert list(session.queryables) == ["lab/clock"]


# -- the client -------------------------------------------------------------------------------

def test_one_exchange_through_the_server(clock: list[int]) -> None:
    session = Session()
    ClockSyncServer(session, key="k")
    client = ClockSyncClient(session, key="k", window=4)
    # server 5 us ahead, forward path 300 ns, server holds 50 ns, return path 100 ns
    clock += one_exchange(1_000, 6_300, 6_350, 1_450)
    assert client.exchange(timeout_s=0.5)
    key, payload, timeout = session.gets[0]
    assert key == "k" and msgpack.unpackb(payload) == 1_000 and timeout == 0.5
    est = client.estimator
    assert est.delay_ns == (1_450 - 1_000) - (6_350 - 6_300) == 400
    assert est.offset_ns == ((6_300 - 1_000) + (6_350 - 1_450)) // 2 == 5_100
    assert est._samples.maxlen == 4


def test_exchange_default_timeout_is_one_second(clock: list[int]) -> None:
    session, client = served()
    clock += one_exchange(0, 10, 20, 30)
    assert client.exchange()
    assert session.gets[0][0] == DEFAULT_KEY and session.gets[0][2] == 1.0


def test_an_inconsistent_reply_is_counted_not_used(clock: list[int]) -> None:
    session, client = served()
    clock += one_exchange(1_000, 900, 800, 1_100)  # t3 < t2
    assert not client.exchange(timeout_s=0.01)
    assert client.estimator.rejected == 1 and client.estimator.n == 0


def test_only_the_first_reply_to_this_request_counts(clock: list[int]) -> None:
    """An error reply, a reply to another request (t1 differs), a malformed one and a
    second reply are ignored: the estimate is the first genuine reply's."""
    def tamper(data: bytes) -> list[bytes | None]:
        t1, t2, t3 = msgpack.unpackb(data)
        return [None, msgpack.packb([t1 + 1, t2, t3]), b"\xc1", msgpack.packb([t1, t2]),
                data, msgpack.packb([t1, t2 + 10_000, t3 + 10_000])]

    session, client = served(Session(tamper))
    # the first genuine reply's t4 is the 5th reading; the others read the clock too
    clock += [1_000, 2_000, 2_100, 1_111, 1_112, 1_113, 1_114, 1_300, 1_400]
    assert client.exchange(timeout_s=0.01)
    est = client.estimator
    assert est.n == 1
    assert est.delay_ns == (1_300 - 1_000) - (2_100 - 2_000)
    assert est.offset_ns == ((2_000 - 1_000) + (2_100 - 1_300)) // 2


def test_no_matching_reply_is_a_failed_exchange(clock: list[int]) -> None:
    session, client = served(Session(lambda data: [msgpack.packb([7, 8, 9])]))  # t1: not ours
    clock += [1_000, 2_000, 2_100, 1_300]
    assert not client.exchange(timeout_s=0.01)
    assert client.estimator.n == 0 and client.estimator.rejected == 0


def test_sync_runs_n_exchanges_with_pauses_between(clock: Script) -> None:
    sleeps = clock.sleeps
    session, client = served()
    for i in range(3):
        clock += one_exchange(i * 100, i * 100 + 20, i * 100 + 30, i * 100 + 50 + i)
    assert client.sync(n=3, interval_s=0.25, timeout_s=0.1) is client.estimator
    assert sleeps == [0.25, 0.25]  # between exchanges, not after the last
    assert [g[2] for g in session.gets] == [0.1] * 3
    assert client.estimator.n == 3 and client.estimator.delay_ns == 40


def test_sync_defaults_32_exchanges_5_ms_apart(clock: Script) -> None:
    sleeps = clock.sleeps
    session, client = served()
    for _ in range(32):
        clock += one_exchange(0, 10, 20, 30)
    client.sync()
    assert sleeps == [0.005] * 31
    assert [g[2] for g in session.gets] == [1.0] * 32


def test_sync_without_a_server_names_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(clock_sync.time, "sleep", lambda s: None)
    client = ClockSyncClient(Session(), key="lab/nobody")
    with pytest.raises(TimeoutError, match=r"^no clock-sync reply on 'lab/nobody'$"):
        client.sync(n=2, interval_s=0.0, timeout_s=0.001)


# -- the continuous protocol's bytes ------------------------------------------------------

def tag(data: bytes) -> bytes:
    return hmac.new(KEY, data, hashlib.sha256).digest()


def test_request_layout_and_defaults() -> None:
    assert msgpack.unpackb(encode_request(3, 77)) == [1, 3, 77, 0, -1, 0]
    data = encode_request(4, 88, 2, 500, -30, signer=MessageSigner(KEY))
    body = msgpack.packb([1, 4, 88, 2, 500, -30])
    assert data == body + tag(body)


def test_reply_layout_and_defaults() -> None:
    req = [1, 9, 1_000, 5, 6, 7]
    assert msgpack.unpackb(encode_reply(req, 2_000, 2_100)) == [1, 9, 1_000, 2_000, 2_100,
                                                                0, -1, 0]
    data = encode_reply(req, 2_000, 2_100, 1, 40, 3_000, signer=MessageSigner(KEY))
    body = msgpack.packb([1, 9, 1_000, 2_000, 2_100, 1, 40, 3_000])
    assert data == body + tag(body)


def test_decode_request_accepts_the_layout_only() -> None:
    body = msgpack.packb([1, 4, 88, 2, 500, -30])
    assert decode_request(body) == [1, 4, 88, 2, 500, -30]
    assert decode_request(body + tag(body), MessageSigner(KEY)) == [1, 4, 88, 2, 500, -30]
    assert decode_request(body, MessageSigner(KEY)) is None  # unsigned, a key expected
    assert decode_request(body + tag(body)[:-1] + b"\x00", MessageSigner(KEY)) is None
    for bad in ([2, 4, 88, 2, 500, -30],  # another version
                [1, 4, 88, 2, 500],  # five elements
                [1, 4, 88, 2, 500, -30, 0],  # seven
                [1, 4, 88.0, 2, 500, -30],  # a float
                [1, True, 88, 2, 500, -30],  # a bool
                [1, 4, None, 2, 500, -30],
                {"v": 1}, 1):
        assert decode_request(msgpack.packb(bad)) is None, bad
    assert decode_request(b"\xc1") is None
    assert decode_request(body + b"\x00") is None  # trailing bytes


def reply_to(request: bytes, t2: int, t3: int, **kw: Any) -> bytes:
    """The server's side, written from the layout: echo seq and t1, add the stamps."""
    _, seq, t1, *_ = msgpack.unpackb(request)
    body = msgpack.packb([1, seq, t1, t2, t3, kw.get("epoch", 0), kw.get("step_k", -1),
                          kw.get("step_ns", 0)])
    return body + tag(body) if kw.get("signed") else body


def test_checker_numbers_requests_from_one_and_echoes_their_fields() -> None:
    c = ReplyChecker()
    first = c.request(1_000)
    assert msgpack.unpackb(first) == [1, 1, 1_000, 0, -1, 0]
    assert msgpack.unpackb(c.request(2_000, 3, 70, 900)) == [1, 2, 2_000, 3, 70, 900]
    assert c.seq == 2
    got = c.check(reply_to(first, 1_500, 1_600, epoch=4, step_k=9, step_ns=-5))
    assert got == (1_000, 1_500, 1_600, 4, 9, -5)
    assert c.rejected == 0 and c.counts == {"auth": 0, "malformed": 0, "replay": 0}


def test_checker_keeps_the_newest_pending_requests() -> None:
    c = ReplyChecker()
    requests = [c.request(1_000 * (i + 1)) for i in range(MAX_PENDING + 1)]
    assert MAX_PENDING == 8
    # the oldest one is forgotten, the other eight are all still answerable
    assert c.check(reply_to(requests[0], 5, 6)) is None
    assert c.counts["replay"] == 1
    for i, req in enumerate(requests[1:], start=1):
        assert c.check(reply_to(req, 5, 6)) == (1_000 * (i + 1), 5, 6, 0, -1, 0)


def test_eight_pending_requests_are_all_answerable() -> None:
    c = ReplyChecker()
    requests = [c.request(10 + i) for i in range(MAX_PENDING)]
    for i, req in enumerate(requests):
        assert c.check(reply_to(req, 1, 2)) is not None, i


def test_checker_refuses_replays_guesses_and_malformed_replies() -> None:
    c = ReplyChecker()
    req = c.request(1_000)
    _, seq, t1, *_ = msgpack.unpackb(req)
    guess = msgpack.packb([1, seq, t1 + 1, 5, 6, 0, -1, 0])  # the right seq, wrong t1
    assert c.check(guess) is None
    assert c.check(reply_to(req, 5, 6)) is not None
    assert c.check(reply_to(req, 5, 6)) is None  # the second answer to one request
    for bad in (b"\xc1", msgpack.packb([1, seq, t1, 5, 6, 0, -1]),
                msgpack.packb([1, seq, t1, 5, 6, 0, -1, 0.5]),
                msgpack.packb([2, seq, t1, 5, 6, 0, -1, 0])):
        assert c.check(bad) is None
    assert c.counts == {"auth": 0, "malformed": 4, "replay": 2}
    assert c.rejected == 6


def test_signed_checker_refuses_what_the_key_did_not_sign() -> None:
    c = ReplyChecker(MessageSigner(KEY))
    req = c.request(1_000)
    body_and_tag = req
    body = body_and_tag[:-32]
    assert body_and_tag[-32:] == tag(body)  # the request is signed
    assert c.check(reply_to(body, 5, 6)) is None  # unsigned reply
    forged = reply_to(body, 5, 6)
    forged += hmac.new(KEY[::-1], forged, hashlib.sha256).digest()
    assert c.check(forged) is None
    assert c.counts == {"auth": 2, "malformed": 0, "replay": 0}
    assert c.check(reply_to(body, 5, 6, signed=True)) == (1_000, 5, 6, 0, -1, 0)
    assert c.rejected == 2
