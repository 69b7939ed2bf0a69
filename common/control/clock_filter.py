"""Continuous clock synchronization: offset *and* rate of a peer's clock, with outlier
rejection and a reset on a jump. Pure (no clock is read here).

One NTP four-timestamp exchange (t1 client send, t2 server receive, t3 server send, t4
client receive; t1, t4 on the client's clock, t2, t3 on the server's) gives

    theta = ((t2 - t1) + (t3 - t4)) / 2      server minus client, at client time (t1 + t4) / 2
    delta = (t4 - t1) - (t3 - t2)            the round trip on the wire

(RFC 5905, section 8). Whatever the two directions' delays d_f and d_b, the true offset
lies in ``theta +- delta / 2``, and theta is off by exactly ``(d_f - d_b) / 2``: half the
path's asymmetry, which no exchange over that path can see. Repeated every
``interval``, the offsets of a drifting pair lie on a line, ``theta(t) = a + b (t - t_ref)``
with ``b`` the rate difference (skew; 1e-6 is 1 ppm). :class:`SkewFilter` fits that line
by least squares over the last ``window`` accepted exchanges, as PX4's ``Timesync`` and
chrony do in their ways, and rejects

* ``inconsistent``: t4 < t1, t3 < t2, a negative round trip or one beyond ``max_rtt_ns``;
* ``rtt``: a round trip longer than ``min_rtt + max(min_rtt, rtt_margin_ns)`` (the
  smallest in the window): queueing on the path, whose asymmetry is unknown (after
  ``rtt_streak_limit`` in a row, the path's new normal: accepted, at a low weight);
* ``deviation``: an offset farther from the line than ``max(deviation_ns, 6 sigma)``
  (sigma: the window's robust spread). If it is farther than ``hold_ns`` (a tick), the
  estimate is not trusted from then on (:attr:`trusted` False) until the next exchange
  agrees with the line again, or ``jump_confirm`` exchanges in a row agree with *each
  other* away from it: a clock jump of more than ``small_jump_ns`` (5 ms), and the filter
  resets to them (``reset``; :attr:`resets` counts them); a smaller confirmed one joins
  the window at its weights. A deviation under ``hold_ns`` is settled the same way while
  the line stays in use (a jump that small moves a measured delay by less than a tick).

:meth:`reset` also serves a side that saw its own clock step (:class:`StepWatch`).
:class:`SyncSchedule` says when the next exchange is due and how many probes it takes
(both engines: :mod:`common.world.lockstep_clock`, :mod:`common.realtime.clock_service`).
"""

from __future__ import annotations

import math
from collections import deque

VERDICTS = ("ok", "inconsistent", "rtt", "deviation", "reset")
#: The largest rate difference of two clocks (two emulated clocks at +-1000 ppm).
MAX_RATE = 2e-3
#: How far a fitted rate may be off when judging the next exchange's deviation.
RATE_SLACK = 20e-6
#: A fitted rate is used once its standard error is below this (50 ppm: a horizon right
#: to a tick for 20 s of extrapolation), else the last one is kept.
MAX_RATE_UNCERTAINTY = 50e-6
#: The round-trip excess at which an exchange's weight in the fit halves (about).
ROUND_TRIP_WEIGHT_NS = 20_000


def exchange_terms(t1: int, t2: int, t3: int, t4: int) -> tuple[int, float, int]:
    """One exchange's round trip delta [ns], offset theta [ns] and the client's midpoint
    ``t1 + (t4 - t1) / 2`` at which theta holds (the module doc's formulas)."""
    return (t4 - t1) - (t3 - t2), ((t2 - t1) + (t3 - t4)) / 2.0, t1 + (t4 - t1) // 2


class SkewFilter:
    """Offset and rate of the server's clock against the client's (module doc)."""

    def __init__(self, window: int = 16, rtt_margin_ns: int = 200_000,
                 deviation_ns: int = 500_000, jump_confirm: int = 3,
                 max_rtt_ns: int = 1_000_000_000, fit_rate: bool = True,
                 min_span_ns: int = 1_000_000_000, min_trusted: int = 3,
                 hold_ns: int = 1_000_000, rtt_streak_limit: int = 4,
                 small_jump_ns: int = 5_000_000) -> None:
        #: a pending deviation (an exchange off the line, to be confirmed as a jump or
        #: not) larger than this makes the estimate untrusted until it is settled; a
        #: smaller one leaves it in use (a jump that small moves a measured delay by
        #: less than a tick, for the few exchanges that settle it)
        self.hold_ns = int(hold_ns)
        #: confirmed deviations up to this far off the line join the window instead of
        #: resetting it (a jump needs more: a loaded host biased three exchanges in a row
        #: by 1-2 ms, and a reset to them put the estimate off for seconds)
        self.small_jump_ns = int(small_jump_ns)
        #: consecutive exchanges refused for their round trip after which the high
        #: round trip is taken as the path's new normal (module doc)
        self.rtt_streak_limit = max(1, int(rtt_streak_limit))
        #: exchanges needed (from the start or a reset) before the estimate is trusted: one
        #: exchange delayed by a loaded machine would otherwise be the whole estimate
        self.min_trusted = max(1, int(min_trusted))
        self.min_span_ns = int(min_span_ns)  # the shortest window the rate is fitted over
        self.fit_rate = fit_rate  # False: an offset only (the rate taken as zero)
        self.window = max(2, int(window))
        self.rtt_margin_ns = int(rtt_margin_ns)
        self.deviation_ns = int(deviation_ns)
        self.jump_confirm = max(1, int(jump_confirm))
        self.max_rtt_ns = int(max_rtt_ns)
        self.counts: dict[str, int] = dict.fromkeys(VERDICTS, 0)
        self.resets = 0
        self._samples: deque[tuple[int, float, int]] = deque(maxlen=self.window)
        self._pending: list[tuple[int, float, int]] = []
        self._rtt_streak = 0  # consecutive exchanges refused for their round trip
        self._pending_dev = 0.0  # the largest deviation among the pending exchanges (ns)
        self.a = 0.0  # the line's offset at t_ref (ns)
        self.b = 0.0  # its slope: the rate of the server's clock against ours (1e-6 = 1 ppm)
        self.t_ref = 0
        self.sigma = 0.0
        self.last_theta = 0.0
        self.last_rtt = 0
        self._rate_fitted = False

    # -- the estimate ----------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Accepted exchanges in the window."""
        return len(self._samples)

    @property
    def trusted(self) -> bool:
        """Whether the estimate may convert time stamps: ``min_trusted`` exchanges, and no
        unexplained deviation pending."""
        if len(self._samples) < self.min_trusted:
            return False
        pend = self._pending
        return not pend or (self._pending_dev <= self.hold_ns)

    @property
    def rate_fitted(self) -> bool:
        """Whether a rate has been fitted (a window spanning ``min_span_ns``) yet."""
        return self._rate_fitted

    @property
    def rate_ppm(self) -> float:
        """The estimated rate of the server's clock minus the client's, in ppm."""
        return self.b * 1e6

    @property
    def min_rtt_ns(self) -> int:
        """The smallest round trip in the window (0 before the first exchange)."""
        return min((s[2] for s in self._samples), default=0)

    @property
    def uncertainty_ns(self) -> int:
        """Half the smallest round trip: how far path asymmetry alone can bias theta."""
        return (self.min_rtt_ns + 1) // 2

    def offset_at(self, t_client_ns: int) -> float:
        """Server minus client clock (ns) at client time ``t_client_ns``, from the line."""
        return self.a + self.b * (t_client_ns - self.t_ref)

    def delay_ns(self, t_recv_ns: int, t_send_ns: int) -> float:
        """The one-way delay of a message the server's host stamped ``t_send_ns`` and we
        received at ``t_recv_ns`` (our clock): ``t_recv - (t_send - offset(t_send))``,
        the offset taken at the send time (the line's value at receive time, less the
        rate times the delay: 60 us for 0.5 s at 120 ppm)."""
        d0 = t_recv_ns - t_send_ns + self.offset_at(t_recv_ns)
        return d0 - self.b * d0

    # -- feeding it ------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget every exchange (not the counters, not the rate: a step leaves the
        oscillators alone): untrusted until the next one."""
        self._samples.clear()
        self._pending.clear()
        self._pending_dev = 0.0
        self._rtt_streak = 0
        self.a = self.sigma = 0.0

    def add(self, t1: int, t2: int, t3: int, t4: int) -> str:
        """One exchange; returns its verdict (one of :data:`VERDICTS`, counted)."""
        rtt, theta, tm = exchange_terms(t1, t2, t3, t4)
        if t4 < t1 or t3 < t2 or rtt < 0 or rtt > self.max_rtt_ns:
            return self._count("inconsistent")
        self.last_theta, self.last_rtt = theta, rtt
        sample = (tm, theta, rtt)
        samples = self._samples
        if samples:
            lo = self.min_rtt_ns
            if len(samples) >= 3 and rtt > lo + max(lo, self.rtt_margin_ns):
                # a round trip that stays high for rtt_streak_limit exchanges in a row is
                # the path's new normal (a loaded host, another route): accepted from then
                # on (at a low weight), so the old minimum ages out of the window instead
                # of freezing the estimate while the clocks drift apart
                self._rtt_streak += 1
                if self._rtt_streak < self.rtt_streak_limit:
                    return self._count("rtt")
            else:
                self._rtt_streak = 0
            # plus what the rate's uncertainty allows since the last exchange: any rate
            # (up to MAX_RATE) until one is fitted, RATE_SLACK after
            slack = RATE_SLACK if self._rate_fitted else MAX_RATE
            tol = max(float(self.deviation_ns), 6.0 * self.sigma) + slack * abs(tm - self.t_ref)
            dev = abs(theta - self.offset_at(tm))
            if dev > tol:
                pend = self._pending
                if pend and abs(theta - pend[0][1]) > tol + abs(self.b) * (tm - pend[0][0]):
                    pend.clear()  # not the same jump as the pending ones: start again
                    self._pending_dev = 0.0
                pend.append(sample)
                self._pending_dev = max(self._pending_dev, dev)
                if len(pend) < self.jump_confirm:
                    return self._count("deviation")
                if self._pending_dev <= self.small_jump_ns:
                    # a few ms that several exchanges in a row share is what a loaded
                    # host's waits on one side look like far more often than a clock
                    # jump: the exchanges join the window at their weights (the line
                    # follows if the offset really moved) instead of replacing it
                    samples.extend(pend)
                    pend.clear()
                    self._pending_dev = 0.0
                    self._fit()
                    return self._count("ok")
                samples.clear()
                samples.extend(pend)
                pend.clear()
                self._pending_dev = 0.0
                self.resets += 1
                self._fit()
                return self._count("reset")
        self._pending.clear()
        self._pending_dev = 0.0
        samples.append(sample)
        self._fit()
        return self._count("ok")

    def _count(self, verdict: str) -> str:
        self.counts[verdict] += 1
        return verdict

    def _fit(self) -> None:
        """Weighted least-squares line through the window; over a window shorter than
        ``min_span_ns`` the rate stays what it was (0 at first) and only the offset is
        fitted (exchanges 10 ms apart with 20 us of jitter give a rate wrong by ~1000
        ppm; over 1 s by ~20 ppm, which the next exchanges refine)."""
        s = self._samples
        t_ref = s[-1][0]
        n = len(s)
        if not self.fit_rate:  # an offset only: the newest minimum-round-trip exchange's
            self.t_ref, self.a, self.b = t_ref, min(s, key=lambda e: (e[2], -e[0]))[1], 0.0
            self.sigma = 0.0
            return
        # weights: an exchange whose round trip exceeds the window's smallest by q may be
        # off by up to q / 2 (queueing on one side), so it counts 1 / (q + w0)^2
        lo = min(e[2] for e in s)
        w0 = float(ROUND_TRIP_WEIGHT_NS)
        ws = [1.0 / ((e[2] - lo + w0) ** 2) for e in s]
        sw = sum(ws)
        xs = [float(t - t_ref) for t, _, _ in s]
        ys = [y for _, y, _ in s]
        mx = sum(w * x for w, x in zip(ws, xs, strict=True)) / sw
        if n == 1 or t_ref - s[0][0] < self.min_span_ns:
            b = self.b  # the last fitted rate (0 before the first)
        else:
            my = sum(w * y for w, y in zip(ws, ys, strict=True)) / sw
            sxx = sum(w * (x - mx) ** 2 for w, x in zip(ws, xs, strict=True))
            b = sum(w * (x - mx) * (y - my) for w, x, y in zip(ws, xs, ys, strict=True)) / sxx \
                if sxx else 0.0
            if self._rate_uncertainty(ws, xs, ys, b, mx, my) <= MAX_RATE_UNCERTAINTY:
                self._rate_fitted = True
                b = max(-MAX_RATE, min(MAX_RATE, b))  # no two clocks in range differ more
            else:
                b = self.b  # too few, too close or too scattered: keep the last rate
        self.t_ref, self.b = t_ref, b
        self.a = sum(w * (y - b * x) for w, x, y in zip(ws, xs, ys, strict=True)) / sw
        res = sorted(abs(y - (self.a + b * x)) for x, y in zip(xs, ys, strict=True))
        self.sigma = 1.4826 * res[n // 2] if n > 2 else 0.0  # the median residual

    @staticmethod
    def _rate_uncertainty(ws: list[float], xs: list[float], ys: list[float], b: float,
                          mx: float, my: float) -> float:
        """The standard error of the weighted fit's slope ``b``: each exchange's offset
        taken as uncertain by its weight's scale (``q + 20 us``, q its round trip above
        the window's smallest), scaled up by the residuals when they scatter more than
        that (reduced chi-square). On a loaded machine the quick exchanges are few and
        close together and the others scatter by milliseconds: a slope through them was
        thousands of ppm off, and is kept out until the window is long and clean enough."""
        n = len(xs)
        sxx = sum(w * (x - mx) ** 2 for w, x in zip(ws, xs, strict=True))
        if n < 3 or sxx <= 0.0:
            return math.inf
        chi2 = sum(w * (y - my - b * (x - mx)) ** 2
                   for w, x, y in zip(ws, xs, ys, strict=True)) / (n - 2)
        return math.sqrt(max(1.0, chi2) / sxx)

    def summary(self) -> dict[str, float | int]:
        """The estimate and the counters, for logs."""
        return {"n": self.n, "trusted": int(self.trusted), "rate_ppm": self.rate_ppm,
                "uncertainty_ns": self.uncertainty_ns, "resets": self.resets,
                **{f"n_{v}": c for v, c in self.counts.items()}}


class StepWatch:
    """Detects a step of this host's own wall clock: ``wall - mono`` moves by more than
    ``threshold_ns`` between two looks (a rate error moves it by rate x interval: 1 us
    per ms at 1000 ppm). :meth:`look` returns the step in ns (0: none)."""

    def __init__(self, threshold_ns: int = 1_000_000) -> None:
        self.threshold_ns = int(threshold_ns)
        self._last: int | None = None
        self.steps = 0

    def look(self, wall_ns: int, mono_ns: int) -> int:
        d = wall_ns - mono_ns
        last, self._last = self._last, d
        if last is None or abs(d - last) <= self.threshold_ns:
            return 0
        self.steps += 1
        return d - last


class SyncSchedule:
    """When a client's next exchange is due, in both engines (one policy).

    * start-up: ``startup`` accepted exchanges ``burst_ns`` apart (the programs wait for
      a trusted estimate before their handshake);
    * while the estimate is untrusted (after a reset, or a deviation to confirm):
      ``burst_ns``;
    * with the synchronization off (``sync_on`` False): none after the start-up
      (None: only a step wakes the client);
    * until a rate is fitted: at most ``unfitted_ns`` apart (the window must span
      :attr:`SkewFilter.min_span_ns` before it has a rate);
    * then every ``interval_ns``; an exchange the filter refused is retried after
      ``burst_ns`` (the next one decides whether it was an outlier or a jump).

    ``probes``: how many requests one regular exchange sends, ``probe_gap_ns`` apart,
    of which only the one with the smallest round trip reaches the filter (NTP's clock
    filter, RFC 5905 section 10): a request or reply that waited for a CPU or a busy
    interpreter on either host has a longer round trip *and* an offset off by up to half
    the wait, so the quickest of a few is the cleanest. The lock-step engine's modelled
    path has no such waits and uses one probe.
    """

    def __init__(self, interval_ns: int, sync_on: bool = True, startup: int = 4,
                 burst_ns: int = 10_000_000, unfitted_ns: int = 200_000_000,
                 probes: int = 1, probe_gap_ns: int = 3_300_000) -> None:
        self.interval_ns = int(interval_ns)
        self.sync_on = sync_on
        self.startup = int(startup)
        self.burst_ns = int(burst_ns)
        self.unfitted_ns = int(unfitted_ns)
        self.probes = max(1, int(probes))
        self.probe_gap_ns = int(probe_gap_ns)

    def due_in_ns(self, filt: SkewFilter, done: int, verdict: str | None = "ok") -> int | None:
        """The wait (ns) before the next exchange, after ``done`` exchanges (start-up
        ones counted) the last of which got ``verdict`` (None: no reply); None: no
        further exchange unless a clock step asks for one."""
        if verdict is None or done < self.startup or not filt.trusted:
            return self.burst_ns
        if not self.sync_on:
            return None  # the start-up estimate only
        if verdict not in ("ok", "reset"):
            return self.burst_ns
        if not filt.rate_fitted:
            return min(self.interval_ns, self.unfitted_ns)
        return self.interval_ns

    def probes_for(self, filt: SkewFilter, done: int) -> int:
        """How many probes the next exchange sends: one while starting up or untrusted
        (each one counts), :attr:`probes` otherwise."""
        return self.probes if done >= self.startup and filt.trusted else 1
