"""Real-time machinery shared by the master and slave programs: the absolute-deadline
rate loop, the runner that owns the 1 kHz loop, the receive path and shutdown, and the
``teleop up`` launcher."""

import sys

#: How long [us] the master, slave and relay loops busy-wait before each deadline, after
#: a timed sleep with a 1 ns timer slack (``--spin-us``; docs/arm-performance.md, *The
#: spin*). The sleep's own overshoot under SCHED_FIFO is about 14 us at p50 and 26-40 us
#: at p99 (measured at load 16), so a longer spin only burns CPU: each 10 us of spin costs
#: each program about 10 ms of CPU per second.
DEFAULT_SPIN_US = 50.0


def write_line(text: str, end: str = "\n") -> None:
    """``text`` and ``end`` on stderr in one write. The three programs and the launcher
    share one stderr, and the launcher echoes each child's stdout from a thread of its
    own; ``print`` writes a line's text and its newline in two calls (two system calls
    where Python runs unbuffered), and another writer's line could land between them: a
    child's line before the newline of the launcher's ``relay on`` announcement, which a
    caller reading stderr then no longer finds at a line's start."""
    sys.stderr.write(text + end)
    sys.stderr.flush()


def say(role: str, text: str) -> None:
    """One line on stderr, prefixed with the role (:func:`write_line`)."""
    write_line(f"[{role}] {text}")
