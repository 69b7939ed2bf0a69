"""The wire format at its edges: every rejection's line, every limit exactly, version 2.

Against the layout of ``common/net/wire.py``'s docstring, with messages built here by
msgpack directly, not by ``encode``:

* a rejection is one line ``reason: detail`` whose detail names the field and what would
  have been accepted (the project's standard for bad input);
* a message of exactly :data:`MAX_MSG_BYTES` is decoded, one byte more is not; map keys
  must be strings; ``pd`` and ``ps`` accept -1 (none yet) and nothing lower, ``sq`` and
  ``k`` accept 0; the playout key ``pv`` holds exactly three ints >= 0, 0 included;
* a version-2 message carries its header fields through, and ``q``/``qd`` come from its
  payload when the scheme sends them, zeros of the receiver's joint count when not;
* the bytes follow the current msgpack specification (``str 8`` for a string of 32-255
  bytes), which any msgpack reader expects.
"""

from __future__ import annotations

import math

import msgpack
import pytest

from common.net.wire import MAX_MSG_BYTES, StateMsg, WireError, decode, encode

T0 = 1_700_000_000_000_000_000
V1 = {"v": 1, "kd": "m2s", "sq": 3, "k": 13, "t": T0, "r": [0.1, 0.2], "q_d": [0.3, 0.4],
      "qd_d": [0.5, 0.6], "tau": [0.7, 0.8], "q": [0.9, 1.0], "qd": [1.1, 1.2], "pd": 500,
      "ps": 2}
V2 = {"v": 2, "kd": "s2m", "sq": 8, "k": 21, "t": T0 + 5, "sc": "wave", "tau": [0.5, -0.5],
      "pd": 40, "ps": 7, "x": {"q": [0.0, 0.5], "u": [0.1, -0.2], "E": [1e-6, 2e-6]}}
WAVE = ("q", "u", "E")


def packed(base: dict[str, object], changes: dict[str, object]) -> bytes:
    """``base`` packed by msgpack, with keys changed or removed (None)."""
    m = dict(base)
    for key, value in changes.items():
        if value is None:
            m.pop(key)
        else:
            m[key] = value
    return msgpack.packb(m)


def v1(**changes: object) -> bytes:
    """The version-1 map with keys changed or removed (None)."""
    return packed(V1, changes)


def v2(x: object = None, **changes: object) -> bytes:
    """The version-2 map with its extension ``x`` replaced and keys changed or removed."""
    return packed(V2 if x is None else {**V2, "x": x}, changes)


def rejection(data: bytes, expected_kind: str | None = "m2s", scheme: str = "paper",
              fields: tuple[str, ...] = (), n_joints: int = 2) -> WireError:
    with pytest.raises(WireError) as ei:
        decode(data, expected_kind, scheme, fields, n_joints)
    return ei.value


# -- the one line of each rejection ------------------------------------------------------

@pytest.mark.parametrize("data, kind, scheme, fields, line", [
    (b"\x00" * 5000, "m2s", "paper", (), "undecodable: 5000 bytes > 4096"),
    (msgpack.packb([1, 2]), "m2s", "paper", (), "type: top level is not a map"),
    (v1(v=3), "m2s", "paper", (), "version: v=3"),
    (v1(v="1"), "m2s", "paper", (), "version: v='1'"),
    (v1(kd=7), "m2s", "paper", (), "type: kind is not a string"),
    (v1(kd="s2m"), "m2s", "paper", (), "kind: kind='s2m'"),
    (v1(t=1.5), "m2s", "paper", (), "type: t is not an int"),
    (v1(), "m2s", "wave", WAVE,
     "scheme: a version-1 (paper) message, this receiver runs 'wave'"),
    (v1(sq="3"), "m2s", "paper", (), "type: sq is not an int"),
    (v1(sq=-1), "m2s", "paper", (), "type: sq=-1 < 0"),
    (v1(k=-4), "m2s", "paper", (), "type: k=-4 < 0"),
    (v1(pd=-2), "m2s", "paper", (), "type: pd=-2 < -1"),
    (v1(ps=-2), "m2s", "paper", (), "type: ps=-2 < -1"),
    (v1(r="ab"), "m2s", "paper", (), "type: r is not an array"),
    (v1(q_d=[1.0]), "m2s", "paper", (), "length: q_d has 1 elements, expected 2"),
    (v1(qd=[1.0, "x"]), "m2s", "paper", (), "type: qd has a non-number element"),
    (v1(tau=[math.nan, 0.0]), "m2s", "paper", (), "nonfinite: tau has a non-finite element"),
    (v1(pv="abc"), "m2s", "paper", (), "type: pv is not an array"),
    (v1(pv=[1, 2]), "m2s", "paper", (), "length: pv has 2 elements, expected 3"),
    (v1(pv=[1, 2, -1]), "m2s", "paper", (), "type: pv has an element that is not an int >= 0"),
    (v2(sc=5), "s2m", "wave", WAVE, "type: sc is not a string"),
    (v2(sc="tdpa"), "s2m", "wave", WAVE, "scheme: a 'tdpa' message, this receiver runs 'wave'"),
    (v2(x=[1.0, 2.0]), "s2m", "wave", WAVE, "type: x is not a map"),
    (v2(x={"q": [0.0, 0.0]}), "s2m", "wave", WAVE,
     "scheme: x lacks ['u', 'E'] of scheme 'wave'"),
    (v2(pd=-2), "s2m", "wave", WAVE, "type: pd=-2 < -1"),
    (v2(ps=-3), "s2m", "wave", WAVE, "type: ps=-3 < -1"),
    (v2(sq=-1), "s2m", "wave", WAVE, "type: sq=-1 < 0"),
    (v2(k=None), "s2m", "wave", WAVE, "type: k is not an int"),
])
def test_each_rejection_is_one_line_naming_the_field_and_what_is_accepted(
        data: bytes, kind: str, scheme: str, fields: tuple[str, ...], line: str) -> None:
    err = rejection(data, kind, scheme, fields)
    assert str(err) == line
    reason, detail = line.split(": ", 1)
    assert err.reason == reason and err.detail == detail


@pytest.mark.parametrize("data", [b"\xc1", b"\x81", V1 and msgpack.packb(V1) + b"\x00"])
def test_undecodable_names_what_msgpack_found(data: bytes) -> None:
    try:
        msgpack.unpackb(data)
    except Exception as exc:  # noqa: BLE001 - whatever msgpack raises is the detail
        found = type(exc).__name__
    else:  # pragma: no cover - each input is bad msgpack
        pytest.fail("msgpack accepted it")
    err = rejection(data)
    assert err.reason == "undecodable" and err.detail == found
    assert str(err) == f"undecodable: {found}"


def test_wire_error_without_detail_is_its_reason() -> None:
    err = WireError("kind")
    assert str(err) == "kind" and err.detail == "" and err.reason == "kind"
    err = WireError("type", "x is not a map")
    assert str(err) == "type: x is not a map" and err.detail == "x is not a map"
    assert isinstance(err, ValueError)


# -- limits, exactly -------------------------------------------------------------------------

def padded(size: int) -> bytes:
    """A valid version-1 message of exactly ``size`` bytes (an ignored extra key)."""
    for pad in range(size):
        data = v1(zz="a" * pad)
        if len(data) == size:
            return data
    raise AssertionError(size)


def test_a_message_of_exactly_the_limit_is_decoded() -> None:
    assert MAX_MSG_BYTES == 4096
    assert decode(padded(MAX_MSG_BYTES), "m2s").seq == 3
    assert rejection(padded(MAX_MSG_BYTES + 1)).reason == "undecodable"


def test_map_keys_must_be_strings() -> None:
    data = msgpack.packb({**V1, 7: 1})
    assert rejection(data).reason == "undecodable"
    assert rejection(msgpack.packb({**V2, "x": {**V2["x"], 3: [0.0, 0.0]}}), "s2m", "wave",
                     WAVE).reason == "undecodable"


def test_lowest_accepted_integers() -> None:
    m = decode(v1(sq=0, k=0, pd=-1, ps=-1), "m2s")
    assert (m.seq, m.k, m.peer_delay_steps, m.peer_seq) == (0, 0, -1, -1)
    m = decode(v2(sq=0, k=0, pd=-1, ps=-1), "s2m", "wave", WAVE)
    assert (m.seq, m.k, m.peer_delay_steps, m.peer_seq) == (0, 0, -1, -1)


# -- the playout key -------------------------------------------------------------------------

def test_playout_round_trip_and_absence() -> None:
    assert decode(v1(), "m2s").playout is None
    assert decode(v1(pv=[0, 0, 0]), "m2s").playout == [0, 0, 0]
    assert decode(v1(pv=[3, 40, 12_000]), "m2s").playout == [3, 40, 12_000]
    msg = decode(v1(pv=[3, 40, 12_000]), "m2s")
    assert encode(msg) == v1(pv=[3, 40, 12_000])  # the key "pv", the ints as they were
    assert "pv" not in msgpack.unpackb(encode(decode(v1(), "m2s")))


@pytest.mark.parametrize("pv, reason", [
    ([1, 2, 3, 4], "length"), ([], "length"), ([1, 2.0, 3], "type"), ([True, 1, 2], "type"),
    ([1, None, 2], "type"), ({"a": 1}, "type"), (5, "type"),
])
def test_playout_must_be_three_ints_at_least_zero(pv: object, reason: str) -> None:
    assert rejection(v1(pv=pv)).reason == reason


def test_encode_writes_playout_ints() -> None:
    import numpy as np

    msg = decode(v1(), "m2s")
    msg.playout = [np.int64(2), np.int64(5), np.int64(9)]
    out = msgpack.unpackb(encode(msg))
    assert out["pv"] == [2, 5, 9] and all(type(e) is int for e in out["pv"])


# -- version 2 -------------------------------------------------------------------------------

def test_version_2_header_fields_are_carried() -> None:
    m = decode(v2(), "s2m", "wave", WAVE)
    assert (m.kind, m.seq, m.k, m.t_ns, m.v, m.scheme) == ("s2m", 8, 21, T0 + 5, 2, "wave")
    assert (m.peer_delay_steps, m.peer_seq) == (40, 7) and m.tau == [0.5, -0.5]
    assert m.x == V2["x"] and m.q == [0.0, 0.5] and m.qd == [0.0, 0.0]  # wave sends no qd


def test_version_2_q_and_qd_from_the_payload_or_zeros_of_the_joint_count() -> None:
    x = {"q": [0.1, 0.2, 0.3], "qd": [-1.0, -2.0, -3.0], "E": [0.0, 0.0, 0.0]}
    m = decode(v2(x=x, sc="tdpa", tau=[1.0, 2.0, 3.0]), "s2m", "tdpa", ("q", "qd", "E"), n_joints=3)
    assert m.q == [0.1, 0.2, 0.3] and m.qd == [-1.0, -2.0, -3.0]
    x = {"u": [0.5, 0.5, 0.5], "E": [0.0, 0.0, 0.0]}
    m = decode(v2(x=x, sc="u-only", tau=[1.0, 2.0, 3.0]), "s2m", "u-only", ("u", "E"),
               n_joints=3)
    assert m.q == [0.0, 0.0, 0.0] and m.qd == [0.0, 0.0, 0.0]
    assert m.x == x
    # extra payload names the scheme does not declare are not kept
    m = decode(v2(x={**V2["x"], "zz": [9.0, 9.0]}), "s2m", "wave", WAVE)
    assert set(m.x or {}) == set(WAVE)


def test_version_2_tau_has_the_joint_count() -> None:
    x = {"q": [0.0] * 3, "u": [0.0] * 3, "E": [0.0] * 3}
    assert rejection(v2(x=x), "s2m", "wave", WAVE, n_joints=3).reason == "length"


def test_version_2_encoding_is_the_documented_map() -> None:
    msg = StateMsg(kind="s2m", seq=8, k=21, t_ns=T0 + 5, tau=[0.5, -0.5], v=2, scheme="wave",
                   x={"q": [0, 0.5], "u": [0.1, -0.2], "E": [1e-6, 2e-6]},
                   peer_delay_steps=40, peer_seq=7)
    assert encode(msg) == msgpack.packb(V2)


def test_long_strings_use_the_current_msgpack_string_format() -> None:
    """A string of 40 bytes (here the kind, and a version-2 scheme name) is packed as
    ``str 8`` (0xd9, then the length byte), not as the old specification's ``raw 16``
    (0xda): the bytes any current msgpack reader expects."""
    name = "s" * 40
    str8 = b"\xd9\x28" + name.encode()
    assert str8 in encode(StateMsg(kind=name, seq=0, k=0, t_ns=T0, playout=[1, 2, 3]))
    assert str8 in encode(StateMsg(kind=name, seq=0, k=0, t_ns=T0))
    assert encode(StateMsg(kind="m2s", seq=0, k=0, t_ns=T0, v=2, scheme=name,
                           x={})).count(str8) == 1


def test_a_message_built_without_vectors_holds_zeros() -> None:
    """The vectors a sender does not set (a version-2 message has no generator fields)
    are zeros of the paper's 2 joints, so a receiver never reads stale numbers."""
    msg = StateMsg(kind="m2s", seq=0, k=0, t_ns=T0)
    for name in ("r", "q_d", "qd_d", "tau", "q", "qd"):
        assert getattr(msg, name) == [0.0, 0.0], name
    assert msg.r is not msg.q  # one list each
    assert (msg.peer_delay_steps, msg.peer_seq, msg.v, msg.playout) == (-1, -1, 1, None)
