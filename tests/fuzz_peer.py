"""An attacker for the fuzz and attack tests: a Zenoh peer that reaches the relay.

It learns the run's timeline from the delayed genuine traffic the relay publishes (tick k
and send time of each sample give t0 = t - k dt), then forges messages that the relay
forwards to the receivers. ``fuzz`` cycles through :data:`CATEGORIES`; ``attack`` sends
the two forged-packet attacks of issue 10 (one message with seq = 2^62 at t = 3 s, then 50
with tau = [1000, 1000]), well-formed and stamped on the current tick, so that only the
receiver's plausibility checks (or the relay's access control) stand in their way.
"""

from __future__ import annotations

import json
import random
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from common.net.hello import encode_hello
from common.net.wire import StateMsg, decode, encode
from common.net.zenoh_io import close_session, make_config, open_session

DT_NS = 1_000_000
KINDS = {"m2s": "teleop/m2s/tx", "s2m": "teleop/s2m/tx"}
CATEGORIES = ("garbage", "truncated", "wrong_type", "version", "nonfinite", "wrong_kind",
              "oversized", "huge", "future_tick", "huge_seq", "implausible_torque",
              "implausible_speed", "hello_lookalike", "valid_hello", "negative_delay",
              "replay")


class Attacker:
    """A peer connected to the relay that sniffs the rx keys and publishes on the tx keys."""

    def __init__(self, endpoint: str, lowlatency: bool = True, auth_dir: str | None = None,
                 role: str | None = None) -> None:
        def config() -> zenoh.Config:
            cfg = make_config(listen=[], connect=[endpoint], lowlatency=lowlatency)
            if auth_dir:
                from common.net.auth import apply_auth

                apply_auth(cfg, auth_dir, role or "slave")
            return cfg

        self.session = open_session(config())
        self.t0_ns: int | None = None
        self.samples = 0
        self.frozen = False  # the timeline is fixed once learnt (our own forgeries come back)
        self.last: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self.subs = [self.session.declare_subscriber(f"teleop/{d}/rx", self._sniff(d))
                     for d in KINDS]
        # BLOCK: the attacker's own Zenoh must not drop its small messages behind the big
        # ones (the test counts what reaches the receivers)
        self.pubs = {d: self.session.declare_publisher(
            k, congestion_control=zenoh.CongestionControl.BLOCK) for d, k in KINDS.items()}
        # the fuzz's 1 MB messages go over a link of their own: on a low-latency link the
        # first one exceeds the batch size the relay negotiated, and the relay closes the
        # link ("Batch len is invalid"); on the shared link the rest of the fuzz was then
        # lost until Zenoh reconnected, which on a loaded machine took the whole fuzz (4 s)
        self.big_session = open_session(config())
        self.big_pubs = {d: self.big_session.declare_publisher(
            k, congestion_control=zenoh.CongestionControl.BLOCK) for d, k in KINDS.items()}
        self.sent: Counter[str] = Counter()
        self.sent_log: list[tuple[str, int]] = []  # (category, send time ns) per message

    def _sniff(self, direction: str) -> Any:
        def cb(sample: Any) -> None:
            data = sample.payload.to_bytes()
            try:
                m = decode(data)
            except Exception:  # noqa: BLE001 - our own junk comes back too
                try:  # a signed message: the map, then a 32-byte tag it cannot forge
                    m = decode(data[:-32])
                except Exception:  # noqa: BLE001
                    return
            if m.k > 0:
                t0 = m.t_ns - m.k * DT_NS
                with self._lock:
                    if not self.frozen:
                        self.t0_ns = t0 if self.t0_ns is None else min(self.t0_ns, t0)
                        self.samples += 1
                        self.last[direction] = data
        return cb

    def wait_timeline(self, timeout_s: float = 60.0, directions: int = 2) -> int:
        """The run's t0, learnt from 50 genuine samples seen in ``directions`` directions
        (2: the fuzz replays both; 1: a peer holding one side's credentials may subscribe
        only to that side's rx key, and the timeline is all the attacks need)."""
        end = time.monotonic() + timeout_s
        while ((self.samples < 50 or len(self.last) < directions)
               and time.monotonic() < end):
            time.sleep(0.01)
        if self.t0_ns is None:
            raise TimeoutError("no genuine traffic seen on the relay's rx keys")
        with self._lock:
            self.frozen = True
        return self.t0_ns

    def tick_now(self) -> tuple[int, int]:
        now = time.time_ns()
        assert self.t0_ns is not None
        return max(0, (now - self.t0_ns) // DT_NS), now

    def forged(self, direction: str, **fields: Any) -> StateMsg:
        k, now = self.tick_now()
        base: dict[str, Any] = dict(kind=direction, seq=k, k=k, t_ns=now, r=[0.0, 0.75],
                                    q_d=[0.0, 0.5], qd_d=[0.0, 0.0], tau=[0.0, 0.0],
                                    q=[0.0, 0.5], qd=[0.0, 0.0], peer_delay_steps=200,
                                    peer_seq=k)
        base.update(fields)
        return StateMsg(**base)

    def message(self, category: str, direction: str, rng: random.Random) -> bytes:
        good = encode(self.forged(direction))
        body = msgpack.unpackb(good)
        k, now = self.tick_now()
        other = "s2m" if direction == "m2s" else "m2s"
        if category == "garbage":
            return rng.randbytes(rng.randint(1, 300))
        if category == "truncated":
            return good[:rng.randint(1, len(good) - 1)]
        if category == "wrong_type":
            return msgpack.packb({**body, rng.choice(["sq", "k", "t", "r", "pd"]): "x"})
        if category == "version":
            return msgpack.packb({**body, "v": rng.choice([0, 2, 99, "1"])})
        if category == "nonfinite":
            return msgpack.packb({**body, rng.choice(["r", "tau", "q", "qd"]):
                                  [float("nan"), float("inf")]})
        if category == "wrong_kind":
            return encode(self.forged(other))
        if category == "oversized":
            return good + bytes(rng.randint(4096, 8192))
        if category == "huge":
            return bytes(1 << 20)  # 1 MB
        if category == "future_tick":
            return encode(self.forged(direction, k=k + rng.randint(10, 10**9),
                                      seq=k + rng.randint(10, 10**9)))
        if category == "huge_seq":
            return encode(self.forged(direction, seq=rng.choice([2**62, 2**63 - 1,
                                                                 k + 10**6])))
        if category == "implausible_torque":
            return encode(self.forged(direction, tau=[1000.0, 1000.0]))
        if category == "implausible_speed":
            return encode(self.forged(direction, qd=[50.0, -50.0], r=[1e5, 0.0]))
        if category == "hello_lookalike":
            return b"\x8f\xa1h" + rng.randbytes(rng.randint(0, 200))
        if category == "valid_hello":
            return encode_hello(self.forged(direction), 0, 0)
        if category == "negative_delay":  # stamped 10 s ahead: still in the future when
            # it arrives, however long a starved machine holds it (1 s ahead was not: a
            # message held over 1 s is indistinguishable from a stalled sender's catch-up)
            return encode(self.forged(direction, t_ns=now + 10 * 10**9))
        if category == "replay":  # a genuine message of this direction, seen before
            with self._lock:
                return self.last.get(direction, b"\xc1")
        raise ValueError(category)

    def fuzz(self, n: int, rate_hz: float, seed: int = 7) -> Counter[str]:
        """Publish ``n`` messages, cycling through the categories and both directions."""
        rng = random.Random(seed)
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for i in range(n):
            cat = CATEGORIES[i % len(CATEGORIES)]
            d = "m2s" if (i // len(CATEGORIES)) % 2 == 0 else "s2m"
            (self.big_pubs if cat == "huge" else self.pubs)[d].put(self.message(cat, d, rng))
            self.sent[cat] += 1
            self.sent_log.append((cat, time.time_ns()))
            t_next += period
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return self.sent

    def flood(self, seconds: float, rate_hz: float, size: int = 1 << 20, at_least: int = 0,
              max_seconds: float | None = None) -> int:
        """``size``-byte payloads at ``rate_hz`` to both input keys for ``seconds``, and on
        until ``at_least`` went out or ``max_seconds`` passed (a loaded machine gives the
        sender a fraction of the rate). Returns how many went out."""
        blob = bytes(size)
        start = time.monotonic()
        end, last = start + seconds, start + max(seconds, max_seconds or seconds)
        n = 0
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        while (now := time.monotonic()) < end or (n < at_least and now < last):
            for pub in self.pubs.values():
                pub.put(blob)
                n += 1
            t_next += 2 * period
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        return n

    def attack(self, at_s: float = 3.0) -> dict[str, int]:
        """Issue 10's two forged-packet attacks on the master's key, at t = ``at_s``."""
        assert self.t0_ns is not None
        while time.time_ns() < self.t0_ns + int(at_s * 1e9):
            time.sleep(0.001)
        self.pubs["m2s"].put(encode(self.forged("m2s", seq=2**62)))
        time.sleep(0.5)
        for _ in range(50):
            self.pubs["m2s"].put(encode(self.forged("m2s", tau=[1000.0, 1000.0])))
            time.sleep(0.01)
        return {"huge_seq": 1, "torque_1000": 50}

    def close(self) -> None:
        close_session(self.big_session, *self.big_pubs.values())
        close_session(self.session, *self.subs, *self.pubs.values())


def endpoint_from_stderr(lines: list[str], timeout_s: float = 60.0) -> str:
    """The relay endpoint ``teleop up`` announces on stderr."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for ln in list(lines):
            if ln.startswith("teleop up: relay on "):
                return ln.split("relay on ", 1)[1].split(";", 1)[0]
        time.sleep(0.05)
    raise TimeoutError("teleop up did not announce its relay: " + " | ".join(lines[-5:]))


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")
