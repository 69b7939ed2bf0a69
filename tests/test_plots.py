"""Review figures, run comparison and metrics checked against the raw MCAP messages."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import raw_sync_errors
from matplotlib.image import imread

from common.cli import main
from common.lockstep import run_lockstep
from common.review.plots import FIGURES
from common.review.report import compute_metrics, parse_window
from common.review.run_scenario import run_bounds
from common.scenario import load_scenario

FAKE = Path(__file__).parent / "fake_logging_program.py"


def check_png(path: Path, min_w: int = 500, min_h: int = 300) -> None:
    """A readable PNG of sensible size that is not blank."""
    assert path.exists(), path
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = imread(path)
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h, (path, img.shape)
    assert w <= 4000 and h <= 4000
    rgb = img[..., :3]
    not_white = np.any(rgb < 0.95, axis=2).mean()
    assert 0.01 < not_white < 0.9, (path, not_white)  # drawn, but not a solid fill
    assert rgb.std() > 0.02


def test_review_plots_cli(paper_runs: dict[str, Path], capsys: pytest.CaptureFixture[str]
                          ) -> None:
    run = paper_runs["proposed"]
    assert main(["review", str(run), "--plots"]) == 0
    out = capsys.readouterr().out
    for name in FIGURES[:5]:
        assert f"wrote {run / name}" in out
        check_png(run / name)
    assert not (run / "network.png").exists()  # a lock-step run has no network topics


def test_metrics_match_raw_mcap(paper_runs: dict[str, Path], paper_data: dict[str, Any],
                                capsys: pytest.CaptureFixture[str]) -> None:
    run = paper_runs["proposed"]
    assert main(["review", str(run), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    raw = raw_sync_errors(run)
    n = len(raw["t"])
    assert n == metrics["samples"] == 15000
    pos, vel, md, sd = raw["pos"], raw["vel"], raw["md"], raw["sd"]
    expect = {"pos_sync_err_max": pos.max(), "pos_sync_err_rms": math.sqrt((pos**2).mean()),
              "vel_sync_err_max": vel.max(), "vel_sync_err_rms": math.sqrt((vel**2).mean()),
              "pred_err_md_max": md.max(), "pred_err_md_rms": math.sqrt((md**2).mean()),
              "pred_err_sd_max": sd.max()}
    for key, value in expect.items():
        assert metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-15), key
    track = raw["track_m"].max()
    assert metrics["tracking_err_max"]["master"] == pytest.approx(track, rel=1e-9)
    assert metrics["window"] == [0.0, pytest.approx(14.999)]
    # window: recompute over 5.5..15 s (same code path as --window, run already loaded)
    wm = compute_metrics(paper_data["proposed"], parse_window("5.5:15"))
    t = raw["t"]
    mask = t >= 5.5 - 1e-9
    assert wm["samples"] == int(mask.sum())
    assert wm["pos_sync_err_max"] == pytest.approx(pos[mask].max(), rel=1e-9)


def test_bounds_follow_the_runs_scenario(tmp_path: Path) -> None:
    """Bounds come from the resolved scenario stored in the run (overrides included)."""
    sc = load_scenario("paper-sim", ["duration_s=0.5", "link.m2s.delay_ms=300"])
    run_lockstep(sc, "proposed", tmp_path)
    from common.review.run_data import load_run

    b = run_bounds(load_run(tmp_path).master.metadata)
    assert b is not None
    assert b["delays_s"]["m2s"] == pytest.approx(0.3)
    assert b["delays_s"]["s2m"] == pytest.approx(0.5)
    assert b["pred_err_md"] < run_bounds({"scenario": "paper-sim"})["pred_err_md"]


def test_network_figure_when_present(tmp_path: Path) -> None:
    subprocess.run([sys.executable, str(FAKE), str(tmp_path), "2", "--net"], check=True,
                   capture_output=True, timeout=60)
    assert main(["review", str(tmp_path), "--plots"]) == 0
    check_png(tmp_path / "network.png")
    for name in FIGURES[:5]:
        check_png(tmp_path / name)


def test_compare(paper_runs: dict[str, Path], tmp_path: Path,
                 capsys: pytest.CaptureFixture[str]) -> None:
    runs = [str(paper_runs[p]) for p in ("proposed", "conventional", "none")]
    out = tmp_path / "cmp"
    assert main(["compare", *runs, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    header = text.splitlines()[0]
    for label in ("proposed / paper-sim", "conventional / paper-sim", "none / paper-sim"):
        assert label in header
    row = next(line for line in text.splitlines() if line.split()[:1] == ["pred_err_md_max"])
    assert len(row.split()) == 4
    for name in ("compare_pred_err_md.png", "compare_pos_err.png", "compare_vel_err.png",
                 "compare_pred_err_sd.png"):
        check_png(out / name)
    data = json.loads((out / "compare.json").read_text())
    assert [r["metrics"]["run"]["predictor"] for r in data["runs"]] == \
        ["proposed", "conventional", "none"]
    # the proposed predictor's prediction error is below the conventional one's
    md = {r["metrics"]["run"]["predictor"]: r["metrics"]["pred_err_md_max"]
          for r in data["runs"]}
    assert md["proposed"] < md["conventional"]
    assert main(["compare", runs[0], "--json", "--window", "6:15"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["runs"][0]["metrics"]["window"][0] == pytest.approx(6.0)


def test_bench_logging_reports_its_own_runs(tmp_path: Path) -> None:
    """The figures are checked against what the test measures itself: the bench's two
    best wall times fit in the time the call took, and its log size is that of the same
    lock-step run logged here."""
    import time

    from common.bench.logging_cost import bench_logging_overhead

    t0 = time.perf_counter()
    r = bench_logging_overhead(repeats=1, overrides=["duration_s=0.3"])
    elapsed = time.perf_counter() - t0
    assert r["ticks"] == 300
    assert r["wall_s_off_all"] == [r["wall_s_off"]] and r["wall_s_on_all"] == [r["wall_s_on"]]
    assert 0 < r["wall_s_on"] + r["wall_s_off"] <= elapsed
    run_lockstep(load_scenario("paper-sim", ["duration_s=0.3"]), "proposed", tmp_path)
    size = sum(f.stat().st_size for f in tmp_path.glob("*.mcap"))
    assert r["log_bytes"] == pytest.approx(size, rel=0.05)


def test_runs_with_the_old_loop_topic_name_are_still_read() -> None:
    import numpy as np

    from common.review.network import loop_table
    from common.review.run_data import LOOP_TABLE, SideData, tables_of

    assert tables_of("master")["/loop/timing"] == LOOP_TABLE  # decoded like the new name
    table = {"t": np.arange(5) * 1e-3, "k": np.arange(5), "lateness_us": 10.0 + np.arange(5),
             "missed": np.zeros(5, bool)}
    old = SideData.__new__(SideData)
    old.tables = {"/loop/timing": table}
    new = SideData.__new__(SideData)
    new.tables = {"/slave/loop": table}
    assert loop_table(old, "master") is table
    assert loop_table(new, "slave") is table
    assert loop_table(new, "master") is None
