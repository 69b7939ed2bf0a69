"""Passivity where the arms are: the classic schemes' energy at the torques applied.

The review recomputes each arm's applied torque (the logged ``tau_cmd`` after the
watchdog's blending, through the actuator limits) and the energy the two-port between
the arms took from them (``common.review.schemes``). Checked here: the vectorized limiter
against the ``ActuatorLimiter`` that acted; the review's figure against an independent
tick-by-tick recomputation from the logs; on paper-contact with 20 ms jitter and
reordering, the applied two-port of wave and TDPA is passive with the watchdog off (as
their theory says), the whole controller (local damping included) is passive with it
on, and the watchdog's takeovers cost at most the measured deficit the docs give; across
a relay outage (a 5 s takeover) the applied figures stay passive.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from conftest import run_lockstep_many

from common.control.limits import ActuatorLimiter, Limits
from common.review.report import review
from common.review.run_data import load_run
from common.review.schemes import applied_torque
from common.scenario import load_scenario, scheme_override

JITTER = [f"link.{d}.jitter.sigma_ms=20" for d in ("m2s", "s2m")] + \
    [f"link.{d}.in_order=false" for d in ("m2s", "s2m")]
#: the relay holds the packets sent from 5 to 5.5 s for 3 s (and, in order, every later
#: one behind them): no fresh message from 5.5 to 8 s, in contact with the wall
OUTAGE = [f'link.{d}.profile={{kind="step", times_s=[0.0, 5.0, 5.5], '
          f'delays_ms=[500.0, 3000.0, 500.0]}}' for d in ("m2s", "s2m")]
SHORT = ["duration_s=10"]
#: the deficit of the applied two-port (local damping excluded) with the watchdog's
#: takeovers under jitter and reordering, measured on 25 s runs (docs/passivity.md)
TAKEOVER_DEFICIT_J = 0.15


def test_applied_torque_is_what_the_limiter_delivered() -> None:
    rng = random.Random(3)
    limits = Limits(tau_max=(2.0, 1.0), qd_max=(0.5, 0.4))
    lim = ActuatorLimiter(limits)
    tau = [[rng.uniform(-4, 4) if rng.random() > 0.05 else float("nan"), rng.uniform(-2, 2)]
           for _ in range(2000)]
    qd = [[rng.uniform(-1, 1), rng.uniform(-0.8, 0.8)] for _ in range(2000)]
    expected = np.array([lim.apply(t, v) for t, v in zip(tau, qd, strict=True)])
    got = applied_torque(np.array(tau), np.array(qd), np.array(limits.tau_max),
                         np.array(limits.qd_max))
    assert np.array_equal(got, expected)
    assert lim.saturated_ticks > 100 and lim.speed_limited_ticks > 100  # both limits acted


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("applied")
    overrides = {"wave-jitter": ("wave", JITTER), "tdpa-jitter": ("tdpa", JITTER),
                 "tdpa-jitter-nowatchdog": ("tdpa", [*JITTER, "safety.enabled=false"]),
                 "wave-outage": ("wave", OUTAGE), "tdpa-outage": ("tdpa", OUTAGE)}
    out = {name: root / name for name in overrides}
    run_lockstep_many({name: (load_scenario("paper-contact", [*scheme_override(kind), *SHORT,
                                                              *extra]), "proposed", out[name])
                       for name, (kind, extra) in overrides.items()})
    return out


@pytest.fixture(scope="module")
def reviews(runs: dict[str, Path]) -> dict[str, dict]:
    return {name: review(path, cache=False) for name, path in runs.items()}


def _independent_two_port_min(path: Path, damping: tuple[float, ...],
                              limits: Limits) -> list[float]:
    """Per joint, min over ticks of -sum_ports (tau + B qd) (qd(k) + qd(k+1)) dt / 2, tick
    by tick with the ActuatorLimiter, both arms on the master's ticks (lock-step: the
    same k on both sides)."""
    run = load_run(path, cache=False)
    energy = [0.0, 0.0]
    lows = [0.0, 0.0]
    sides = [(ActuatorLimiter(limits), run.master.series, run.master.t),
             (ActuatorLimiter(limits), run.slave_raw.series, run.slave_raw.t)]
    n = min(len(run.master.t), len(run.slave_raw.t))
    for k in range(n - 1):
        for lim, s, t in sides:
            tau = lim.apply([float(x) for x in s["tau_cmd"][k]], [float(x) for x in s["qd"][k]])
            for j in range(2):
                flow = 0.5 * (s["qd"][k][j] + s["qd"][k + 1][j]) * (t[k + 1] - t[k])
                energy[j] -= (tau[j] + damping[j] * s["qd"][k][j]) * flow
        lows = [min(a, b) for a, b in zip(lows, energy, strict=True)]
    return lows


def test_review_figure_matches_an_independent_recomputation(runs: dict[str, Path],
                                                           reviews: dict[str, dict]) -> None:
    m = reviews["tdpa-jitter"]
    lows = _independent_two_port_min(runs["tdpa-jitter"], (4.0, 2.25), Limits())
    assert m["tdpa_applied_energy_min"] == pytest.approx(min(lows), rel=1e-6, abs=1e-9)


def test_jitter_with_reordering(reviews: dict[str, dict]) -> None:
    for kind in ("wave", "tdpa"):
        m = reviews[f"{kind}-jitter"]
        internal = m["wave_channel_energy_min" if kind == "wave" else
                     "tdpa_observer_energy_min"]
        assert internal >= -1e-9  # the scheme's own account: passive by construction
        # the watchdog took over on short gaps of the reordered stream ...
        assert m["safe_mode"]["master"]["intervals"] or m["safe_mode"]["slave"]["intervals"]
        # ... the whole controller (local damping included) stayed passive at the arms,
        assert m[f"{kind}_applied_total_energy_min"] >= -1e-9
        # ... and the two-port alone lost at most the measured takeover cost
        assert m[f"{kind}_applied_energy_min"] > -TAKEOVER_DEFICIT_J
    free = reviews["tdpa-jitter-nowatchdog"]
    assert not free["safe_mode"]["master"]["intervals"]
    assert free["tdpa_applied_energy_min"] >= -1e-6  # no takeover: passive at the arms too


def test_relay_outage(reviews: dict[str, dict]) -> None:
    for kind in ("wave", "tdpa"):
        m = reviews[f"{kind}-outage"]
        held = [b - a for a, b in m["safe_mode"]["slave"]["intervals"]]
        assert held and max(held) > 2.0  # one long takeover while the relay held the packets
        assert m[f"{kind}_applied_total_energy_min"] >= -1e-9
        assert m[f"{kind}_applied_energy_min"] > -TAKEOVER_DEFICIT_J
