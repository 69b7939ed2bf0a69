"""In-memory channel of the lock-step simulation: the relay's delay models, in ticks.

Each direction applies a ``netem`` link model (the same code the real-time relay
uses) to every message: the model returns the release delays of the copies to deliver
(none if lost), which are rounded to whole ticks. ``deliver(k)`` returns the messages
released at or before tick k, in release order.
"""

from __future__ import annotations

import heapq
import itertools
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

    def send(self, k: int, msg: Any) -> None:
        self.sent += 1
        delays = self.link.decide(k * self.dt)
        if not delays:
            self.lost += 1
        for d in delays:
            release = k + int(round(d / self.dt))
            heapq.heappush(self._heap, (release, next(self._order), msg))

    def deliver(self, k: int) -> list[Any]:
        out = []
        heap = self._heap
        while heap and heap[0][0] <= k:
            out.append(heapq.heappop(heap)[2])
        self.delivered += len(out)
        return out
