"""The relay's delay profiles and trace reader, value by value and line by line.

Each profile of ``netem/profiles.py`` is compared with the formula its docstring states,
computed here independently (numpy's ``interp`` for the ramp and the trace, a search
written out for the step); every bad value is refused with one line that names the key
and what is accepted; the CSV trace reader (``netem/trace.py``) is checked on the
layouts its docstring allows and on every defect, with the line number counted from the
top of the file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from netem import ConfigError, TraceFileError
from netem.profiles import (
    DELAY_PROFILES,
    ConstantConfig,
    ConstantProfile,
    DelayProfile,
    ProfileConfig,
    RampConfig,
    SinusoidConfig,
    StepConfig,
    TraceConfig,
    make_profile,
    profile_config_from_dict,
    profile_config_to_dict,
    register_profile,
)
from netem.trace import read_trace

TIMES = [-2.0, -0.5, 0.0, 0.25, 0.999, 1.0, 1.5, 2.0, 2.5, 3.0, 3.75, 5.0, 9.0, 100.0]


def line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    return str(exc.value)


# -- the formulas ------------------------------------------------------------------------

def test_constant_is_the_delay_in_seconds() -> None:
    p = make_profile(ConstantConfig(delay_ms=37.5))
    assert isinstance(p, ConstantProfile)
    assert [p.delay_s(t) for t in TIMES] == [0.0375] * len(TIMES)
    assert make_profile(ConstantConfig()).delay_s(3.0) == 0.0


@pytest.mark.parametrize("cfg", [dict(mean_ms=200, amplitude_ms=50, period_s=4.0,
                                      phase_rad=0.7),
                                 dict(mean_ms=10, amplitude_ms=5)])  # period 1 s, phase 0
def test_sinusoid(cfg: dict[str, float]) -> None:
    p = make_profile(SinusoidConfig(**cfg))
    period, phase = cfg.get("period_s", 1.0), cfg.get("phase_rad", 0.0)
    for t in TIMES:
        want = (cfg["mean_ms"] + cfg["amplitude_ms"] * math.sin(2 * math.pi * t / period
                                                                 + phase)) / 1000
        assert p.delay_s(t) == pytest.approx(want, abs=1e-15)


def test_step_holds_each_level_from_its_time() -> None:
    times, delays = [0.0, 1.0, 2.5, 3.75], [10.0, 0.0, 250.0, 40.0]
    p = make_profile(StepConfig(times_s=tuple(times), delays_ms=tuple(delays)))
    for t in TIMES:
        level = [d for ti, d in zip(times, delays, strict=True) if ti <= t]
        want = (level[-1] if level else delays[0]) / 1000
        assert p.delay_s(t) == want, t
    assert make_profile(StepConfig()).delay_s(-1.0) == 0.0


@pytest.mark.parametrize("cfg", [dict(start_ms=100, end_ms=300, t0_s=1.0, t1_s=3.0),
                                 dict(start_ms=300, end_ms=20, t0_s=-0.5, t1_s=2.0),
                                 dict(start_ms=0, end_ms=100)])  # t0 = 0 s, t1 = 1 s
def test_ramp(cfg: dict[str, float]) -> None:
    p = make_profile(RampConfig(**cfg))
    t0, t1 = cfg.get("t0_s", 0.0), cfg.get("t1_s", 1.0)
    for t in TIMES:
        want = float(np.interp(t, [t0, t1], [cfg["start_ms"], cfg["end_ms"]])) / 1000
        assert p.delay_s(t) == pytest.approx(want, abs=1e-15), t


def write(tmp_path: Path, text: str, name: str = "trace.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_ramp_ends_exactly_at_its_end_value() -> None:
    """From t1_s on the delay is end_ms exactly (1 ms to 9 ms: the interpolation formula
    would give 0.009000000000000001 at t1)."""
    p = make_profile(RampConfig(start_ms=1.0, end_ms=9.0, t0_s=1.0, t1_s=2.0))
    assert p.delay_s(2.0) == 0.009 and p.delay_s(1.0) == 0.001
    assert p.config == RampConfig(start_ms=1.0, end_ms=9.0, t0_s=1.0, t1_s=2.0)


def test_trace_interpolates_and_holds_its_ends(tmp_path: Path) -> None:
    ts, ds = [0.5, 1.0, 2.5, 3.75], [100.0, 40.0, 40.0, 250.0]
    path = write(tmp_path, "time_s,delay_ms\n" + "".join(
        f"{t},{d}\n" for t, d in zip(ts, ds, strict=True)))
    p = make_profile(TraceConfig(path=str(path)))
    for t in TIMES:
        want = float(np.interp(t, ts, ds)) / 1000
        assert p.delay_s(t) == pytest.approx(want, abs=1e-15), t


def test_looped_trace_repeats_with_the_span_as_period(tmp_path: Path) -> None:
    ts, ds = [0.5, 1.0, 2.5, 3.75], [100.0, 40.0, 40.0, 250.0]
    path = write(tmp_path, "time_s,delay_ms\n" + "".join(
        f"{t},{d}\n" for t, d in zip(ts, ds, strict=True)))
    p = make_profile(TraceConfig(path=str(path), loop=True))
    period = ts[-1] - ts[0]
    for t in TIMES:
        folded = ts[0] + (t - ts[0]) % period
        want = float(np.interp(folded, ts, ds)) / 1000
        assert p.delay_s(t) == pytest.approx(want, abs=1e-12), t
    # two samples are enough to loop
    two = write(tmp_path, "time_s,delay_ms\n0,10\n1,30\n", "two.csv")
    assert make_profile(TraceConfig(path=str(two), loop=True)).delay_s(1.5) == \
        pytest.approx(0.02)


# -- refusals, one line each ----------------------------------------------------------------

@pytest.mark.parametrize("build, text", [
    (lambda: ConstantConfig(delay_ms=-1.0), "delay_ms: must be >= 0, got -1.0"),
    (lambda: SinusoidConfig(mean_ms=-2.0), "mean_ms: must be >= 0, got -2.0"),
    (lambda: SinusoidConfig(amplitude_ms=-3.0), "amplitude_ms: must be >= 0, got -3.0"),
    (lambda: SinusoidConfig(period_s=0.0), "period_s: must be > 0, got 0.0"),
    (lambda: StepConfig(times_s=(), delays_ms=()), "times_s: needs at least one entry"),
    (lambda: StepConfig(times_s=(0.0, 1.0), delays_ms=(5.0,)),
     "delays_ms: needs one entry per times_s entry (2), got 1"),
    (lambda: StepConfig(times_s=(0.0, 1.0, 1.0), delays_ms=(1.0, 2.0, 3.0)),
     "times_s: must increase strictly, got [0.0, 1.0, 1.0]"),
    (lambda: StepConfig(times_s=(0.0, 1.0), delays_ms=(1.0, -2.0)),
     "delays_ms[1]: must be >= 0, got -2.0"),
    (lambda: RampConfig(start_ms=-1.0), "start_ms: must be >= 0, got -1.0"),
    (lambda: RampConfig(end_ms=-1.0), "end_ms: must be >= 0, got -1.0"),
    (lambda: RampConfig(t0_s=2.0, t1_s=2.0), "t1_s: must be > t0_s (2.0), got 2.0"),
    (lambda: TraceConfig(), "path: is required: the CSV file with columns time_s,delay_ms"),
])
def test_bad_profile_values_are_one_line(build, text: str) -> None:
    with pytest.raises(ConfigError) as ei:
        build()
    assert line(ei) == text


def test_edges_that_are_accepted() -> None:
    assert ConstantConfig(delay_ms=0.0).delay_ms == 0.0
    assert SinusoidConfig(period_s=1e-9).period_s == 1e-9
    assert StepConfig(times_s=(0.0,), delays_ms=(0.0,)).times_s == (0.0,)
    assert RampConfig(t0_s=2.0, t1_s=2.000001).t1_s == 2.000001
    step = StepConfig(times_s=(0, 1), delays_ms=(1, 2))
    assert step.times_s == (0.0, 1.0) and all(type(v) is float for v in step.times_s)
    assert all(type(v) is float for v in step.delays_ms)


def test_a_looped_trace_needs_two_samples(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,delay_ms\n0,10\n")
    assert make_profile(TraceConfig(path=str(path))).delay_s(5.0) == 0.01
    with pytest.raises(ConfigError) as ei:
        TraceConfig(path=str(path), loop=True)
    assert line(ei) == "loop: needs a trace with at least two samples"


def test_tables_name_the_key_and_the_choices(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        profile_config_from_dict({"mean_ms": 10})
    assert line(ei) == ("profile.kind: is required; allowed values: constant, ramp, sinusoid, "
                        "step, trace")
    with pytest.raises(ConfigError) as ei:
        profile_config_from_dict({"kind": "square"}, where="up.profile")
    assert line(ei) == ("up.profile.kind: unknown value 'square'; allowed values: constant, "
                        "ramp, sinusoid, step, trace")
    with pytest.raises(ConfigError) as ei:
        profile_config_from_dict({"kind": "sinusoid", "period_s": -1.0})
    assert line(ei) == "profile.period_s: must be > 0, got -1.0"
    with pytest.raises(ConfigError) as ei:
        profile_config_from_dict(5, where="up.profile")
    assert line(ei) == "up.profile: must be a table (dict), got 5"
    bad = write(tmp_path, "time_s,delay_ms\n0,-1\n")
    with pytest.raises(ConfigError) as ei:
        profile_config_from_dict({"kind": "trace", "path": str(bad)})
    assert line(ei) == f"profile.path ({str(bad)!r}): line 2: delay must be >= 0, got '-1'"
    # the kind given by the caller: the table needs none
    assert profile_config_from_dict({"delay_ms": 5.0}, kind="constant") == \
        ConstantConfig(delay_ms=5.0)


def test_a_relative_trace_path_is_the_scenario_directory(tmp_path: Path) -> None:
    write(tmp_path, "time_s,delay_ms\n0,10\n1,20\n", "rel.csv")
    cfg = profile_config_from_dict({"kind": "trace", "path": "rel.csv"}, base_dir=tmp_path)
    assert isinstance(cfg, TraceConfig) and Path(cfg.path) == tmp_path / "rel.csv"
    absolute = str(tmp_path / "rel.csv")
    cfg = profile_config_from_dict({"kind": "trace", "path": absolute}, base_dir="elsewhere")
    assert cfg.path == absolute
    with pytest.raises(ConfigError) as ei:  # not resolved without a base directory
        profile_config_from_dict({"kind": "trace", "path": "no-such-rel.csv"})
    assert "'no-such-rel.csv'" in line(ei)


def test_to_dict_lists_every_field_and_round_trips(tmp_path: Path) -> None:
    step = StepConfig(times_s=(0.0, 2.0), delays_ms=(5.0, 7.5))
    assert profile_config_to_dict(step) == {"kind": "step", "times_s": [0.0, 2.0],
                                            "delays_ms": [5.0, 7.5]}
    assert profile_config_from_dict(profile_config_to_dict(step)) == step
    assert profile_config_to_dict(SinusoidConfig()) == {
        "kind": "sinusoid", "mean_ms": 0.0, "amplitude_ms": 0.0, "period_s": 1.0,
        "phase_rad": 0.0}
    assert profile_config_to_dict(RampConfig()) == {"kind": "ramp", "start_ms": 0.0,
                                                    "end_ms": 0.0, "t0_s": 0.0, "t1_s": 1.0}
    assert profile_config_to_dict(StepConfig()) == {"kind": "step", "times_s": [0.0],
                                                    "delays_ms": [0.0]}
    path = write(tmp_path, "time_s,delay_ms\n0,10\n1,20\n")
    tr = TraceConfig(path=str(path), loop=True)
    assert profile_config_to_dict(tr) == {"kind": "trace", "path": str(path), "loop": True}
    assert TraceConfig(path=str(path)).loop is False


def test_registry_checks_kinds() -> None:
    with pytest.raises(TypeError, match=r"^ConstantProfile needs a ConstantConfig$"):
        ConstantProfile(RampConfig())  # type: ignore[arg-type]

    class Odd(DelayProfile):
        name = "odd"
        config_cls = ConstantConfig

        def delay_s(self, t: float) -> float:
            return 0.0

    with pytest.raises(TypeError, match=r"^Odd: config kind 'constant' != 'odd'$"):
        register_profile(Odd)
    assert "odd" not in DELAY_PROFILES

    from dataclasses import dataclass
    from typing import ClassVar

    @dataclass(frozen=True)
    class HalfConfig(ProfileConfig):
        kind: ClassVar[str] = "test-half"

    class Half(DelayProfile):
        name = "test-half"
        config_cls = HalfConfig

        def delay_s(self, t: float) -> float:
            return t / 2

    try:
        assert register_profile(Half) is Half
        assert make_profile(HalfConfig()).delay_s(3.0) == 1.5
    finally:
        DELAY_PROFILES.pop("test-half", None)


# -- the trace file --------------------------------------------------------------------------

def test_trace_layouts(tmp_path: Path) -> None:
    text = ("# a measured path\n\n  # indented comment\n"
            " Delay_S , note, TIME_S\n"
            "0.010,a,0\n , \n0.030,b,2.0\n")
    tr = read_trace(write(tmp_path, text))
    assert tr.times_s == (0.0, 2.0) and tr.delays_s == (0.010, 0.030)
    both = read_trace(write(tmp_path, "time_s,delay_s,delay_ms\n1,9,250\n", "b.csv"))
    assert both.delays_s == (0.25,)  # delay_ms wins when both are there


@pytest.mark.parametrize("text, problem", [
    ("", "empty trace: expected a header `time_s,delay_ms`"),
    ("# only a comment\n\n", "empty trace: expected a header `time_s,delay_ms`"),
    ("# c\nt,d\n0,1\n",
     "line 2: header must name columns time_s and delay_ms (or delay_s), got ['t', 'd']"),
    ("time_s,latency\n0,1\n",
     "line 1: header must name columns time_s and delay_ms (or delay_s), got "
     "['time_s', 'latency']"),
    ("delay_ms\n1\n",
     "line 1: header must name columns time_s and delay_ms (or delay_s), got ['delay_ms']"),
    ("time_s,delay_ms\n", "trace has a header but no samples"),
    ("time_s,delay_ms\n# c\n0,10\n1,abc\n",
     "line 4: expected two numbers (time, delay), got ['1', 'abc']"),
    ("time_s,delay_ms\n0,10\n1\n", "line 3: expected two numbers (time, delay), got ['1']"),
    ("time_s,delay_ms\n0,10\n0,20\n", "line 3: time_s must increase strictly, 0.0 after 0.0"),
    ("time_s,delay_ms\n2,10\n1,20\n", "line 3: time_s must increase strictly, 1.0 after 2.0"),
    ("time_s,delay_ms\n0,-5\n", "line 2: delay must be >= 0, got '-5'"),
    ("time_s,delay_ms\n0,nan\n", "line 2: values must be finite, got ['0', 'nan']"),
    ("time_s,delay_ms\ninf,1\n", "line 2: values must be finite, got ['inf', '1']"),
])
def test_bad_trace_is_one_line_naming_key_file_and_line(tmp_path: Path, text: str,
                                                        problem: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        read_trace(path, key="up.trace.path")
    assert line(ei) == f"up.trace.path ({str(path)!r}): {problem}"


def test_zero_delay_is_a_sample(tmp_path: Path) -> None:
    assert read_trace(write(tmp_path, "time_s,delay_ms\n0,0\n1,-0.0\n")).delays_s == (0.0, 0.0)


def test_missing_or_unreadable_trace_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.csv"
    with pytest.raises(TraceFileError) as ei:
        read_trace(missing)
    assert line(ei) == f"trace.path: delay trace file not found: {str(missing)!r}"
    assert isinstance(ei.value, FileNotFoundError) and ei.value.key == "trace.path"
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"time_s,delay_ms\n\xff\xfe,1\n")
    with pytest.raises(TraceFileError) as ei:
        read_trace(binary, key="k")
    assert line(ei).startswith(f"k: cannot read delay trace file {str(binary)!r}: ")
    assert "utf-8" in line(ei)
    with pytest.raises(TraceFileError) as ei:
        read_trace(tmp_path, key="k")  # a directory
    assert line(ei).startswith(f"k: cannot read delay trace file {str(tmp_path)!r}: ")
