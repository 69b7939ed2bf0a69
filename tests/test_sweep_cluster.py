"""``teleop sweep`` past one process pool: the Dask executor, seeds and their spread, the
ledger with ``--resume``, failures, and bad input.

One small grid (10 short runs: jitter sigma 0 or 10 ms, 5 seeds each) is run once with the
local executor (``reference``); the Dask run, the interrupted-and-resumed run and the
spread are all checked against it or against an independent computation (numpy, and the
Student t quantile from a printed table).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from common.bench import sweep as sweep_mod  # noqa: E402
from common.bench.executors import ExecutorError, Ledger  # noqa: E402

CLI = [sys.executable, "-m", "common.cli", "sweep"]
#: 0.8 s runs (the operator pushes from 0.1 s) over 100 ms each way.
BASE = ["--scenario", "paper-sim", "--predictor", "proposed", "--set", "duration_s=0.8",
        "--set", "operator.t_start=0.1", "--set", "link.m2s.delay_ms=100.0",
        "--set", "link.s2m.delay_ms=100.0", "--grid", "link.*.jitter.sigma_ms=0,10",
        "--seeds", "5"]
N_RUNS = 10
T_975_DOF4 = 2.7764  # Student t, 97.5 % quantile, 4 degrees of freedom (printed tables)


def _sweep(out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *BASE, *extra, "--out", str(out)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The grid run uninterrupted with the local executor, 2 processes: (folder, stdout)."""
    out = tmp_path_factory.mktemp("sweep-ref") / "ref"
    r = _sweep(out, "--jobs", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


def _rows(out: Path) -> list[dict]:
    return json.loads((out / "sweep.json").read_text())


def _ledger_lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "sweep.points.jsonl").read_text().splitlines()]


def test_seeds_spread_jitter_nonzero_constant_zero(reference: tuple[Path, str]) -> None:
    out, stdout = reference
    rows = _rows(out)
    assert len(rows) == N_RUNS
    assert [r["seed"] for r in rows] == [1, 2, 3, 4, 5] * 2  # the scenario's seed on
    summary = json.loads((out / "sweep_summary.json").read_text())
    by_sigma = {g["params"]["link.*.jitter.sigma_ms"]: g for g in summary}
    # constant delay: nothing random, every metric equal over the seeds
    const = by_sigma[0]["metrics"]
    assert const["pos_sync_err_rms"]["mean"] > 1e-4  # the arms moved
    for name, st in const.items():
        assert st["n"] == 5 and st["std"] == 0.0 and st["ci95_half"] == 0.0, name
    # jitter: the seeds differ, and the spread is numpy's over sweep.json's own values
    jit = by_sigma[10]["metrics"]
    for name in ("pos_sync_err_rms", "delay_m2s.p99", "delay_s2m.mean"):
        parts = name.split(".")
        vals = []
        for r in rows[5:]:
            v = r["metrics"]
            for p in parts:
                v = v[p]
            vals.append(v)
        vals_a = np.array(vals)
        assert np.unique(vals_a).size == 5, name
        st = jit[name]
        assert st["mean"] == pytest.approx(vals_a.mean(), rel=1e-12)
        assert st["std"] == pytest.approx(vals_a.std(ddof=1), rel=1e-9)
        assert st["std"] > 0
        half = T_975_DOF4 * vals_a.std(ddof=1) / math.sqrt(5)
        assert st["ci95_half"] == pytest.approx(half, rel=1e-4)
        assert st["ci95"] == pytest.approx([vals_a.mean() - half, vals_a.mean() + half],
                                           rel=1e-4)
    # the printed table carries the interval of the jittered point
    assert "95% CI" in stdout
    st = jit["pos_sync_err_rms"]
    assert f"[{st['ci95'][0]:.4g}, {st['ci95'][1]:.4g}]" in stdout
    # the figure has its error bars (a PNG was drawn)
    assert (out / "sweep_pos_sync_err_rms.png").stat().st_size > 10_000


def test_dask_local_cluster_gives_the_same_metrics_bit_for_bit(
        reference: tuple[Path, str], tmp_path: Path) -> None:
    out = tmp_path / "dask"
    r = _sweep(out, "--executor", "dask", "--jobs", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "local Dask cluster of 2 worker" in r.stderr
    ref_rows = _rows(reference[0])
    rows = _rows(out)
    assert [(x["params"], x["seed"]) for x in rows] == [(x["params"], x["seed"])
                                                         for x in ref_rows]
    for a, b in zip(rows, ref_rows, strict=True):
        assert json.dumps(a["metrics"]) == json.dumps(b["metrics"]), (a["params"], a["seed"])
    assert (out / "sweep.json").read_bytes() == (reference[0] / "sweep.json").read_bytes()
    workers = {e["worker"] for e in _ledger_lines(out)}
    assert len(workers) == 2  # both workers took runs


def test_resume_after_ctrl_c_runs_only_the_missing_points(reference: tuple[Path, str],
                                                          tmp_path: Path) -> None:
    out = tmp_path / "resumed"
    # started as a terminal starts a command, Ctrl-C not ignored: a suite started in the
    # background by a script inherits SIGINT ignored, as the shell arranges for `cmd &`,
    # and Python then never turns it into KeyboardInterrupt (three runs of the suite
    # under CPU hogs, started so, failed here with the sweep finishing all its points)
    proc = subprocess.Popen([*CLI, *BASE, "--jobs", "1", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_ctrl_c_as_in_a_terminal)
    ledger = out / "sweep.points.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if ledger.exists() and ledger.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err and "Traceback" not in err
    # a consistent folder: the plan, whole ledger lines, no result files yet
    lines = _ledger_lines(out)
    done = len(lines)
    assert 3 <= done < N_RUNS
    assert len({x["key"] for x in lines}) == done
    assert not (out / "sweep.json").exists()
    with ledger.open("ab") as f:  # and a line torn by a crash in the middle of writing
        f.write(b'{"key": "[\\"proposed\\", [\\"10\\"], 5]", "status": "o')
    r = _sweep(out, "--jobs", "2", "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"({done} recorded, {N_RUNS - done} to run)" in r.stderr
    lines = _ledger_lines(out)
    assert len(lines) == N_RUNS and len({x["key"] for x in lines}) == N_RUNS
    for name in ("sweep.json", "sweep.csv", "sweep_summary.json", "sweep_summary.csv"):
        assert (out / name).read_bytes() == (reference[0] / name).read_bytes(), name
    assert r.stdout == reference[1].replace(str(reference[0]), str(out))


def _ctrl_c_as_in_a_terminal() -> None:
    """In the child, before it runs: SIGINT's default action (see the resume test)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _error_lines(stderr: str) -> list[str]:
    """stderr without blank lines and PyBullet's banner."""
    return [ln for ln in stderr.splitlines() if ln.strip() and "pybullet build" not in ln]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _sweep_in_process(out: Path, extra: list[str], capsys: pytest.CaptureFixture
                      ) -> tuple[int, str]:
    """``teleop sweep`` through :func:`common.cli.main` in this process: (exit, stderr)."""
    from common.cli import main

    code = main(["sweep", *BASE, *extra, "--out", str(out)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("extra, needle", [
    (["--executor", "spark"], "--executor 'spark' does not exist; choose from local, dask"),
    (["--executor", "dask", "--address", "tcp://127.0.0.1:9", "--connect-timeout", "0.5",
      "--resume"], "--address tcp://127.0.0.1:9: could not connect to a Dask scheduler "
                   "within 0.5 s"),
    (["--executor", "dask", "--address", "127.0.0.1:8786"], "must look like tcp://HOST:PORT"),
    (["--address", "tcp://127.0.0.1:8786"], "--address needs --executor dask"),
    (["--seeds", "0"], "--seeds 0: give a count in [1, 10000]"),
    (["--resume", "--grid", "link.*.delay_ms=0,50"], "holds a different study (it differs in: "
                                                     "grid)"),
    (["--resume", "--seeds", "1,2"], "differs in: seeds"),
    ([], "already holds a study (10 point(s) recorded in sweep.points.jsonl): --resume"),
])
def test_bad_input_is_one_line_and_overwrites_nothing(reference: tuple[Path, str],
                                                      tmp_path: Path, extra: list[str],
                                                      needle: str,
                                                      capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "copy"
    shutil.copytree(reference[0], out)
    before = _digest(out)
    code, err = _sweep_in_process(out, extra, capsys)
    assert code == 2, err[-2000:]
    lines = _error_lines(err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("teleop sweep: error: ") and needle in lines[0], lines[0]
    assert _digest(out) == before


def test_bad_input_on_a_fresh_folder_writes_nothing(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "fresh"
    for extra in (["--executor", "dask", "--address", "tcp://127.0.0.1:9",
                   "--connect-timeout", "0.5"], ["--resume"]):
        code, err = _sweep_in_process(out, extra, capsys)
        assert code == 2 and len(_error_lines(err)) == 1, err
        assert not out.exists() or not any(out.iterdir()), list(out.iterdir())
    assert "holds no study to resume" in err


def test_ledger_refuses_a_different_plan_and_drops_a_torn_line(tmp_path: Path) -> None:
    led = Ledger(tmp_path, "x", {"grid": [1, 2]})
    assert led.open(resume=False) == {}
    led.append({"key": "a", "status": "ok"})
    led.append({"key": "b", "status": "failed"})
    led.append({"key": "a", "status": "ok", "v": 2})  # a later line wins
    led.close()
    with (tmp_path / "x.points.jsonl").open("ab") as f:
        f.write(b'{"key": "c", "sta')
    with pytest.raises(ExecutorError, match="differs in: grid"):
        Ledger(tmp_path, "x", {"grid": [1, 3]}).open(resume=True)
    again = Ledger(tmp_path, "x", {"grid": [1, 2]})
    entries = again.open(resume=True)
    again.close()
    assert set(entries) == {"a", "b"} and entries["a"]["v"] == 2
    assert (tmp_path / "x.points.jsonl").read_bytes().endswith(b"}\n")


# ---------------------------------------------------------------- failures and dead workers


_REAL_TASK = sweep_mod.sweep_task


def _failing_task(task: dict) -> dict:
    """Seed 2 always raises; seed 3 kills its process on the first attempt only."""
    seed = int(next(o for o in task["overrides"] if o.startswith("seed=")).split("=")[1])
    if seed == 2:
        raise RuntimeError("injected failure\nsecond line")
    marker = Path(os.environ["TELEOP_TEST_MARKER"])
    if seed == 3 and not marker.exists():
        marker.write_text("died once")
        os._exit(9)
    return _REAL_TASK(task)


def test_a_failing_run_is_retried_once_then_reported(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(sweep_mod, "sweep_task", _failing_task)
    monkeypatch.setenv("TELEOP_TEST_MARKER", str(tmp_path / "marker"))
    grid = [sweep_mod.parse_grid("link.*.delay_ms=50")]
    rows = sweep_mod.run_sweep("paper-sim", ["none"], grid, tmp_path / "out", jobs=2,
                               base_sets=["duration_s=0.3"], seeds="3", progress=False,
                               keep_runs=True)
    assert [r["seed"] for r in rows] == [1, 2, 3]  # every run is in the result
    assert rows[0]["metrics"] is not None and rows[2]["metrics"] is not None
    # two failures of its own (and a rerun if the pool broke under it meanwhile)
    assert rows[1]["metrics"] is None and rows[1]["attempts"] in (2, 3)
    assert rows[1]["error"] == "RuntimeError: injected failure second line"
    ledger = _ledger_lines(tmp_path / "out")
    assert {x["seed"]: x["status"] for x in ledger} == {1: "ok", 2: "failed", 3: "ok"}
    assert (tmp_path / "marker").exists()  # seed 3's process did die once, and reran
    # --keep-runs: the run folders of the runs that ran came back, none for the failed one
    runs = sorted(p.name for p in (tmp_path / "out" / "runs").iterdir())
    assert runs == ["0000-none-seed1", "0002-none-seed3"]
    assert (tmp_path / "out" / "runs" / runs[0] / "master.mcap").stat().st_size > 1000
    table = sweep_mod.format_sweep_table(
        json.loads((tmp_path / "out" / "sweep_summary.json").read_text()),
        ["link.*.delay_ms"], "pos_sync_err_rms")
    assert "FAILED (seed 2): RuntimeError: injected failure second line" in table
    assert (tmp_path / "out" / "sweep.csv").read_text().count("injected failure") == 1


def test_a_dask_worker_killed_mid_sweep_loses_no_point(tmp_path: Path) -> None:
    """SIGKILL the worker holding one of the two long runs, 0.1 s after it got it (the run
    needs several tenths of a second at least, so it cannot have finished): the scheduler
    reruns it elsewhere, and every run is in the ledger and sweep.json exactly once."""
    from distributed import Client, LocalCluster

    grid = [sweep_mod.parse_grid("duration_s=0.5,5.0")]  # runs 2 and 3 are the long ones
    long_runs = {2, 3}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address="127.0.0.1:0", host="127.0.0.1") as cluster, \
            Client(cluster) as client:
        killed: dict[str, object] = {}
        pids = client.run(os.getpid)

        def index(key: str) -> int:  # teleop-SESSION-DIGEST-INDEX-aN
            return int(key.split("-")[-2])

        def kill_one() -> None:
            t_end = time.monotonic() + 120
            while time.monotonic() < t_end:
                for worker, keys in client.processing().items():
                    if any(index(k) in long_runs for k in keys):
                        time.sleep(0.1)
                        keys = client.processing().get(worker, ())
                        victims = [index(k) for k in keys if index(k) in long_runs]
                        if victims:
                            os.kill(pids[worker], signal.SIGKILL)
                            killed.update(pid=pids[worker], runs=victims)
                            return
                time.sleep(0.02)

        killer = threading.Thread(target=kill_one, daemon=True)
        killer.start()
        rows = sweep_mod.run_sweep("paper-sim", ["proposed", "none"], grid,
                                   tmp_path / "out", executor="dask",
                                   address=cluster.scheduler_address, progress=False)
        killer.join(5)
    assert killed, "no worker was killed"
    assert len(rows) == 4 and all(r["metrics"] is not None for r in rows)
    assert [r["params"]["duration_s"] for r in rows] == [0.5, 0.5, 5.0, 5.0]
    ledger = _ledger_lines(tmp_path / "out")
    assert len(ledger) == 4 and len({x["key"] for x in ledger}) == 4
    runs = sweep_mod.plan("paper-sim", ["proposed", "none"], grid, [])
    where = {x["key"]: x["worker"] for x in ledger}
    for i in killed["runs"]:  # the lost runs ran in another process
        assert not where[runs[i].key].endswith(f":{killed['pid']}"), (i, where)


def test_a_task_carries_the_files_its_scenario_names(tmp_path: Path) -> None:
    """delay-spike names its trace relative to itself: the task carries the file, and the
    scenario loaded where the task runs is the bundled one with the path moved."""
    from common.bench.executors import ScenarioSource
    from common.scenario import SCENARIO_DIR, load_scenario

    src = ScenarioSource.read("delay-spike")
    assert [name for name, _ in src.attachments] == ["delay-spike.csv"]
    path = src.materialize(tmp_path / "worker")
    here, there = load_scenario("delay-spike"), load_scenario(str(path))
    for d in ("m2s", "s2m"):
        moved = Path(there.link[d]["trace"]["path"])
        assert moved.parent == tmp_path / "worker"
        assert moved.read_bytes() == (SCENARIO_DIR / "delay-spike.csv").read_bytes()
        assert {**there.link[d], "trace": None} == {**here.link[d], "trace": None}
    assert there.name == here.name and there.duration_s == here.duration_s
    assert ScenarioSource.read(str(path)).sha256() == src.sha256()
