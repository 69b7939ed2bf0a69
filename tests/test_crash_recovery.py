"""Logs that survive: SIGKILL, SIGTERM and Ctrl-C of a program logging with McapLog, cut
files, missing files, foreign MCAP files and wrong folders."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import STARTED_GROUPS
from mcap.writer import Writer

from common.logs.mcap_read import McapReadError, read_mcap

FAKE = Path(__file__).parent / "fake_logging_program.py"
CLI = [sys.executable, "-m", "common.cli"]


def _teleop(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)


def _start(out: Path, *flags: str, duration: float = 30.0
           ) -> tuple[subprocess.Popen[str], float]:
    """Start the fake program in its own session; return it and its start time."""
    proc = subprocess.Popen([sys.executable, str(FAKE), str(out), str(duration), "--realtime",
                             *flags], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    STARTED_GROUPS.append(proc.pid)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("START "), line
    return proc, float(line.split()[1])


def _flushed(path: Path) -> bool:
    """True once a reader recovers messages from the file being written."""
    try:
        return read_mcap(path).recovered_messages > 0
    except McapReadError:  # not written yet (its writer process may still be starting)
        return False


def _run_until(proc: subprocess.Popen[str], start: float, seconds: float) -> float:
    """Let the program log for ``seconds`` and until both logs hold flushed messages (a
    saturated machine can take seconds to start the writer processes); return its run
    time when we stop waiting."""
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    logs = [Path(proc.args[2]) / f"{role}.mcap" for role in ("master", "slave")]
    while time.monotonic() - start < seconds or not all(_flushed(p) for p in logs):
        assert time.monotonic() < deadline, "the program's logs were never flushed"
        proc.stdout.readline()
        assert proc.poll() is None
    return time.monotonic() - start


def _wait_complete(path: Path, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and read_mcap(path).complete:
            return
        time.sleep(0.1)


def test_sigkill_of_program_and_writer_keeps_completed_chunks(tmp_path: Path) -> None:
    proc, start = _start(tmp_path)
    _run_until(proc, start, 2.5)
    os.killpg(proc.pid, signal.SIGKILL)  # the program and its writer processes
    killed_at = time.monotonic() - start
    proc.wait(10)
    for role in ("master", "slave"):
        c = read_mcap(tmp_path / f"{role}.mcap")
        assert not c.complete
        assert "truncated" in c.note and "recovered" in c.note
        t_last = c.topics[f"/{role}/state"][-1][1]["t"]
        assert t_last >= killed_at - 1.0, (t_last, killed_at)
        ts = [m[1]["t"] for m in c.topics[f"/{role}/state"]]
        assert ts[0] == 0.0 and len(ts) == round(ts[-1] / 0.001) + 1  # no gaps
    r = _teleop("review", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout)
    assert metrics["window"][1] >= killed_at - 1.0
    notes = " ".join(metrics["notes"])
    assert "master.mcap: truncated file: recovered" in notes
    assert "slave.mcap: truncated file: recovered" in notes


def test_sigkill_of_program_only_leaves_complete_file(tmp_path: Path) -> None:
    proc, start = _start(tmp_path)
    _run_until(proc, start, 1.5)
    os.kill(proc.pid, signal.SIGKILL)  # the writer child sees its parent die
    killed_at = time.monotonic() - start
    proc.wait(10)
    for role in ("master", "slave"):
        _wait_complete(tmp_path / f"{role}.mcap")
        c = read_mcap(tmp_path / f"{role}.mcap")
        assert c.complete, c.note
        assert c.topics[f"/{role}/state"][-1][1]["t"] >= killed_at - 0.5


@pytest.mark.parametrize(("sig", "flags"), [
    (signal.SIGTERM, ("--handle-term",)),  # a program that handles SIGTERM
    (signal.SIGTERM, ()),                  # default action: the writer finishes the file
    (signal.SIGINT, ()),                   # Ctrl-C: KeyboardInterrupt closes the logs
])
def test_term_and_ctrl_c_leave_complete_indexed_files(tmp_path: Path, sig: int,
                                                      flags: tuple[str, ...]) -> None:
    proc, start = _start(tmp_path, *flags)
    _run_until(proc, start, 1.2)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # Ctrl-C reaches the whole process group
    else:
        os.kill(proc.pid, sig)
    stopped_at = time.monotonic() - start
    proc.wait(60)  # closing takes ~0.1 s; a saturated machine can starve it for seconds
    for role in ("master", "slave"):
        path = tmp_path / f"{role}.mcap"
        _wait_complete(path)
        c = read_mcap(path)
        assert c.complete, c.note
        assert c.note.startswith("complete file")
        assert c.topics[f"/{role}/state"][-1][1]["t"] >= stopped_at - 0.5
    r = _teleop("review", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    assert "truncated" not in r.stdout


def _copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in ("master.mcap", "slave.mcap"):
        shutil.copy(src / f, dst / f)
    return dst


def test_truncated_slave_log_reviews_the_overlap(paper_runs: dict[str, Path],
                                                 tmp_path: Path) -> None:
    run = _copy_run(paper_runs["proposed"], tmp_path / "cut")
    slave = run / "slave.mcap"
    size = slave.stat().st_size
    with open(slave, "r+b") as f:
        f.truncate(int(size * 0.5))
    r = _teleop("review", str(run), "--json")
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    end = m["window"][1]
    assert 2.0 < end < 14.0
    notes = " ".join(m["notes"])
    assert "slave.mcap: truncated file: recovered" in notes
    assert "master.mcap: complete file" in notes
    assert "the time range both logs cover" in notes
    assert m["samples"] == round(end / 0.001) + 1


def test_slave_log_cut_before_first_chunk(paper_runs: dict[str, Path], tmp_path: Path) -> None:
    run = _copy_run(paper_runs["proposed"], tmp_path / "cut0")
    with open(run / "slave.mcap", "r+b") as f:
        f.truncate(200)
    r = _teleop("review", str(run))
    assert r.returncode == 2
    assert "slave.mcap" in r.stderr and "first complete chunk" in r.stderr
    assert "Traceback" not in r.stderr


def test_missing_slave_log_is_named(paper_runs: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "half"
    run.mkdir()
    shutil.copy(paper_runs["proposed"] / "master.mcap", run / "master.mcap")
    r = _teleop("review", str(run))
    assert r.returncode == 2
    assert "has no slave.mcap" in r.stderr
    assert "Traceback" not in r.stderr


def _foreign_mcap(path: Path, encoding: str = "json") -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-tool")
        sid = w.register_schema("geometry.Point", "jsonschema" if encoding == "json"
                                else "protobuf", b"{}" if encoding == "json" else b"\x00")
        cid = w.register_channel("/camera/points", encoding, sid)
        for i in range(10):
            w.add_message(cid, log_time=i, publish_time=i, data=b'{"x": 1}')
        w.finish()


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_foreign_mcap_fails_clearly(tmp_path: Path, encoding: str) -> None:
    _foreign_mcap(tmp_path / "master.mcap", encoding)
    _foreign_mcap(tmp_path / "slave.mcap", encoding)
    r = _teleop("review", str(tmp_path))
    assert r.returncode == 2, r.stderr
    assert "master.mcap" in r.stderr
    assert "Traceback" not in r.stderr
    if encoding == "json":
        assert "/camera/points" in r.stderr and "written by this testbed" in r.stderr
    # the MCAP file itself instead of the run folder
    r = _teleop("review", str(tmp_path / "master.mcap"))
    assert r.returncode == 2 and "run folder" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("case", ["empty", "missing", "not-mcap"])
def test_wrong_folder_fails_clearly(tmp_path: Path, case: str) -> None:
    folder = tmp_path / "run"
    if case != "missing":
        folder.mkdir()
    if case == "not-mcap":
        (folder / "master.mcap").write_text("hello\n")
        (folder / "slave.mcap").write_text("hello\n")
    r = _teleop("review", str(folder), "--plots")
    assert r.returncode == 2
    assert r.stderr.startswith("teleop review: error:")
    assert "Traceback" not in r.stderr
    expect = {"empty": "has no master.mcap", "missing": "does not exist",
              "not-mcap": "is not an MCAP file"}[case]
    assert expect in r.stderr
    r = _teleop("compare", str(folder))
    assert r.returncode == 2 and "Traceback" not in r.stderr
