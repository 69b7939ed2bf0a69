"""The review's core metrics (``common.review.report``: the paper's synchronization,
generator, prediction, tracking and replica errors, the window, the run's identity) on
hand-built runs: each expected figure is computed in the test, tick by tick with
``math.hypot``, from the signals the run was built with.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import RunError
from common.review import report
from common.review.report import compute_metrics, format_table, parse_window
from tests.synthetic_run import bound_at, run, side

T = np.array([0.0, 0.5, 1.0, 1.5])
META = {"scenario": "s1", "scheme": "paper", "predictor": "proposed", "mode": "lockstep",
        "dt": "0.001"}
NAMES = ("q", "qd", "q_d", "qd_d", "r", "rhat", "replica")


def signals(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {n: rng.normal(size=(len(T), 2)) for n in NAMES}


M, S = signals(1), signals(2)


def make_run(meta=None, notes=()):
    r = run(side(T, metadata=dict(META if meta is None else meta), **M), side(T, **S))
    r.notes.extend(notes)
    return r


def norms(a: np.ndarray, b: np.ndarray) -> list[float]:
    return [math.hypot(*(a[k] - b[k])) for k in range(len(a))]


#: metric name -> (first, second) of the difference whose norm it takes
PAIRS = {"pos_sync_err": (M["q"], S["q"]), "vel_sync_err": (M["qd"], S["qd"]),
         "gen_pos_sync_err": (M["q_d"], S["q_d"]), "gen_vel_sync_err": (M["qd_d"], S["qd_d"]),
         "pred_err_md": (M["r"], S["rhat"]), "pred_err_sd": (S["r"], M["rhat"])}


def test_every_error_signal_is_the_norm_of_its_difference() -> None:
    sig = report.error_signals(make_run())
    expect = {**PAIRS, "replica_err_master": (M["replica"], S["rhat"]),
              "replica_err_slave": (S["replica"], M["rhat"]),
              "tracking_err_master": (M["q"], M["q_d"]),
              "tracking_err_slave": (S["q"], S["q_d"])}
    assert set(sig) == set(expect)
    for name, (a, b) in expect.items():
        assert sig[name] == pytest.approx(norms(a, b), rel=1e-12), name


def test_maxima_rms_and_the_final_second() -> None:
    got = compute_metrics(make_run())
    assert got["window"] == [0.0, 1.5] and got["samples"] == 4
    for name, (a, b) in PAIRS.items():
        e = norms(a, b)
        assert got[f"{name}_max"] == pytest.approx(max(e), rel=1e-12), name
        assert got[f"{name}_rms"] == pytest.approx(math.sqrt(sum(x * x for x in e) / 4),
                                                   rel=1e-12), name
    for role, side_ in (("master", M), ("slave", S)):
        e = norms(side_["q"], side_["q_d"])
        assert got["tracking_err_max"][role] == pytest.approx(max(e), rel=1e-12)
        # the last second: 0.5 .. 1.5 s, the tick exactly 1 s before the last included
        assert got["tracking_err_final"][role] == pytest.approx(max(e[1:]), rel=1e-12)
    assert got["replica_err_max"]["master"] == pytest.approx(
        max(norms(M["replica"], S["rhat"])), rel=1e-12)
    assert got["replica_err_max"]["slave"] == pytest.approx(
        max(norms(S["replica"], M["rhat"])), rel=1e-12)
    assert got["run"] == {**{k: META[k] for k in ("scenario", "scheme", "predictor",
                                                  "mode")}, "valid": True,
                          "invalid_reasons": []}
    assert "notes" not in got


def test_the_final_second_is_one_second_before_the_last_tick() -> None:
    # the tick 1 s before the last is in; one 1 s + 1 ms before it is not
    m = dict(M, q=np.zeros((4, 2)), q_d=np.array([[9.0, 0], [5.0, 0], [1.0, 0], [2.0, 0]]))
    t = np.array([0.0, 0.499, 0.5, 1.5])
    r = run(side(t, metadata=META, **m), side(t, **S))
    got = compute_metrics(r)
    assert got["tracking_err_final"]["master"] == 2.0
    t2 = np.array([0.0, 0.5, 1.0, 1.5])
    got = compute_metrics(run(side(t2, metadata=META, **m), side(t2, **S)))
    assert got["tracking_err_final"]["master"] == 5.0


def test_a_window_with_its_tolerance_at_both_ends() -> None:
    got = compute_metrics(make_run(), (bound_at(1.0, "lo"), bound_at(1.5, "hi")))
    assert got["window"] == [1.0, 1.5] and got["samples"] == 2
    e = norms(M["q"], S["q"])
    assert got["pos_sync_err_max"] == pytest.approx(max(e[2:]), rel=1e-12)
    assert got["pos_sync_err_rms"] == pytest.approx(math.sqrt((e[2] ** 2 + e[3] ** 2) / 2),
                                                    rel=1e-12)
    got = compute_metrics(make_run(), (-math.inf, 0.6))
    assert got["window"] == [0.0, 0.5] and got["samples"] == 2
    with pytest.raises(RunError) as err:
        compute_metrics(make_run(), (1.6, 2.0))
    assert str(err.value) == ("window 1.6:2.0 s holds no samples; the run covers "
                              "0.000..1.500 s")


def test_a_classic_scheme_has_no_generator_prediction_or_replica_keys() -> None:
    got = compute_metrics(make_run(dict(META, scheme="wave"), notes=["one note"]))
    for key in ("gen_pos_sync_err_max", "gen_pos_sync_err_rms", "gen_vel_sync_err_max",
                "gen_vel_sync_err_rms", "tracking_err_max", "tracking_err_final",
                "pred_err_md_max", "pred_err_md_rms", "pred_err_sd_max", "pred_err_sd_rms",
                "replica_err_max"):
        assert key not in got, key
    assert got["pos_sync_err_max"] == pytest.approx(max(norms(M["q"], S["q"])), rel=1e-12)
    assert got["vel_sync_err_rms"] > 0.0
    # a classic scheme has no predictor: not named even where the metadata has one
    assert {k: got["run"][k] for k in ("scenario", "scheme", "mode")} == \
        {"scenario": "s1", "scheme": "wave", "mode": "lockstep"}
    assert "predictor" not in got["run"]
    assert got["notes"] == ["one note"]
    bare = compute_metrics(make_run({"scheme": "paper"}))
    assert bare["run"]["scheme"] == "paper" and "scenario" not in bare["run"]


def test_review_loads_the_run_and_its_reference(monkeypatch) -> None:
    loaded: list[tuple[Path, bool]] = []
    runs = {Path("run-a"): make_run(), Path("ideal-b"): make_run()}

    def load(path: Path, cache: bool = True):
        loaded.append((path, cache))
        return runs[path]

    monkeypatch.setattr(report, "load_run", load)
    got = report.review(Path("run-a"), (0.0, 1.0), cache=False)
    assert loaded == [(Path("run-a"), False)] and "transparency" not in got
    assert got["samples"] == 3
    got = report.review(Path("run-a"), reference=Path("ideal-b"))
    assert loaded[1:] == [(Path("run-a"), True), (Path("ideal-b"), True)]
    tr = got["transparency"]
    assert tr["reference"] == "ideal-b" and tr["samples"] == 4  # no window: every tick
    # the same signals: no distance from the reference
    assert all(v == 0.0 for k, v in tr.items() if isinstance(v, float)), tr
    got = report.review(Path("run-a"), (0.4, 1.1), cache=False, reference=Path("ideal-b"))
    assert loaded[3:] == [(Path("run-a"), False), (Path("ideal-b"), False)]
    assert got["transparency"]["samples"] == 2  # 0.5 and 1.0 s


@pytest.mark.parametrize(("text", "window"), [
    (None, None), ("", None), ("5.5:15", (5.5, 15.0)), (":3", (-math.inf, 3.0)),
    ("2:", (2.0, math.inf)), (" : ", (-math.inf, math.inf)), ("3:3", (3.0, 3.0)),
])
def test_parse_window(text, window) -> None:
    assert parse_window(text) == window


@pytest.mark.parametrize(("text", "message"), [
    ("5", "window '5' must look like START:END in seconds, e.g. 5.5:15"),
    ("a:2", "window 'a:2': START and END must be numbers (seconds)"),
    ("1:b", "window '1:b': START and END must be numbers (seconds)"),
    ("5:3", "window '5:3': END must not be before START"),
    ("1:2:3", "window '1:2:3': START and END must be numbers (seconds)"),
])
def test_parse_window_refusals(text, message) -> None:
    with pytest.raises(RunError) as err:
        parse_window(text)
    assert str(err.value) == message


def test_format_table() -> None:
    metrics = {"run": {"valid": False, "invalid_reasons": ["late", "lost"]},
               "pos": 1.234567, "gone": float("nan"), "pair": [0.5, 2],
               "clock": {"sync": True, "master": {"n": 3, "p50": 1e-5}}}
    assert format_table(metrics) == (
        "  run NOT VALID: late; lost\n"
        "  run.valid            False\n"
        "  run.invalid_reasons  [late, lost]\n"
        "  pos                  1.235\n"
        "  gone                 nan\n"
        "  pair                 [0.5, 2]\n"
        "  clock.sync           True\n"
        "  clock.master.n       3\n"
        "  clock.master.p50     1e-05")
    assert format_table({"run": {"valid": True}, "x": 1}) == (
        "  run VALID\n  run.valid  True\n  x          1")
    assert format_table({"x": 1}) == "  x  1"
    # invalid without reasons given: the head line still says so
    assert format_table({"run": {"valid": False}}) == "  run NOT VALID: \n  run.valid  False"
