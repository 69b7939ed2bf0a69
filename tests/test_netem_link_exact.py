"""One link direction (``netem/models.py``) against its pipeline written out in the test.

The module docstring states the per-packet pipeline: the jitter advances for every sent
packet; loss first (a lost packet is neither duplicated nor uses the link); then the
duplicate; serialisation behind the previous copy at ``8 * size / rate``; propagation
(profile at the departure time plus jitter, clamped at 0); ``in_order`` holds a copy
until every earlier one is released. The model's random parts are replaced by scripted
draws and its delays compared, packet by packet, with a reference implementation of
that text; then the fast path of a plain constant delay, the config table and
``delay_upper_bound``'s nearest-rank percentile.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from netem import ConfigError, LinkConfig, build_link
from netem.jitter import JitterConfig
from netem.loss import GilbertElliottConfig, NoLossConfig, RandomLossConfig
from netem.models import LinkModel, delay_upper_bound, link_seeds
from netem.profiles import ConstantConfig, SinusoidConfig, StepConfig


class Scripted:
    def __init__(self, values) -> None:
        self.values = list(values)

    def next(self):
        return self.values.pop(0)


class FakeJitter:
    enabled = True

    def __init__(self, values: list[float], siblings: list[float]) -> None:
        self.values, self.siblings = list(values), list(siblings)

    def next(self) -> float:
        return self.values.pop(0)

    def sibling(self) -> float:
        return self.siblings.pop(0)


class FakeLoss:
    def __init__(self, flags: list[bool]) -> None:
        self.flags = list(flags)

    def lost(self) -> bool:
        return self.flags.pop(0)


def reference(packets, profile, jitter, siblings, dup_u, lost, p_dup, in_order, rate_kbps):
    """The pipeline of the module docstring; returns the delays and the counters."""
    bytes_per_s = rate_kbps * 1000 / 8
    free_at, last = -math.inf, -math.inf
    stats = dict.fromkeys(("sent", "dropped", "delivered", "duplicated", "reordered",
                           "held"), 0)
    jitter, siblings, dup_u, lost = list(jitter), list(siblings), list(dup_u), list(lost)
    out = []
    for t, size in packets:
        stats["sent"] += 1
        j = jitter.pop(0)
        dup = dup_u.pop(0) < p_dup
        if lost.pop(0):
            stats["dropped"] += 1
            out.append(())
            continue
        copies = [j] + ([siblings.pop(0)] if dup else [])
        stats["duplicated"] += dup
        delays = []
        for jit in copies:
            dep = t
            if bytes_per_s > 0:
                dep = max(t, free_at) + size / bytes_per_s
                free_at = dep
            release = dep + max(0.0, profile(dep) + jit)
            if release < last:
                if in_order:
                    stats["held"] += 1
                    release = last
                else:
                    stats["reordered"] += 1
            last = max(last, release)
            delays.append(release - t)
        stats["delivered"] += len(delays)
        out.append(tuple(delays))
    return out, stats


def scripted_model(cfg: LinkConfig, jitter, siblings, dup_u, lost) -> LinkModel:
    model = LinkModel(cfg, seed=0)
    model.jitter = FakeJitter(jitter, siblings)  # type: ignore[assignment]
    model.loss = FakeLoss(lost)  # type: ignore[assignment]
    model._dup = Scripted(dup_u)  # type: ignore[assignment]
    return model


@pytest.mark.parametrize("in_order", [True, False])
@pytest.mark.parametrize("rate_kbps", [0.0, 400.0])
@pytest.mark.parametrize("profile", ["constant", "sinusoid"])
def test_the_pipeline_packet_by_packet(in_order: bool, rate_kbps: float,
                                       profile: str) -> None:
    rng = np.random.default_rng(11)
    n = 400
    prof = (ConstantConfig(delay_ms=20.0) if profile == "constant"
            else SinusoidConfig(mean_ms=20.0, amplitude_ms=15.0, period_s=0.1))
    cfg = LinkConfig(profile=prof, jitter=JitterConfig(sigma_ms=8.0), duplicate=0.3,
                     in_order=in_order, rate_kbps=rate_kbps,
                     loss=RandomLossConfig(p=0.2))
    jitter = list(rng.normal(0.0, 0.008, n))
    siblings = list(rng.normal(0.0, 0.008, n))
    dup_u = list(rng.random(n))
    lost = list(rng.random(n) < 0.2)
    sizes = rng.integers(0, 300, n)
    packets = [(i * 1e-3, int(sizes[i])) for i in range(n)]
    model = scripted_model(cfg, jitter, siblings, dup_u, lost)
    got = [model.decide(t, s) for t, s in packets]

    def profile_fn(t: float) -> float:
        if profile == "constant":
            return 0.020
        return 0.020 + 0.015 * math.sin(2 * math.pi * t / 0.1)

    want, stats = reference(packets, profile_fn, jitter, siblings, dup_u, lost, 0.3,
                            in_order, rate_kbps)
    assert [len(g) for g in got] == [len(w) for w in want]
    for g, w in zip(got, want, strict=True):
        assert g == pytest.approx(w, abs=1e-12)
        assert all(d >= 0.0 for d in g)
    assert model.stats == stats
    assert stats["dropped"] > 50 and stats["duplicated"] > 50
    if in_order:
        releases = [t + d for (t, _), g in zip(packets, got, strict=True) for d in g]
        assert all(b >= a for a, b in zip(releases, releases[1:], strict=False))
        assert stats["held"] > 0
    else:
        assert stats["reordered"] > 0 and stats["held"] == 0


def test_a_lost_packet_uses_no_link_time() -> None:
    # 8 kbit/s = 1000 B/s: a 10-byte packet takes 10 ms
    cfg = LinkConfig(rate_kbps=8.0, loss=RandomLossConfig(p=0.5))
    model = scripted_model(cfg, [0.0] * 3, [], [1.0] * 3, [False, True, False])
    assert model.decide(0.0, 10) == pytest.approx((0.010,))
    assert model.decide(0.0, 10) == ()
    assert model.decide(0.0, 10) == pytest.approx((0.020,))  # behind the first only
    assert model.stats["dropped"] == 1 and model.stats["delivered"] == 2


def test_duplicate_threshold_and_copy_order() -> None:
    cfg = LinkConfig(delay_ms=50.0, duplicate=0.25, in_order=True)
    model = scripted_model(cfg, [0.010, 0.0, 0.0], [-0.030, 0.0], [0.2499, 0.25, 0.9],
                           [False] * 3)
    first = model.decide(0.0)
    # the copy drawn 30 ms early is held behind the first one: same release time
    assert first == pytest.approx((0.060, 0.060)) and first[1] >= first[0]
    assert model.decide(1.0) == (0.05,)  # u = p is not a duplicate
    assert model.stats["duplicated"] == 1 and model.stats["held"] == 1


def test_negative_propagation_is_clamped_to_zero() -> None:
    cfg = LinkConfig(delay_ms=5.0, in_order=False, jitter=JitterConfig(sigma_ms=1.0))
    model = scripted_model(cfg, [-0.020, -0.005], [], [1.0, 1.0], [False, False])
    assert model.decide(0.0) == (0.0,)
    assert model.decide(1.0) == (0.0,)  # exactly zero, not negative


def test_in_order_release_never_decreases_in_floating_point() -> None:
    cfg = LinkConfig(delay_ms=0.0, jitter=JitterConfig(sigma_ms=1.0))
    t0, t1 = 0.1, 0.30000000000000004
    model = scripted_model(cfg, [0.7, 0.0], [], [1.0, 1.0], [False, False])
    (d0,) = model.decide(t0)
    (d1,) = model.decide(t1)
    assert t1 + d1 >= t0 + d0  # what the caller computes
    assert d1 == pytest.approx(t0 + d0 - t1, abs=1e-15)


def test_equal_release_times_are_neither_held_nor_reordered() -> None:
    for in_order in (True, False):
        cfg = LinkConfig(delay_ms=10.0, jitter=JitterConfig(sigma_ms=1.0), in_order=in_order)
        model = scripted_model(cfg, [0.0, 0.0], [], [1.0, 1.0], [False, False])
        assert model.decide(0.5) == model.decide(0.5) == (0.01,)
        assert model.stats["held"] == 0 and model.stats["reordered"] == 0


def test_a_slow_link_serialises_too() -> None:
    """4 bit/s = 0.5 byte/s: a 1-byte packet takes 2 s on the wire."""
    model = build_link({"rate_kbps": 0.004}, seed=0)
    assert model.decide(0.0, 1) == pytest.approx((2.0,))
    assert model.decide(0.0, 1) == pytest.approx((4.0,))


def test_a_held_copy_is_released_with_the_previous_one_exactly() -> None:
    cfg = LinkConfig(delay_ms=0.0, jitter=JitterConfig(sigma_ms=1.0))
    model = scripted_model(cfg, [0.5, 0.1], [], [1.0, 1.0], [False, False])
    assert model.decide(0.0) == (0.5,)
    (d,) = model.decide(0.25)
    assert 0.25 + d == 0.5 and d == 0.25  # not a step later: held to the same instant


def test_the_model_keeps_its_config_and_seed_and_repeats_itself() -> None:
    cfg = LinkConfig.from_dict({"delay_ms": 1.0, "loss": {"p": 0.5}, "duplicate": 0.5})
    a, b = LinkModel(cfg, seed=7), LinkModel(cfg, seed=7)
    assert a.config is cfg and a.seed == 7
    runs = [[m.decide(k * 1e-3) for k in range(300)] for m in (a, b)]
    assert runs[0] == runs[1]  # loss and duplication drawn from the seed's streams
    assert 50 < sum(1 for d in runs[0] if not d) < 250
    assert 20 < sum(1 for d in runs[0] if len(d) == 2) < 200


def test_the_default_packet_is_100_bytes() -> None:
    """800 kbit/s = 100 kB/s: the default 100-byte packet takes 1 ms on the wire."""
    assert build_link({"rate_kbps": 800.0}, 0).decide(0.0) == pytest.approx((0.001,))


# -- the fast path ------------------------------------------------------------------------

def test_a_plain_constant_delay_takes_the_fixed_path() -> None:
    model = build_link({"delay_ms": 42.0}, seed=1)
    assert model.fixed_delay_s == 0.042
    assert [model.decide(t * 0.01) for t in range(3)] == [(0.042,)] * 3
    assert model.stats == {"sent": 3, "dropped": 0, "delivered": 3, "duplicated": 0,
                           "reordered": 0, "held": 0}
    stats = model.stats
    stats["sent"] = 99
    assert model.stats["sent"] == 3  # a copy


@pytest.mark.parametrize("cfg", [
    {"delay_ms": 42.0, "jitter": {"sigma_ms": 0.1}},
    {"delay_ms": 42.0, "loss": {"p": 0.1}},
    {"delay_ms": 42.0, "loss": {"model": "none"}, "duplicate": 0.01},
    {"delay_ms": 42.0, "rate_kbps": 100.0},
    {"profile": {"kind": "step", "times_s": [0.0], "delays_ms": [42.0]}},
])
def test_anything_else_takes_the_full_pipeline(cfg: dict) -> None:
    model = build_link(cfg, seed=1)
    assert model.fixed_delay_s is None
    out = model.decide(0.0, 0)
    assert len(out) in (0, 1, 2)


def test_no_loss_model_instance_keeps_the_fast_path() -> None:
    assert build_link(LinkConfig(delay_ms=3.0, loss=NoLossConfig()), 0).fixed_delay_s == 0.003
    assert build_link(LinkConfig(delay_ms=3.0, loss=GilbertElliottConfig()),
                      0).fixed_delay_s is None


def test_decide_refuses_bad_arguments_by_name() -> None:
    model = build_link({}, seed=0)
    with pytest.raises(ValueError, match=r"^t_send_s must be finite, got inf$"):
        model.decide(math.inf)
    with pytest.raises(ValueError, match=r"^size_bytes must be >= 0, got -1$"):
        model.decide(0.0, -1)
    assert model.decide(0.0, 0) == (0.0,)
    assert model.stats["sent"] == 1  # refused calls are not counted


def test_nominal_delay_is_the_profile_clamped() -> None:
    model = build_link(LinkConfig(profile=StepConfig(times_s=(0.0, 1.0),
                                                     delays_ms=(10.0, 0.0))), 0)
    assert model.nominal_delay_s(0.5) == 0.01 and model.nominal_delay_s(2.0) == 0.0
    low = build_link({"profile": {"kind": "sinusoid", "mean_ms": 1, "amplitude_ms": 2,
                                  "period_s": 4}}, 0)
    assert low.nominal_delay_s(3.0) == 0.0


# -- the config table ------------------------------------------------------------------------

def test_link_table_lines() -> None:
    cases = [
        (5, "link: must be a table (dict), got 5"),
        ({"profile": {"kind": "constant"}, "trace": {"path": "x.csv"}},
         "trace: give either profile or trace, not both"),
        ({"delay": 1}, "delay: unknown key; allowed keys: delay_ms, duplicate, in_order, "
                       "jitter, loss, profile, rate_kbps, trace"),
        ({"in_order": 1}, "in_order: must be true or false, got 1"),
        ({"rate_kbps": -1.0}, "rate_kbps: must be >= 0, got -1.0"),
        ({"duplicate": 1.01}, "duplicate: must be a probability in [0, 1] (a fraction, not "
                              "percent), got 1.01"),
        ({"jitter": {"sigma_ms": -2.0}}, "jitter.sigma_ms: must be >= 0, got -2.0"),
        ({"loss": {"p": 3.0}}, "loss.p: must be a probability in [0, 1] (a fraction, not "
                               "percent), got 3.0"),
        ({"trace": {}}, "trace.path: is required: the CSV file with columns time_s,delay_ms"),
        ({"profile": {"kind": "sinusoid", "period_s": 0}},
         "profile.period_s: must be > 0, got 0.0"),
    ]
    for table, text in cases:
        with pytest.raises(ConfigError) as ei:
            LinkConfig.from_dict(table)
        assert str(ei.value) == text, table


def test_direct_construction_is_checked_too() -> None:
    assert LinkConfig(delay_ms=5).delay_ms == 5.0 and type(LinkConfig(delay_ms=5).delay_ms) \
        is float
    for kw, text in [({"delay_ms": -1.0}, "delay_ms: must be >= 0, got -1.0"),
                     ({"delay_ms": "1"}, "delay_ms: must be a number, got '1'"),
                     ({"duplicate": 2.0}, "duplicate: must be a probability in [0, 1] (a "
                                          "fraction, not percent), got 2.0"),
                     ({"duplicate": True}, "duplicate: must be a number, got True"),
                     ({"in_order": "yes"}, "in_order: must be true or false, got 'yes'"),
                     ({"rate_kbps": -3.0}, "rate_kbps: must be >= 0, got -3.0"),
                     ({"rate_kbps": math.nan}, "rate_kbps: must be finite, got nan")]:
        with pytest.raises(ConfigError) as ei:
            LinkConfig(**kw)
        assert str(ei.value) == text


def test_defaults_and_to_dict(tmp_path) -> None:
    cfg = LinkConfig.from_dict(None)
    assert cfg == LinkConfig() == LinkConfig.from_dict({})
    assert cfg.to_dict() == {"delay_ms": 0.0,
                             "jitter": {"distribution": "normal", "sigma_ms": 0.0,
                                        "correlation": 0.0},
                             "loss": {"model": "none"}, "duplicate": 0.0, "in_order": True,
                             "rate_kbps": 0.0}
    assert cfg.base_profile() == ConstantConfig(0.0)
    (tmp_path / "t.csv").write_text("time_s,delay_ms\n0,1\n1,2\n")
    (tmp_path / "h.csv").write_text("5,1.0\n")
    hist = str(tmp_path / "h.csv")
    full = LinkConfig.from_dict({"trace": {"path": "t.csv", "loop": True},
                                 "jitter": {"distribution": "table", "path": hist},
                                 "in_order": False}, base_dir=tmp_path)
    d = full.to_dict()
    assert d["trace"] == {"path": str(tmp_path / "t.csv"), "loop": True}
    assert "profile" not in d and d["jitter"]["path"] == hist
    assert d["in_order"] is False
    stepped = LinkConfig.from_dict({"profile": {"kind": "step", "times_s": [0, 1],
                                                "delays_ms": [1, 2]}})
    assert stepped.to_dict()["profile"] == {"kind": "step", "times_s": [0.0, 1.0],
                                            "delays_ms": [1.0, 2.0]}
    assert LinkConfig.from_dict(stepped.to_dict()) == stepped
    as_profile = LinkConfig.from_dict({"profile": {"kind": "trace", "path": "t.csv"}},
                                      base_dir=tmp_path)
    assert as_profile.profile is not None
    assert build_link(as_profile, 0).nominal_delay_s(0.5) == pytest.approx(0.0015)
    assert stepped.base_profile() is stepped.profile


# -- seeds and the delay's upper bound ----------------------------------------------------------

def test_link_seeds() -> None:
    assert link_seeds(0) == {"m2s": 0, "s2m": 1}
    assert link_seeds(7) == {"m2s": 14, "s2m": 15}


def test_delay_upper_bound_is_the_max_and_the_nearest_rank_p999() -> None:
    cfg = {"delay_ms": 100.0, "jitter": {"sigma_ms": 10.0}, "in_order": False,
           "loss": {"p": 0.1}, "duplicate": 0.05}
    out = delay_upper_bound(cfg, seed=3, duration_s=2.0, dt=1e-3)
    model = build_link(cfg, seed=3)
    delays = np.sort([d for k in range(2000) for d in model.decide(k * 1e-3)])
    assert out["max_s"] == delays[-1]
    assert out["p999_s"] == np.percentile(delays, 99.9, method="inverted_cdf")
    assert out["nominal_s"] == 0.1


def test_delay_upper_bound_edges() -> None:
    fixed = delay_upper_bound({"delay_ms": 30.0}, 1, 10.0, 1e-3)
    assert fixed == {"max_s": 0.03, "p999_s": 0.03, "nominal_s": 0.03}
    dead = delay_upper_bound({"delay_ms": 30.0, "loss": {"p": 1.0}}, 1, 0.01, 1e-3)
    assert dead == {"max_s": 0.03, "p999_s": 0.03, "nominal_s": 0.03}
    # a duration shorter than one step still sends one packet
    one = delay_upper_bound({"delay_ms": 30.0, "jitter": {"sigma_ms": 1.0},
                             "in_order": False}, 1, 0.0, 1e-3)
    (d,) = build_link({"delay_ms": 30.0, "jitter": {"sigma_ms": 1.0}, "in_order": False},
                      1).decide(0.0)
    assert one["max_s"] == one["p999_s"] == d
    for dt in (0.0, -1e-3, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"^dt must be a positive number, got "):
            delay_upper_bound({}, 1, 1.0, dt)


def test_delay_upper_bound_sends_at_the_run_times_from_zero() -> None:
    """One packet every dt from t = 0 on a ramp: the bound is the last packet's delay,
    the nominal one the delay at t = 0; a run shorter than dt still sends one packet."""
    ramp = {"profile": {"kind": "ramp", "start_ms": 10.0, "end_ms": 20.0, "t0_s": 0.0,
                        "t1_s": 1.0}}
    out = delay_upper_bound(ramp, seed=2, duration_s=0.5, dt=1e-3)
    assert out["nominal_s"] == 0.01
    assert out["max_s"] == pytest.approx(0.010 + 0.010 * 0.499, abs=1e-15)  # k = 499
    ranked = sorted(0.010 + 0.010 * k * 1e-3 for k in range(500))
    assert out["p999_s"] == pytest.approx(ranked[math.ceil(0.999 * 500) - 1], abs=1e-15)
    one = delay_upper_bound(ramp, seed=2, duration_s=0.0, dt=1e-3)
    assert one == {"max_s": 0.01, "p999_s": 0.01, "nominal_s": 0.01}
    step = {"profile": {"kind": "step", "times_s": [0.0, 0.5], "delays_ms": [10.0, 50.0]}}
    assert delay_upper_bound(step, 2, 0.2, 1e-3)["nominal_s"] == 0.01


def test_the_rank_rounds_up() -> None:
    # 1001 delivered delays: the nearest rank of p99.9 is ceil(0.999 * 1001) = 1000, the
    # second largest; round-to-nearest or floor would pick another
    cfg = {"delay_ms": 100.0, "jitter": {"sigma_ms": 10.0}, "in_order": False}
    out = delay_upper_bound(cfg, seed=5, duration_s=1.001, dt=1e-3)
    model = build_link(cfg, seed=5)
    delays = sorted(d for k in range(1001) for d in model.decide(k * 1e-3))
    assert len(delays) == 1001
    assert out["p999_s"] == delays[999] and out["max_s"] == delays[1000]
    assert delays[999] < delays[1000]
