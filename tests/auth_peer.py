"""Helper of tests/test_auth.py, run inside a network namespace.

``receive AUTH RELAY LISTEN SECONDS``: the slave's real link (PeerLink with ``--auth``) to
the relay, listening on LISTEN too; prints ``{"tags": {tag: count}}`` of what arrived on its
receive key, GRACE_S after a line on its stdin (the test's word that every peer is done) or
after SECONDS at most.
``publish ENDPOINT KEY TAG COUNT [AUTH ROLE]``: a peer that connects to ENDPOINT (with
ROLE's credentials from AUTH, or none) and publishes COUNT wire messages tagged TAG (in
``q_d[0]``) on KEY.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter

from common.net.wire import StateMsg, decode, encode
from common.net.zenoh_io import close_session, make_config, open_session

#: how long a receiver keeps draining after the peers are done (their last messages cross
#: a 0 ms relay in a few ms; each peer waits 0.5 s after its last one before it ends)
GRACE_S = 1.0


def end_on_stdin(seconds: float) -> list[float]:
    """``[end]``: monotonic time ``seconds`` from now, brought forward to ``GRACE_S`` after
    a line arrives on stdin (read by a daemon thread)."""
    import threading

    end = [time.monotonic() + seconds]

    def wait_for_line() -> None:
        if sys.stdin.readline():
            end[0] = min(end[0], time.monotonic() + GRACE_S)

    threading.Thread(target=wait_for_line, daemon=True).start()
    return end


def receive(auth: str, relay: str, listen: str, seconds: float) -> None:
    from common.net.peer_link import PeerLink

    link = PeerLink("slave", connect=relay, listen=listen, auth_dir=auth)
    tags: Counter[str] = Counter()
    print("ready", flush=True)
    end = end_on_stdin(seconds)
    while time.monotonic() < end[0]:
        for data, _ in link.drain():
            try:
                tags[str(int(decode(data).q_d[0]))] += 1
            except Exception:  # noqa: BLE001 - count anything else as junk
                tags["junk"] += 1
        time.sleep(0.01)
    link.close()
    print(json.dumps({"tags": tags}), flush=True)


def publish(endpoint: str, key: str, tag: int, count: int, auth: str | None,
            role: str | None) -> None:
    cfg = make_config(listen=[], connect=[endpoint])
    if auth:
        from common.net.auth import apply_auth

        apply_auth(cfg, auth, role or "master")
    session = open_session(cfg)
    time.sleep(1.0)  # let the link come up (or be refused)
    pub = session.declare_publisher(key)
    time.sleep(0.3)
    for i in range(count):
        pub.put(encode(StateMsg(kind="m2s", seq=i, k=i, t_ns=time.time_ns(),
                                q_d=[float(tag), 0.0])))
        time.sleep(0.002)
    time.sleep(0.5)
    close_session(session, pub)
    print("done", flush=True)


if __name__ == "__main__":
    a = sys.argv[1:]
    if a[0] == "receive":
        receive(a[1], a[2], a[3], float(a[4]))
    else:
        publish(a[1], a[2], int(a[3]), int(a[4]), a[5] if len(a) > 5 else None,
                a[6] if len(a) > 6 else None)
