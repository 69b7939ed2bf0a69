"""Wire format round trip, every reject reason, and newest-by-send-time selection."""

from __future__ import annotations

import math

import msgpack
import pytest

from common.net.rx_filter import RxFilter
from common.net.wire import (
    ALL_REASONS,
    VERSION,
    WIRE_REASONS,
    StateMsg,
    WireError,
    decode,
    encode,
)

T0 = 1_700_000_000_000_000_000  # a CLOCK_REALTIME-like ns value
MS = 1_000_000


def make(seq: int = 0, t_ns: int = T0, kind: str = "m2s", **kw) -> StateMsg:
    base = dict(
        r=[0.1, -0.2],
        q_d=[1.0, 2.0],
        qd_d=[-3.5, 4.25],
        tau=[0.5, 0.0],
        q=[1e-9, -1e9],
        qd=[7.0, 8.0],
        peer_delay_steps=500,
        peer_seq=41,
    )
    base.update(kw)
    return StateMsg(kind=kind, seq=seq, k=seq + 10, t_ns=t_ns, **base)


def raw(**changes) -> bytes:
    """A valid encoded message as a dict, with fields changed or removed (None)."""
    m = msgpack.unpackb(encode(make()))
    for key, value in changes.items():
        if value is None:
            m.pop(key)
        else:
            m[key] = value
    return msgpack.packb(m)


def reason(data: bytes, expected: str | None = "m2s") -> str:
    with pytest.raises(WireError) as ei:
        decode(data, expected)
    assert ei.value.reason in WIRE_REASONS
    return ei.value.reason


def test_round_trip_is_exact() -> None:
    msg = make(seq=7)
    data = encode(msg)
    assert isinstance(data, bytes) and len(data) < 256
    out = decode(data, "m2s")
    assert out == msg
    assert out.v == VERSION
    assert all(isinstance(x, float) for x in out.q)


def test_round_trip_s2m_and_defaults() -> None:
    msg = StateMsg(kind="s2m", seq=0, k=0, t_ns=T0)
    out = decode(encode(msg), "s2m")
    assert out == msg
    assert out.peer_delay_steps == -1 and out.peer_seq == -1
    assert decode(encode(msg)) == msg  # expected_kind None accepts either


def test_ints_in_vectors_become_floats() -> None:
    out = decode(raw(r=[1, 2]), "m2s")
    assert out.r == [1.0, 2.0] and all(type(x) is float for x in out.r)


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1", b"\x81", b"\xff\xff\xff", encode(make()) + b"\x00", b"\x00" * 10_000],
)
def test_undecodable(data: bytes) -> None:
    assert reason(data) == "undecodable"


@pytest.mark.parametrize("v", [0, 3, "1", 1.0, None, True])
def test_version(v: object) -> None:
    assert reason(raw(v=v) if v is not None else raw(v=None)) == "version"


@pytest.mark.parametrize(
    "data",
    [
        msgpack.packb([1, 2, 3]),
        msgpack.packb(1),
        raw(kd=3),
        raw(sq=1.5),
        raw(sq=-1),
        raw(sq=True),
        raw(k=None),
        raw(t="now"),
        raw(t=None),
        raw(pd=-2),
        raw(ps="x"),
        raw(r="ab"),
        raw(q={"a": 1}),
        raw(qd=[1.0, "x"]),
        raw(tau=[1.0, None]),
        raw(q=None),
    ],
)
def test_type(data: bytes) -> None:
    assert reason(data) == "type"


@pytest.mark.parametrize("key", ["r", "q_d", "qd_d", "tau", "q", "qd"])
@pytest.mark.parametrize("vec", [[], [1.0], [1.0, 2.0, 3.0]])
def test_length(key: str, vec: list[float]) -> None:
    assert reason(raw(**{key: vec})) == "length"


@pytest.mark.parametrize("key", ["r", "q_d", "qd_d", "tau", "q", "qd"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite(key: str, bad: float) -> None:
    assert reason(raw(**{key: [0.0, bad]})) == "nonfinite"


def test_nan_via_encode() -> None:
    assert reason(encode(make(tau=[math.nan, 0.0]))) == "nonfinite"


def test_kind() -> None:
    assert reason(encode(make(kind="s2m")), "m2s") == "kind"
    assert reason(raw(kd="x2y"), None) == "kind"


def test_extra_keys_ignored() -> None:
    assert decode(raw(zz=[1, 2, 3]), "m2s") == make()


# --- RxFilter -----------------------------------------------------------------------


def test_filter_counts_every_wire_reason() -> None:
    f = RxFilter("m2s")
    bad = {
        "undecodable": b"\xc1",
        "version": raw(v=3),
        "type": raw(sq="1"),
        "length": raw(q=[1.0]),
        "nonfinite": raw(qd=[math.nan, 1.0]),
        "kind": encode(make(kind="s2m")),
        "scheme": encode(StateMsg(kind="m2s", seq=9, k=9, t_ns=T0, v=2, scheme="wave",
                                  x={"q": [0.0, 0.5], "u": [0.1, 0.2], "E": [0.0, 0.0]})),
    }
    for data in bad.values():
        assert f.offer_bytes(data, T0 + MS) is None
    assert {r: f.counts[r] for r in bad} == dict.fromkeys(bad, 1)
    assert set(f.counts) == set(ALL_REASONS)
    assert f.received == len(bad) and f.accepted == 0 and f.rejected == len(bad)
    assert f.newest is None


def test_filter_stale_and_duplicate() -> None:
    f = RxFilter("m2s")
    assert f.offer_bytes(encode(make(0, T0)), T0 + MS) is not None
    assert f.offer_bytes(encode(make(2, T0 + 2 * MS)), T0 + 3 * MS) is not None
    assert f.offer_bytes(encode(make(2, T0 + 2 * MS)), T0 + 4 * MS) is None  # duplicate
    assert f.offer_bytes(encode(make(0, T0)), T0 + 4 * MS) is None  # duplicate of older
    assert f.offer_bytes(encode(make(1, T0 + MS)), T0 + 4 * MS) is None  # reordered
    assert f.counts["duplicate"] == 2
    assert f.counts["stale"] == 1
    assert f.newest is not None and f.newest.seq == 2
    assert f.accepted == 2 and f.received == 5 and f.gaps == 1


def test_filter_seq_up_but_send_time_not_later_is_stale() -> None:
    f = RxFilter("m2s")
    assert f.offer(make(0, T0 + 5 * MS), T0 + 6 * MS)
    assert not f.offer(make(1, T0 + 5 * MS), T0 + 6 * MS)
    assert f.counts["stale"] == 1


def test_filter_negative_and_absurd_delay() -> None:
    f = RxFilter("m2s", max_delay_s=10.0)
    assert not f.offer(make(0, T0), T0 - 1)
    assert not f.offer(make(1, T0), T0 + 10 * 10**9 + 1)
    assert f.offer(make(2, T0), T0 + 10 * 10**9)  # exactly the max is accepted
    assert f.counts["negative_delay"] == 1 and f.counts["absurd_delay"] == 1
    assert f.newest_delay_ns == 10 * 10**9


def test_filter_negative_tolerance_and_offset() -> None:
    f = RxFilter("m2s", negative_tolerance_ns=50_000)
    assert f.offer(make(0, T0), T0 - 40_000)
    assert not f.offer(make(1, T0 + MS), T0 + MS - 60_000)
    # sender clock 2 ms ahead of the receiver: offset = sender - receiver = +2 ms
    g = RxFilter("m2s", offset_ns=2 * MS)
    assert g.offer(make(0, T0 + 2 * MS), T0 + MS // 2)
    assert g.newest_delay_ns == MS // 2
    assert RxFilter.delay_s(make(0, T0 + 2 * MS), T0 + MS // 2, 2 * MS) == pytest.approx(5e-4)


def test_filter_keeps_newest_by_send_time_under_reordering() -> None:
    f = RxFilter("m2s")
    # sent every ms; arrive in the order 0, 3, 1, 2, 5, 4 with varying delay
    arrivals = [(0, 100), (3, 2), (1, 20), (2, 30), (5, 7), (4, 40)]
    newest = []
    for seq, extra_ms in arrivals:
        t_send = T0 + seq * MS
        f.offer_bytes(encode(make(seq, t_send)), t_send + extra_ms * MS)
        assert f.newest is not None
        newest.append(f.newest.seq)
    assert newest == [0, 3, 3, 3, 5, 5]
    assert f.counts["stale"] == 3
    assert f.newest_recv_ns == T0 + 5 * MS + 7 * MS
    assert f.delay_s(f.newest, f.newest_recv_ns) == pytest.approx(7e-3)


def test_filter_reset() -> None:
    f = RxFilter("m2s")
    f.offer(make(5, T0), T0 + 1)
    f.offer(make(5, T0), T0 + 1)
    f.reset()
    assert f.newest is None and f.rejected == 0 and f.received == 0
    assert f.offer(make(0, T0), T0 + 1)  # a restarted sender is accepted after reset


def test_filter_rejects_messages_sent_before_the_run_and_names_each_reason() -> None:
    f = RxFilter("m2s", min_send_ns=T0)
    assert not f.offer(make(0, T0 - MS), T0)  # stamped before the run's start
    assert f.last_reason == "stale"
    assert f.offer(make(1, T0 + MS), T0 + 2 * MS) and f.last_reason == ""
    assert not f.offer(make(1, T0 + MS), T0 + 3 * MS) and f.last_reason == "duplicate"
    assert f.offer_bytes(b"\xc1", T0) is None and f.last_reason == "undecodable"
    assert f.counts["stale"] == 1 and f.received == 4


# --- plausibility: size, hellos, the common timeline, physical bounds -----------------

DT = MS


def timeline_filter(**kw) -> RxFilter:
    """A filter of a run that started at T0, 1 ms ticks, the paper's bounds."""
    from common.control.limits import Limits

    return RxFilter("m2s", max_delay_s=4.0, t0_ns=T0, dt_ns=DT, min_send_ns=T0 - MS,
                    bounds=Limits().wire_bounds((2.0, 1.5)), max_peer_delay_steps=4000, **kw)


def tick(k: int, late_ns: int = 100_000, **kw) -> StateMsg:
    """A plausible message of tick k, sent ``late_ns`` after its tick's time."""
    base = dict(r=[0.1, -0.2], q_d=[0.0, 0.5], qd_d=[0.0, 0.0], tau=[0.5, 0.0],
                q=[0.0, 0.5], qd=[0.0, 0.0], peer_delay_steps=500, peer_seq=k)
    base.update(kw)
    seq = base.pop("seq", k)
    return StateMsg(kind="m2s", seq=seq, k=k, t_ns=T0 + k * DT + late_ns, **base)


def test_a_huge_sequence_number_cannot_lock_the_receiver_out() -> None:
    """The attack of issue 10: one well-formed message with seq = 2^62 at t = 3 s made every
    later genuine message stale. It is rejected, and the genuine stream goes on."""
    f = timeline_filter()
    for k in range(3000, 3010):
        assert f.offer_bytes(encode(tick(k)), T0 + k * DT + 500 * MS) is not None
    forged = tick(3010, seq=2**62)
    assert f.offer_bytes(encode(forged), T0 + 3010 * DT + 500 * MS) is None
    assert f.last_reason == "seq_window"
    for k in range(3010, 3100):
        assert f.offer_bytes(encode(tick(k)), T0 + k * DT + 500 * MS) is not None, k
    assert f.accepted == 100 and f.counts["seq_window"] == 1 and f.gaps == 3000


def test_future_ticks_and_mismatched_times_are_rejected() -> None:
    f = timeline_filter()
    now = T0 + 5000 * DT
    # tick 9000 claimed by a message sent at 5 s: the sender cannot have reached it
    assert not f.offer(tick(9000, late_ns=-4000 * DT), now)
    assert f.last_reason == "future"
    # the same message stamped in the receiver's future is a negative delay
    assert not f.offer(tick(9000), now) and f.last_reason == "negative_delay"
    # a tick 3 s older than its send time
    assert not f.offer(tick(2000, late_ns=3000 * DT), now) and f.last_reason == "tick_time"
    # a sequence number far behind the tick of its send time
    assert not f.offer(tick(4990, seq=10), now) and f.last_reason == "seq_window"
    # a loop running 0.5 s late (catch-up ticks) is genuine
    assert f.offer(tick(4400, late_ns=500 * DT), now) and f.last_reason == ""
    # a tick up to 2 ms early (clock noise) is accepted, 3 ms is not
    assert f.offer(tick(4950, late_ns=-2 * MS), now)
    assert not f.offer(tick(4990, late_ns=-3 * MS), now) and f.last_reason == "future"


@pytest.mark.parametrize("field, value", [
    ("tau", [1000.0, 1000.0]), ("tau", [0.0, -51.0]), ("r", [1e6, 0.0]), ("q", [40.0, 0.0]),
    ("qd", [0.0, 7.0]), ("q_d", [-1e300, 0.0]), ("qd_d", [6.5, 0.0]),
    ("peer_delay_steps", 4001),
])
def test_implausible_physical_fields_are_rejected(field: str, value) -> None:
    f = timeline_filter()
    assert not f.offer(tick(100, **{field: value}), T0 + 200 * DT)
    assert f.last_reason == "implausible"
    assert f.offer(tick(100), T0 + 200 * DT)  # the genuine one still gets in


def test_oversized_and_hello_lookalikes_are_counted() -> None:
    from common.net.hello import encode_hello

    f = timeline_filter()
    assert f.offer_bytes(b"\x00" * 5000, T0) is None and f.last_reason == "oversized"
    late = encode_hello(tick(0, late_ns=-50 * MS), 0, 0)  # a hello sent before t0
    assert f.offer_bytes(late, T0 + 400 * MS) is None and f.last_reason == "late_hello"
    fake = b"\x8f\xa1h" + b"\x00" * 20  # starts like a hello, is none
    assert f.offer_bytes(fake, T0 + 400 * MS) is None and f.last_reason == "hello_lookalike"
    in_run = encode_hello(tick(300), 0, 0)  # a valid hello stamped during the run
    assert f.offer_bytes(in_run, T0 + 400 * MS) is None and f.last_reason == "hello_lookalike"
    assert f.rejected == 4 and f.received == 4 and f.newest is None


def test_hmac_tag_is_checked_before_decoding() -> None:
    from common.net.msg_auth import BAD_TAG, TAG_BYTES, MessageSigner

    signer = MessageSigner(b"k" * 32)
    data = encode(tick(5))
    signed = signer.sign(data)
    assert len(signed) == len(data) + TAG_BYTES and signer.verify(signed) == data
    flipped = bytearray(signed)
    flipped[10] ^= 1
    assert signer.verify(bytes(flipped)) is None  # tampered message
    assert signer.verify(data) is None  # unsigned message
    assert MessageSigner(b"x" * 32).verify(signed) is None  # another key
    f = timeline_filter()
    assert f.offer_bytes(BAD_TAG, T0 + 10 * MS) is None and f.last_reason == "auth"
    assert f.offer_bytes(signer.verify(signed), T0 + 10 * MS) is not None


def _mixed_arrivals(n: int, seed: int = 7) -> list[tuple[bytes, int, set[str]]]:
    """A receiver's arrivals of a run with every defect mixed in, each with the reasons the
    filter may give it ("" = accepted): genuine ticks (accepted), resends of earlier ticks
    (duplicate if accepted before, stale if not, accepted if newer than the newest
    accepted), implausible torque, a huge sequence number, a future tick, the
    other kind, a bad HMAC tag, oversized, garbage, truncated and hello-like bytes."""
    import dataclasses
    import random

    from common.net.hello import encode_hello
    from common.net.msg_auth import BAD_TAG

    rng = random.Random(seed)
    out: list[tuple[bytes, int, set[str]]] = []
    accepted, newest = set(), -1  # what a correct filter has accepted so far
    for k in range(n):
        now = T0 + k * DT + 300 * MS
        good = encode(tick(k))
        m = max(0, k - rng.randint(1, 5))  # a resend of an earlier tick
        resend = "" if m > newest else "duplicate" if m in accepted else "stale"
        defects: list[tuple[bytes, set[str]]] = [
            (encode(tick(m)), {resend}),
            (encode(tick(k, tau=[1000.0, 0.0])), {"implausible"}),
            (encode(tick(k, seq=2**62)), {"seq_window"}),
            (encode(dataclasses.replace(tick(k), k=k + 10**6)), {"future"}),
            (encode(StateMsg(kind="s2m", seq=k, k=k, t_ns=T0 + k * DT)), {"kind"}),
            (BAD_TAG, {"auth"}), (good + bytes(5000), {"oversized"}),
            (rng.randbytes(rng.randint(1, 200)), {"undecodable", "type", "hello_lookalike"}),
            (good[:rng.randint(1, len(good) - 1)], {"undecodable"}),
            (encode_hello(tick(k), 0, 0), {"hello_lookalike"}),
            (encode_hello(tick(0, late_ns=-50 * MS), 0, 0), {"late_hello"}),
        ]
        data, expected = (good, {""}) if rng.random() < 0.5 else rng.choice(defects)
        if expected == {""}:
            seq = k if data is good else m
            accepted.add(seq)
            newest = seq
        out.append((data, now, expected))
    return out


def test_judging_bytes_in_another_thread_gives_each_arrival_its_verdict() -> None:
    """The real-time runner judges what needs only the bytes in the subscriber callback's
    thread (``judge_bytes``) and counts in its tick (``offer_judged``): over a stream with
    every defect, each arrival gets the verdict its defect calls for, the same as
    ``offer_bytes`` in one step; judging changes nothing in the filter."""
    from concurrent.futures import ThreadPoolExecutor

    arrivals = _mixed_arrivals(3000)
    one_step, apart = timeline_filter(), timeline_filter()
    before = dict(vars(apart), counts=dict(apart.counts))
    with ThreadPoolExecutor(1) as callback_thread:
        verdicts = list(callback_thread.map(apart.judge_bytes, [a[0] for a in arrivals]))
    assert dict(vars(apart), counts=dict(apart.counts)) == before
    for (data, t, expected), verdict in zip(arrivals, verdicts, strict=True):
        accepted = apart.offer_judged(verdict, t)
        assert apart.last_reason in expected, (data[:40], apart.last_reason, expected)
        assert (accepted is not None) == (apart.last_reason == "")
        assert one_step.offer_bytes(data, t) == accepted
        assert one_step.last_reason == apart.last_reason
    assert one_step.counts == apart.counts and one_step.accepted == apart.accepted > 1000
    assert apart.received == len(arrivals)
    assert sum(1 for c in apart.counts.values() if c) >= 11  # every defect was in the stream
    # bytes queued before the callback began judging are judged by offer_judged itself
    raw_bytes = timeline_filter()
    for data, t, _ in arrivals:
        raw_bytes.offer_judged(data, t)
    assert raw_bytes.counts == apart.counts and raw_bytes.accepted == apart.accepted


def test_relay_peeks_the_header_of_a_signed_message() -> None:
    from common.net.msg_auth import MessageSigner
    from netem.relay import peek_header

    m = tick(7)
    assert peek_header(MessageSigner(b"k" * 32).sign(encode(m))) == (m.seq, m.t_ns)
    assert peek_header(b"\xc1") == (None, None)


def test_version_1_bytes_unchanged() -> None:
    """The paper's message is the version-1 map, byte for byte (independent packing)."""
    msg = make(3, T0, r=[0.1, 0.2], q_d=[0.3, 0.4], qd_d=[0.5, 0.6], tau=[0.7, 0.8],
               q=[0.9, 1.0], qd=[1.1, 1.2], peer_delay_steps=500, peer_seq=2)
    expected = msgpack.packb({"v": 1, "kd": "m2s", "sq": 3, "k": 13, "t": T0,
                              "r": [0.1, 0.2], "q_d": [0.3, 0.4], "qd_d": [0.5, 0.6],
                              "tau": [0.7, 0.8], "q": [0.9, 1.0], "qd": [1.1, 1.2],
                              "pd": 500, "ps": 2}, use_bin_type=True)
    assert encode(msg) == expected


def _v2(scheme: str = "wave", **x: list[float]) -> StateMsg:
    payload = x or {"q": [0.0, 0.5], "u": [0.1, -0.2], "E": [1e-6, 2e-6]}
    return StateMsg(kind="m2s", seq=4, k=4, t_ns=T0, tau=[0.5, 0.0], v=2, scheme=scheme,
                    x=payload, peer_delay_steps=7, peer_seq=1)


def test_version_2_round_trip() -> None:
    m = decode(encode(_v2()), "m2s", "wave", ("q", "u", "E"))
    assert m.v == 2 and m.scheme == "wave" and m.x == {"q": [0.0, 0.5], "u": [0.1, -0.2],
                                                       "E": [1e-6, 2e-6]}
    assert m.q == [0.0, 0.5] and m.tau == [0.5, 0.0] and m.peer_delay_steps == 7
    assert msgpack.unpackb(encode(_v2()))["sc"] == "wave"


@pytest.mark.parametrize("data, scheme, fields", [
    (None, "paper", ()),  # a wave message at a paper receiver
    ("v1", "wave", ("q", "u", "E")),  # a paper message at a wave receiver
    (None, "tdpa", ("q", "qd", "E")),  # another classic scheme
    ("short", "wave", ("q", "u", "E")),  # a declared field missing
])
def test_scheme_mismatch_is_rejected(data: str | None, scheme: str,
                                     fields: tuple[str, ...]) -> None:
    raw_bytes = {None: encode(_v2()), "v1": encode(make()),
                 "short": encode(_v2(q=[0.0, 0.5], u=[0.1, 0.1]))}[data]
    with pytest.raises(WireError) as ei:
        decode(raw_bytes, "m2s", scheme, fields)
    assert ei.value.reason == "scheme"
    f = RxFilter("m2s", scheme=scheme, scheme_fields=fields)
    assert f.offer_bytes(raw_bytes, T0 + MS) is None and f.counts["scheme"] == 1


def test_version_2_payload_checked() -> None:
    with pytest.raises(WireError) as ei:
        decode(encode(_v2(q=[0.0, 0.5], u=[math.inf, 0.0], E=[0.0, 0.0])), "m2s", "wave",
               ("q", "u", "E"))
    assert ei.value.reason == "nonfinite"
    with pytest.raises(WireError) as ei:
        decode(encode(_v2(q=[0.0], u=[0.0, 0.0], E=[0.0, 0.0])), "m2s", "wave",
               ("q", "u", "E"))
    assert ei.value.reason == "length"
