"""The command line as a user runs it: real subprocesses, real files."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import raw_sync_errors


def teleop(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "common.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_bounds_prints_the_paper_values() -> None:
    res = teleop("bounds", "--scenario", "paper-sim")
    assert res.returncode == 0, res.stderr
    for value in ("0.1146", "0.0874", "0.3043"):
        assert value in res.stdout
    assert "NOT negative definite" not in res.stdout


def test_sim_writes_logs_and_metrics_that_review_reproduces(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = teleop("sim", "--scenario", "paper-sim", "--predictor", "proposed",
                 "--set", "duration_s=3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "pos_sync_err_max" in res.stdout
    for name in ("master.mcap", "slave.mcap", "metrics.json"):
        assert (out / name).stat().st_size > 0
    saved = json.loads((out / "metrics.json").read_text())
    again = json.loads(teleop("review", str(out), "--json").stdout)
    # metrics.json and the review come from the same code: both are checked against
    # norms computed here from the raw MCAP files
    raw = raw_sync_errors(out)
    assert len(raw["t"]) == 3000
    for key, series in (("pos_sync_err_max", "pos"), ("pred_err_md_max", "md"),
                        ("vel_sync_err_max", "vel"), ("pred_err_sd_max", "sd")):
        expect = float(raw[series].max())
        assert saved[key] == pytest.approx(expect, rel=1e-9, abs=1e-15), key
        assert again[key] == pytest.approx(expect, rel=1e-9, abs=1e-15), key
        printed = next(ln.split()[1] for ln in res.stdout.splitlines()
                       if ln.split()[:1] == [key])
        assert float(printed) == pytest.approx(expect, rel=1e-3), key  # the table: 4 digits


def test_bench_sim_runs_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    t0 = time.perf_counter()
    res = teleop("bench", "sim", "--repeats", "1", "--json", "--output", str(out))
    elapsed = time.perf_counter() - t0
    assert res.returncode == 0, res.stderr
    result = json.loads(out.read_text())
    assert result["ticks"] == 15000 and result["logging"] is True
    # checked against the test's own clock: the timed run fits in the subprocess's life,
    # so the reported speed cannot be below what the test saw (15 s simulated)
    assert result["wall_s_all"] == [result["wall_s_best"]]
    assert 0 < result["wall_s_best"] <= elapsed
    assert result["realtime_factor"] == pytest.approx(15.0 / result["wall_s_best"])
    assert result["realtime_factor"] >= 15.0 / elapsed
    # the run's wait for its log writers (at least the last chunks' at the end) is part
    # of its wall time
    (wait_ms,) = result["log_wait_ms_all"]
    assert 0 < wait_ms < result["wall_s_best"] * 1e3
    # the floor (two bare PyBullet arms) is measured in the same run and divides the figure
    assert result["floor_us_per_tick"] > 0
    for r in (result, result["logging_off"]):
        assert r["ratio_to_floor"] == pytest.approx(r["us_per_tick"] / result["floor_us_per_tick"])
        assert r["realtime_factor"] == pytest.approx(15.0 / r["wall_s_best"])


def test_bench_review_reports_whole_processes_and_floors(tmp_path: Path) -> None:
    out = tmp_path / "review.json"
    res = teleop("bench", "review", "--repeats", "1", "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert "review_cold_s" in res.stdout  # the table
    r = json.loads(out.read_text())
    for key in ("sim_s", "review_s", "review_cold_s", "floor_startup_s", "floor_mcap_read_s"):
        assert r[key] > 0, key
    assert r["ratio"]["review_to_startup"] == pytest.approx(r["review_s"] / r["floor_startup_s"])


def test_user_errors_are_one_line_with_exit_code_2(tmp_path: Path) -> None:
    res = teleop("sim", "--set", "control.k=[1]", "--out", str(tmp_path / "x"))
    assert res.returncode == 2
    assert "k must have 2 entries" in res.stderr and "Traceback" not in res.stderr
    res = teleop("review", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "does not exist" in res.stderr
