"""One side's Zenoh link to its peer through the delay relay.

The master publishes its samples on ``teleop/m2s/tx`` and receives the slave's on
``teleop/s2m/rx``; the slave the other way round. The relay republishes ``.../tx`` on
``.../rx`` after the emulated delay. :class:`PeerLink` opens the session (peer mode,
no discovery: :func:`common.net.zenoh_io.make_config`), declares the publisher and a
queueing subscriber, and closes them in the right order.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from common.net.auth import apply_auth
from common.net.msg_auth import BAD_TAG, MessageSigner
from common.net.zenoh_io import (
    OVERSIZED,
    SampleQueue,
    close_session,
    declare_state_publisher,
    make_config,
    open_session,
)

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: Key each role publishes on (the relay subscribes to it).
TX_KEY = {"master": "teleop/m2s/tx", "slave": "teleop/s2m/tx"}
#: Key each role receives on (the relay publishes the delayed copies there).
RX_KEY = {"master": "teleop/s2m/rx", "slave": "teleop/m2s/rx"}
#: The wire kind each role sends.
KIND = {"master": "m2s", "slave": "s2m"}
PEER = {"master": "slave", "slave": "master"}


class PeerLink:
    """Publisher of this role's samples and queue of the peer's arrivals (through the relay).

    ``put(payload)`` publishes; ``drain()`` returns every ``(payload, t_recv_ns)`` that
    arrived since the last call, oldest first (the subscriber callback stamps and stores
    them, and after :meth:`judge_arrivals` also judges them). ``close()`` undeclares both
    and closes the session; it is idempotent.
    """

    def __init__(self, role: str, connect: str = DEFAULT_CONNECT, listen: str | None = None,
                 config_file: str | None = None, lowlatency: bool = False,
                 queue_len: int = 8192, auth_dir: str | None = None,
                 signer: MessageSigner | None = None) -> None:
        if role not in TX_KEY:
            raise ValueError(f"role must be master or slave, got {role!r}")
        self.role = role
        cfg = make_config(listen=[listen] if listen else None, connect=[connect],
                          config_file=config_file, lowlatency=lowlatency)
        if auth_dir is not None:  # user/password, peers checked (common.net.auth)
            apply_auth(cfg, auth_dir, role)
        self.session: Any = open_session(cfg)
        self.publisher: Any = None
        self.subscriber: Any = None
        try:
            self.publisher = declare_state_publisher(self.session, TX_KEY[role])
            self.queue = SampleQueue(maxlen=queue_len)
            self.subscriber = self.session.declare_subscriber(RX_KEY[role], self.queue)
        except BaseException:
            self.close()
            raise
        self.signer = signer
        self.put = self.publisher.put
        self.drain = self.queue.drain
        if signer is not None:  # HMAC on every message (common.net.msg_auth)
            put, drain = self.publisher.put, self.queue.drain

            def signed_put(payload: bytes) -> None:
                put(signer.sign(payload))

            def verified_drain() -> list[tuple[Any, int]]:
                # bytes not yet verified; what judge_arrivals' callback made passes as is
                return [(signer.verify(p) or BAD_TAG
                         if type(p) is bytes and p is not OVERSIZED else p, t)
                        for p, t in drain()]

            self.put, self.drain = signed_put, verified_drain

    def judge_arrivals(self, judge: Callable[[bytes], object]) -> None:
        """From now on, run ``judge`` on each arrival's payload (HMAC-verified first, when
        messages are signed) in the subscriber callback's thread, as it arrives, and let
        :meth:`drain` return its verdicts in place of the bytes (arrivals queued before
        this call stay bytes). The real-time runner passes
        :meth:`~common.net.rx_filter.RxFilter.judge_bytes`: the decoding then happens
        while the loop sleeps, not in its tick, which on two cores is time the relay's
        and the peer's transport threads wait for a CPU."""
        signer = self.signer
        if signer is None:
            self.queue.prepare = judge
            return

        def verify_and_judge(payload: bytes) -> object:
            return judge(signer.verify(payload) or BAD_TAG)

        self.queue.prepare = verify_and_judge

    def relay_reachable(self) -> bool:
        """True while the session is connected to another Zenoh node (the relay; with the
        relay's gossip also its other peers)."""
        info = self.session.info
        return bool(list(info.peers_zid()) or list(info.routers_zid()))

    @property
    def overflowed(self) -> int:
        """Arrivals dropped because the loop did not drain the queue in time."""
        return self.queue.overflowed

    def close(self) -> None:
        if self.session is None:
            return
        close_session(self.session, *(e for e in (self.subscriber, self.publisher)
                                      if e is not None))
        self.session = None
