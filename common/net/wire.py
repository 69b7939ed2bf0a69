"""Wire format of the master/slave state messages, and the receive-side filter.

Every message is one msgpack map with short string keys (version 1):

========  ====================  ==========  ============================================
key       field                 type        meaning
========  ====================  ==========  ============================================
``v``     ``v``                 int         wire version, always 1
``kd``    ``kind``              str         ``"m2s"`` (master to slave) or ``"s2m"``
``sq``    ``seq``               int >= 0    per-sender sequence number, starts at 0
``k``     ``k``                 int >= 0    sender tick index of the sample
``t``     ``t_ns``              int         sender CLOCK_REALTIME in ns at the sample
``r``     ``r``                 [f64 x n]   generator output r = qd_d + Lambda q_d
``q_d``   ``q_d``               [f64 x n]   generator position q_d
``qd_d``  ``qd_d``              [f64 x n]   generator velocity qd_d
``tau``   ``tau``               [f64 x n]   raw external torque: tau_op (master) / tau_env
                                            (slave)
``q``     ``q``                 [f64 x n]   robot joint position
``qd``    ``qd``                [f64 x n]   robot joint velocity
``pd``    ``peer_delay_steps``  int >= -1   delay in steps this sender measured for the
                                            other side's newest message, -1 if none yet
``ps``    ``peer_seq``          int >= -1   newest seq received from the other side, -1
                                            if none
``pv``    ``playout``           [int x 3]   optional: this sender's playout schedule
                                            [T_v before, T_v after, switch tick] in ticks
                                            (``common.control.playout``); absent when off
========  ====================  ==========  ============================================

``n`` is the arm's joint count (2 for the paper's planar arm, :data:`DIM`); the message
does not state it: every vector has n elements and the receiver checks them against the
joint count it is configured with (``n_joints`` of :func:`decode`), so a 2-DOF message is
byte for byte what it was before arms of other sizes existed. A 2-DOF message is about
180 bytes, a 7-DOF one about 440 (each further joint adds 9 bytes per vector); the
:data:`MAX_MSG_BYTES` limit leaves room for about 70 joints. Unknown extra keys are
ignored (a v1 reader accepts additions); removing or changing a field requires a new version number.

Version 2 carries a scheme other than the paper's (``common.control.schemes``): the
header keys ``v`` (= 2), ``kd``, ``sq``, ``k``, ``t``, ``tau``, ``pd``, ``ps`` as above,
plus ``sc`` (str, the scheme's kind, e.g. ``"wave"``) and ``x`` (a map from the names the
scheme declares it sends, ``Scheme.sends[role]``, to [f64 x n]); the paper's generator
fields r, q_d, qd_d are not sent, q and qd only if the scheme sends them (in ``x``). The
paper's scheme (and ``ideal``, the same controller) keeps sending version 1, byte for
byte. A receiver expects one scheme: a version-1 message is the ``paper`` scheme's, and a
message of another scheme, or missing a field its scheme declares, is rejected as
``scheme``.

:func:`decode` raises :class:`WireError` whose ``reason`` is one of :data:`WIRE_REASONS`:

- ``undecodable``: not msgpack, trailing bytes, or too large;
- ``version``: ``v`` missing, not an int, or not :data:`VERSION`;
- ``type``: not a map, a field missing, of the wrong type, or an integer out of range;
- ``length``: a vector field does not have n elements (the receiver's joint count);
- ``nonfinite``: a NaN or infinity in a vector field;
- ``kind``: ``kind`` is valid but not the kind the receiver expects;
- ``scheme``: a message of another scheme than the receiver's (see version 2 above), or
  a version-2 payload without a field the scheme declares.

:class:`common.net.rx_filter.RxFilter` adds the receive-side reasons of
:data:`RX_REASONS` (``stale``, ``duplicate``, ``negative_delay``, ``absurd_delay``,
``oversized``, ``late_hello``, ``hello_lookalike``, ``future``, ``tick_time``,
``seq_window``, ``implausible``, ``auth``) and keeps the newest message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack

VERSION = 1
VERSION_SCHEME = 2  # the message of a scheme other than the paper's
PAPER_SCHEME = "paper"  # what a version-1 message carries
KINDS = ("m2s", "s2m")
DIM = 2  # the paper's planar arm: the joint count of a receiver not told otherwise
MAX_MSG_BYTES = 4096

WIRE_REASONS = ("undecodable", "version", "type", "length", "nonfinite", "kind",
                "scheme")
RX_REASONS = ("stale", "duplicate", "negative_delay", "absurd_delay", "oversized",
              "late_hello", "hello_lookalike", "future", "tick_time", "seq_window",
              "implausible", "auth")
ALL_REASONS = WIRE_REASONS + RX_REASONS

_VEC_FIELDS = ("r", "q_d", "qd_d", "tau", "q", "qd")


def _zeros() -> list[float]:
    return [0.0] * DIM


@dataclass
class StateMsg:
    """One time-stamped state sample sent by the master (``m2s``) or the slave (``s2m``)."""

    kind: str
    seq: int
    k: int
    t_ns: int
    r: list[float] = field(default_factory=_zeros)
    q_d: list[float] = field(default_factory=_zeros)
    qd_d: list[float] = field(default_factory=_zeros)
    tau: list[float] = field(default_factory=_zeros)
    q: list[float] = field(default_factory=_zeros)
    qd: list[float] = field(default_factory=_zeros)
    peer_delay_steps: int = -1
    peer_seq: int = -1
    v: int = VERSION
    playout: list[int] | None = None  # optional key "pv"
    scheme: str = PAPER_SCHEME  # version 2: the scheme's kind (``sc``)
    x: dict[str, list[float]] | None = None  # version 2: the scheme's payload


class WireError(ValueError):
    """A received message was rejected; ``reason`` is one of :data:`WIRE_REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def encode(msg: StateMsg) -> bytes:
    """Serialize ``msg`` to msgpack bytes (layout in the module docstring)."""
    if msg.v == VERSION_SCHEME:
        return msgpack.packb(
            {
                "v": VERSION_SCHEME,
                "kd": msg.kind,
                "sq": msg.seq,
                "k": msg.k,
                "t": msg.t_ns,
                "sc": msg.scheme,
                "tau": [float(x) for x in msg.tau],
                "pd": msg.peer_delay_steps,
                "ps": msg.peer_seq,
                "x": {name: [float(e) for e in vec] for name, vec in (msg.x or {}).items()},
            },
            use_bin_type=True,
        )
    m = {
        "v": msg.v,
        "kd": msg.kind,
        "sq": msg.seq,
        "k": msg.k,
        "t": msg.t_ns,
        # list(map(float, ...)): the same floats (and bytes) as a comprehension, cheaper:
        # a 7-joint message 4.6-5.0 us against 5.5 us in a tight loop
        "r": list(map(float, msg.r)),
        "q_d": list(map(float, msg.q_d)),
        "qd_d": list(map(float, msg.qd_d)),
        "tau": list(map(float, msg.tau)),
        "q": list(map(float, msg.q)),
        "qd": list(map(float, msg.qd)),
        "pd": msg.peer_delay_steps,
        "ps": msg.peer_seq,
    }
    if msg.playout is not None:
        m["pv"] = [int(x) for x in msg.playout]
    return msgpack.packb(m, use_bin_type=True)


def _playout(m: dict[str, Any]) -> list[int] | None:
    x = m.get("pv")
    if x is None:
        return None
    if not isinstance(x, list):
        raise WireError("type", "pv is not an array")
    if len(x) != 3:
        raise WireError("length", f"pv has {len(x)} elements, expected 3")
    if any(type(e) is not int or e < 0 for e in x):
        raise WireError("type", "pv has an element that is not an int >= 0")
    return x


def _int(m: dict[str, Any], key: str, lo: int) -> int:
    x = m.get(key)
    if type(x) is not int:  # rejects bool, float and None
        raise WireError("type", f"{key} is not an int")
    if x < lo:
        raise WireError("type", f"{key}={x} < {lo}")
    return x


def _vec(m: dict[str, Any], key: str, n: int) -> list[float]:
    """The vector field ``key`` of ``m``: n finite numbers, as floats."""
    x = m.get(key)
    if not isinstance(x, list):
        raise WireError("type", f"{key} is not an array")
    if len(x) != n:
        raise WireError("length", f"{key} has {len(x)} elements, expected {n}")
    out = []
    for e in x:
        if type(e) is not float and type(e) is not int:
            raise WireError("type", f"{key} has a non-number element")
        f = float(e)
        if not math.isfinite(f):
            raise WireError("nonfinite", f"{key} has a non-finite element")
        out.append(f)
    return out


def decode(data: bytes, expected_kind: str | None = None, scheme: str = PAPER_SCHEME,
           fields: tuple[str, ...] = (), n_joints: int = DIM) -> StateMsg:
    """Parse and validate one message; raise :class:`WireError` on any defect.

    ``expected_kind`` is the kind this receiver accepts (``"m2s"`` at the slave, ``"s2m"``
    at the master); ``None`` accepts either. ``scheme`` is the scheme the receiver runs
    (``"paper"``: version 1), ``fields`` the names of the payload it needs (version 2).
    ``n_joints``: the receiver's joint count; every vector must have that many elements
    (``length`` otherwise), whatever the sender's arm.
    """
    if len(data) > MAX_MSG_BYTES:
        raise WireError("undecodable", f"{len(data)} bytes > {MAX_MSG_BYTES}")
    try:
        m = msgpack.unpackb(data, raw=False, use_list=True, strict_map_key=True)
    except Exception as e:  # msgpack raises several exception types on bad input
        raise WireError("undecodable", type(e).__name__) from None
    if not isinstance(m, dict):
        raise WireError("type", "top level is not a map")
    v = m.get("v")
    if type(v) is not int or v not in (VERSION, VERSION_SCHEME):
        raise WireError("version", f"v={v!r}")
    kind = m.get("kd")
    if not isinstance(kind, str):
        raise WireError("type", "kind is not a string")
    if kind not in KINDS or (expected_kind is not None and kind != expected_kind):
        raise WireError("kind", f"kind={kind!r}")
    t = m.get("t")
    if type(t) is not int:
        raise WireError("type", "t is not an int")
    if v == VERSION_SCHEME:
        return _decode_v2(m, kind, t, scheme, fields, n_joints)
    if scheme != PAPER_SCHEME:
        raise WireError("scheme", f"a version-1 ({PAPER_SCHEME}) message, this receiver "
                                  f"runs {scheme!r}")
    return StateMsg(
        kind=kind,
        seq=_int(m, "sq", 0),
        k=_int(m, "k", 0),
        t_ns=t,
        **{name: _vec(m, name, n_joints) for name in _VEC_FIELDS},
        peer_delay_steps=_int(m, "pd", -1),
        peer_seq=_int(m, "ps", -1),
        v=v,
        playout=_playout(m),
    )


def _decode_v2(m: dict[str, Any], kind: str, t: int, scheme: str,
               fields: tuple[str, ...], n_joints: int) -> StateMsg:
    """The rest of a version-2 message (a scheme's payload), validated."""
    sc = m.get("sc")
    if not isinstance(sc, str):
        raise WireError("type", "sc is not a string")
    if sc != scheme:
        raise WireError("scheme", f"a {sc!r} message, this receiver runs {scheme!r}")
    x = m.get("x")
    if not isinstance(x, dict):
        raise WireError("type", "x is not a map")
    missing = [name for name in fields if name not in x]
    if missing:
        raise WireError("scheme", f"x lacks {missing} of scheme {scheme!r}")
    payload = {name: _vec(x, name, n_joints) for name in fields}
    zeros = [0.0] * n_joints
    return StateMsg(kind=kind, seq=_int(m, "sq", 0), k=_int(m, "k", 0), t_ns=t,
                    tau=_vec(m, "tau", n_joints), q=payload.get("q", zeros),
                    qd=payload.get("qd", zeros),
                    peer_delay_steps=_int(m, "pd", -1), peer_seq=_int(m, "ps", -1),
                    v=VERSION_SCHEME, scheme=sc, x=payload)
