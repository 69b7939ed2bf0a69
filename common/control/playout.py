"""Playout (de-jitter) buffer: a received sample is used when its age reaches T_v.

The proposed predictor's replicas (DESIGN.md section 4) are exact only when each side
knows the delay N the other side will use. Under jitter N changes every tick and the
other side learns it one delay too late. A playout buffer at the receiver fixes N: the
sample of tick ``k - T_v`` is used at tick k, so the predictor always sees N = T_v (the
"time-stamped buffering" of the Smith-predictor literature). The price is a larger
delay, the gain exact predictions again. Modes (``[playout] mode``):

* ``off`` (default): the newest sample, as the paper does;
* ``fixed``: T_v = ``delay_ms``;
* ``adaptive``: T_v follows the ``percentile`` (99.9) of the ages of the arrivals of the
  last ``window_s`` (2) seconds plus ``margin_ms`` (20), capped at ``max_ms`` (1000); it
  starts at ``initial_ms`` (default: the nominal delay + 5 margins, so it starts from
  above and rarely has late samples), is re-decided every ``window_s / 4``, changes by
  at most ``step_ms`` (50) at a time and only when it moved by more than half a margin.
  A change is decided ``lead_ms`` ahead of the tick it takes effect (default
  ``max_ms``: longer than the reverse link's delay) and announced in every message as
  ``(T_v before, T_v after, switch tick)``, so the peer's replica switches at the same tick.

A sample that has not arrived when its turn comes (later than T_v) is replaced by the
newest earlier one, used as it is (its age > T_v); arrivals older than T_v are counted
as ``late_for_playout``. Pure: tick indices and samples in, the chosen sample out.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from mypy_extensions import mypyc_attr

PLAYOUT_KEYS = {"mode", "delay_ms", "percentile", "window_s", "max_ms", "margin_ms",
                "step_ms", "lead_ms", "initial_ms"}
PLAYOUT_MODES = ("off", "fixed", "adaptive")


@mypyc_attr(native_class=False)  # a plain dataclass: its checks name the key
@dataclass(frozen=True)
class PlayoutConfig:
    """``[playout]``: off by default (the paper's scenarios are unchanged)."""

    mode: str = "off"  # off, fixed (delay_ms) or adaptive (percentile of recent ages)
    delay_ms: float = 0.0  # fixed: T_v
    percentile: float = 99.9  # adaptive: of the ages of recent arrivals
    window_s: float = 2.0  # adaptive: arrivals of the last window_s count
    max_ms: float = 1000.0  # adaptive: T_v never above this
    margin_ms: float = 20.0  # adaptive: added to the percentile
    step_ms: float = 50.0  # adaptive: largest change of T_v per decision
    lead_ms: float | None = None  # None: max_ms
    initial_ms: float | None = None  # adaptive start (None: nominal delay + 5 x margin)

    def __post_init__(self) -> None:
        mode = vars(self)["mode"]  # as given, read untyped (see common.control.guard)
        if mode not in PLAYOUT_MODES:
            raise ValueError(f"mode must be one of {', '.join(PLAYOUT_MODES)}, got {mode!r}")
        checks = {"delay_ms": (0, 600_000), "percentile": (0, 100), "window_s": (1e-3, 3600),
                  "max_ms": (0, 600_000), "margin_ms": (0, 60_000), "step_ms": (1e-3, 600_000)}
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        for name in ("lead_ms", "initial_ms"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int | float) or isinstance(v, bool)
                                  or not 0 <= v <= 600_000):
                raise ValueError(f"{name} must be a number in [0, 600000] ms, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict | None) -> PlayoutConfig:
        d = dict(d or {})
        unknown = set(d) - PLAYOUT_KEYS
        if unknown:
            raise ValueError(f"unknown key(s) {sorted(unknown)}; allowed {sorted(PLAYOUT_KEYS)}")
        return cls(**d)

    def initial_tv_ms(self, nominal_delay_s: float) -> float:
        if self.mode == "fixed":
            return float(self.delay_ms)
        if self.mode == "adaptive":
            v = (self.initial_ms if self.initial_ms is not None
                 else nominal_delay_s * 1e3 + 5.0 * self.margin_ms)
            return min(v, self.max_ms)
        return 0.0


class PlayoutBuffer:
    """One receiver's playout buffer (see the module doc). ``mode == "off"``: newest wins."""

    def __init__(self, cfg: PlayoutConfig, dt: float, history: int,
                 nominal_delay_s: float = 0.0) -> None:
        self.mode = cfg.mode
        self.cfg = cfg
        self.size = history + 1
        self._slots: list[Any] = [None] * self.size
        self._slot_k = [-1] * self.size
        self.newest: Any = None
        self.newest_k = -1
        self.used_k = -1
        self._last_target = -1
        self._late_best = -1
        self.late_for_playout = 0
        tv = int(round(cfg.initial_tv_ms(nominal_delay_s) * 1e-3 / dt))
        self.tv_before = self.tv_after = min(tv, history)
        self.switch_k = 0
        self.changes = 0
        if cfg.mode == "adaptive":
            self._max = min(history, int(round(cfg.max_ms * 1e-3 / dt)))
            self._step = max(1, int(round(cfg.step_ms * 1e-3 / dt)))
            self._margin = int(round(cfg.margin_ms * 1e-3 / dt))
            lead = cfg.lead_ms if cfg.lead_ms is not None else cfg.max_ms
            self._lead = int(round(lead * 1e-3 / dt)) + 1
            self._window = max(1, int(round(cfg.window_s / dt)))
            self._decide_every = max(1, self._window // 4)
            self._ages: deque[tuple[int, int]] = deque()
            self._hist = [0] * (self.size + 1)

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def tv(self, k: int) -> int:
        """T_v in ticks at tick k (the announced schedule)."""
        return self.tv_after if k >= self.switch_k else self.tv_before

    def announcement(self) -> list[int]:
        """What the messages carry: [T_v before, T_v after, switch tick]."""
        return [self.tv_before, self.tv_after, self.switch_k]

    def offer(self, k: int, sample_k: int, sample: Any) -> None:
        """An accepted sample of the peer's tick ``sample_k`` arrived at tick k."""
        if sample_k > self.newest_k:
            self.newest, self.newest_k = sample, sample_k
        if self.mode == "off":
            return
        slot = sample_k % self.size
        self._slots[slot] = sample
        self._slot_k[slot] = sample_k
        if self.used_k < sample_k <= self._last_target and sample_k > self._late_best:
            self._late_best = sample_k  # its turn has passed: a candidate for a gap
        age = k - sample_k
        if age > self.tv(k):
            self.late_for_playout += 1
        if self.mode == "adaptive":
            a = min(max(age, 0), self.size)
            self._ages.append((k, a))
            self._hist[a] += 1

    def release(self, k: int) -> Any:
        """The sample to use at tick k (None before the first one is due)."""
        if self.mode == "off":
            return self.newest
        if self.mode == "adaptive":
            self._adapt(k)
        target = k - self.tv(k)
        if target < 0:
            return None
        slots, slot_k, size = self._slots, self._slot_k, self.size
        last = self._last_target
        self._last_target = target
        slot = target % size
        if slot_k[slot] == target:
            self.used_k = target
            return slots[slot]
        # not here (late or lost): the newest earlier sample that did arrive
        late = self._late_best
        if target - last > 1:  # T_v fell: the ticks skipped over were never a target
            for t in range(target - 1, max(last, self.used_k, late, target - size), -1):
                if slot_k[t % size] == t:
                    late = self._late_best = t
                    break
        if self.used_k < late <= target:
            self.used_k = late
        used = self.used_k
        if used < 0 or slot_k[used % size] != used:
            return None
        return slots[used % size]

    def _adapt(self, k: int) -> None:
        ages, hist = self._ages, self._hist
        horizon = k - self._window
        while ages and ages[0][0] <= horizon:
            hist[ages.popleft()[1]] -= 1
        if k % self._decide_every or k < self.switch_k or not ages:
            return
        # the 0-based rank of the percentile among the recent ages (100: the oldest one)
        want = min(int(len(ages) * self.cfg.percentile / 100.0), len(ages) - 1)
        acc, pct = 0, 0
        for a, c in enumerate(hist):
            acc += c
            if acc > want:
                pct = a
                break
        target = min(pct + self._margin, self._max)
        cur = self.tv_after
        if abs(target - cur) <= self._margin // 2:
            return
        nxt = cur + max(-self._step, min(self._step, target - cur))
        self.tv_before, self.tv_after, self.switch_k = cur, nxt, k + self._lead
        self.changes += 1


def replica_delay(announcement: list[int] | None, k: int, reported: int) -> int:
    """The delay the peer uses at tick k for our samples: from its playout announcement
    ``[before, after, switch tick]`` if it sent one, else the delay it reported."""
    if announcement is None:
        return reported
    before, after, switch_k = announcement
    return after if k >= switch_k else before
