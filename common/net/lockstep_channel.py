"""In-memory channels of the lock-step simulation: the relay's delay models.

Each direction applies a ``netem`` link model (the same code the real-time relay
uses) to every message: the model returns the release delays of the copies to deliver
(none if lost).

* :class:`LockstepChannel` (shared clocks: both sides tick on one grid): the delays are
  rounded to whole ticks, ``deliver(k)`` returns the messages released at or before tick
  k, in release order;
* :class:`TrueTimeChannel` (emulated clocks, ``[clock]``: each side ticks by its own
  clock, so the two sides' ticks fall at different true instants): times are true ns,
  releases are not rounded, and ``deliver(t_ns)`` returns what is released by ``t_ns``,
  so the receiver takes a message at its first tick at or after the release.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from typing import Any

from netem import LinkModel


class LockstepChannel:
    def __init__(self, link: LinkModel, dt: float) -> None:
        self.link = link
        self.dt = dt
        self._heap: list[tuple[int, int, Any]] = []
        self._order = itertools.count()
        self.sent = 0
        self.delivered = 0
        self.lost = 0
        fixed = link.fixed_delay_s
        # a constant delay keeps send order: a FIFO of (release, msg) replaces the heap
        self._fixed_ticks = int(round(fixed / dt)) if fixed is not None else None
        self._fifo: deque[tuple[int, Any]] = deque()
        self.delays_ticks: list[int] = []  # the first copy's delay by send tick (-1: lost)

    def send(self, k: int, msg: Any) -> None:
        self.sent += 1
        if self._fixed_ticks is not None:
            self._fifo.append((k + self._fixed_ticks, msg))
            self.delays_ticks.append(self._fixed_ticks)
            return
        delays = self.link.decide(k * self.dt)
        if not delays:
            self.lost += 1
            self.delays_ticks.append(-1)
        else:
            self.delays_ticks.append(int(round(delays[0] / self.dt)))
        for d in delays:
            release = k + int(round(d / self.dt))
            heapq.heappush(self._heap, (release, next(self._order), msg))

    def deliver(self, k: int) -> list[Any]:
        out = []
        fifo = self._fifo
        while fifo and fifo[0][0] <= k:
            out.append(fifo.popleft()[1])
        heap = self._heap
        while heap and heap[0][0] <= k:
            out.append(heapq.heappop(heap)[2])
        self.delivered += len(out)
        return out


class TrueTimeChannel(LockstepChannel):
    """A direction of the lock-step link on true time in integer ns (module doc): the
    relay's view, which keeps the true time whatever the hosts' clocks read. It is a
    :class:`LockstepChannel` whose times are ns instead of ticks: the same queues and
    :meth:`deliver`, its own :meth:`send`."""

    def __init__(self, link: LinkModel, dt: float) -> None:
        super().__init__(link, dt)
        fixed = link.fixed_delay_s
        self._fixed_ns = int(round(fixed * 1e9)) if fixed is not None else None
        self._fixed_delay_ticks = self._fixed_ticks if self._fixed_ticks is not None else -1

    def send(self, t_ns: int, msg: Any) -> None:
        """Hand ``msg`` to the link at true time ``t_ns``."""
        self.sent += 1
        fixed_ns = self._fixed_ns
        if fixed_ns is not None:
            self._fifo.append((t_ns + fixed_ns, msg))
            self.delays_ticks.append(self._fixed_delay_ticks)
            return
        delays = self.link.decide(t_ns * 1e-9)
        if not delays:
            self.lost += 1
            self.delays_ticks.append(-1)
        else:
            self.delays_ticks.append(int(round(delays[0] / self.dt)))
        for d in delays:
            heapq.heappush(self._heap, (t_ns + int(round(d * 1e9)), next(self._order), msg))
