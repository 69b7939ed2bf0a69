"""The relay's scheduler is woken by a packet's callback only when the packet's copy is
due before the scheduler's own timed wait ends (netem.relay.Relay._on_packet): pure
unit checks on a relay that is never opened (no Zenoh session)."""

from __future__ import annotations

import time

from netem.models import LinkConfig
from netem.relay import Relay, RelayOptions

SPIN_NS = 50_000


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.sent.append(payload)


def _relay(delay_ms: float) -> Relay:
    link = LinkConfig.from_dict({"delay_ms": delay_ms})
    relay = Relay(RelayOptions(links={"m2s": link, "s2m": link}, listen=None),
                  out=lambda _s: None)
    relay._spin_ns = SPIN_NS
    for d in relay.dirs.values():
        d.publisher = _Publisher()
    return relay


def _arrive(relay: Relay, wake_in_ns: int | None) -> tuple[bool, int]:
    """One packet arrives now while the scheduler waits ``wake_in_ns`` more (None: it is
    not waiting); whether the callback woke it, and the copy's release time."""
    now = time.time_ns()
    relay._wake_at_ns = 0 if wake_in_ns is None else now + wake_in_ns
    relay._wake.clear()
    relay._on_packet(relay.dirs["m2s"], b"payload", now)
    return relay._wake.is_set(), relay._heap[-1][0] - now if relay._heap else -1


def test_a_copy_due_after_the_wait_does_not_wake_the_scheduler() -> None:
    relay = _relay(500.0)
    woke, due_in = _arrive(relay, 10_000_000)  # waits 10 ms; the copy is due in 500 ms
    assert due_in == 500_000_000 and not woke
    assert len(relay._heap) == 1 and relay.dirs["m2s"].publisher.sent == []


def test_a_copy_due_before_the_wait_ends_wakes_it() -> None:
    relay = _relay(500.0)
    woke, _ = _arrive(relay, 2_000_000_000)  # waits 2 s (e.g. an empty heap's timeout)
    assert woke


def test_a_copy_due_within_the_spin_of_the_wake_up_wakes_it() -> None:
    # the scheduler wakes spin_ns before a release to spin to it: a copy due less than
    # that after the wake-up would be late without the event
    relay = _relay(500.0)
    woke, _ = _arrive(relay, 500_000_000 - SPIN_NS + 1_000_000)
    assert woke
    relay = _relay(500.0)
    woke, _ = _arrive(relay, 500_000_000 - SPIN_NS - 1_000_000)
    assert not woke


def test_no_event_while_the_scheduler_is_not_waiting() -> None:
    # wake_at 0: it is spinning or about to read the heap again
    relay = _relay(500.0)
    woke, _ = _arrive(relay, None)
    assert not woke and len(relay._heap) == 1


def test_a_copy_due_now_is_published_by_the_callback_without_an_event() -> None:
    relay = _relay(0.0)
    woke, _ = _arrive(relay, 10_000_000)
    assert relay.dirs["m2s"].publisher.sent == [b"payload"] and not relay._heap and not woke


def test_a_stop_signal_inside_the_schedulers_wait_does_not_deadlock() -> None:
    """SIGINT handled while the main thread is inside the wake-up event's wait (holding that
    event's lock, as ``Event.wait`` does): the handler, ``Relay.stop``, returns at once and
    the relay is stopping. (Setting the event there waited for its lock for ever: CI caught
    a relay so, and the launcher had to kill it.) Run in a child process, so the old
    behaviour fails by a timeout instead of hanging the suite."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "from netem.models import LinkConfig\n"
        "from netem.relay import Relay, RelayOptions\n"
        "link = LinkConfig.from_dict({'delay_ms': 10.0})\n"
        "relay = Relay(RelayOptions(links={'m2s': link, 's2m': link}, listen=None),"
        " out=lambda _s: None)\n"
        "with relay._wake._cond:  # inside Event.wait, as the signal finds the scheduler\n"
        "    relay.stop()  # the handler\n"
        "print('stopping' if relay._stop else 'not stopping')\n")
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=30, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "stopping"
