"""What ``teleop sim`` and ``teleop up`` print at the end, and what every program does not
print: the short summary (``common.review.summary``), PyBullet's import banner filtered
(``common.world.quiet_pybullet``), one ``--scenario``/``--set`` declaration everywhere."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from common.review.report import review
from common.review.summary import format_summary, paper_bounds
from common.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
BANNER = "pybullet build time"


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)


def test_pybullet_prints_its_banner_and_the_project_import_does_not() -> None:
    bare = _python("import pybullet")
    if BANNER not in bare.stderr + bare.stdout:
        pytest.skip("this PyBullet build prints no banner: nothing to filter")
    quiet = _python("import common.world.sim_arm, common.world.wall\nprint('after')")
    assert quiet.returncode == 0, quiet.stderr
    assert BANNER not in quiet.stderr + quiet.stdout
    assert quiet.stdout == "after\n"


def test_only_the_banner_line_is_dropped_and_c_buffered_output_still_arrives() -> None:
    """Other lines printed inside the filter (by Python, by C's buffered printf into a
    pipe, straight to the descriptor) come out, in order; after it nothing is filtered."""
    res = _python("""
        import ctypes, os, sys
        from common.world.quiet_pybullet import dropping_lines
        libc = ctypes.CDLL(None)
        with dropping_lines(1, b"pybullet build time:"):
            libc.printf(b"pybullet build time: today\\nfrom C\\n")
            print("from Python", flush=True)
            os.write(1, b"pybullet build time: again\\nraw\\n")
        with dropping_lines(2, b"pybullet build time:"):
            os.write(2, b"a real warning\\npybullet build time: x\\n")
        try:
            with dropping_lines(2, b"pybullet build time:"):
                os.write(2, b"pybullet build time: y\\nwhy it failed\\n")
                raise ImportError("no such module")
        except ImportError:
            pass
        print("pybullet build time: after the block is not filtered")
    """)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["from C", "from Python", "raw",
                                       "pybullet build time: after the block is not filtered"]
    assert res.stderr == "a real warning\nwhy it failed\n"  # also from a failed import


@pytest.fixture(scope="module")
def proposed_metrics(paper_runs: dict[str, Path]) -> dict:
    return review(paper_runs["proposed"])


def test_the_summary_is_short_and_shows_the_paper_metrics_against_their_bounds(
        proposed_metrics: dict, paper_runs: dict[str, Path]) -> None:
    run_dir = paper_runs["proposed"]
    text = format_summary(proposed_metrics, run_dir, ["master.mcap", "slave.mcap"],
                          paper_bounds(load_scenario("paper-sim")))
    lines = text.splitlines()
    assert len(lines) <= 25
    assert lines[0] == "run VALID"
    rows = {ln.split()[0]: ln.split() for ln in lines if ln.startswith("  ")}
    # the bounds of Lemma 2 / 3 for paper-sim (0.1146, 0.0874, 0.3043: the values
    # `teleop bounds` prints), each with the run's own value and the verdict
    for key, bound in (("pred_err_md_max", 0.1146), ("pos_sync_err_max", 0.0874),
                       ("vel_sync_err_max", 0.3043)):
        row = rows[key]
        assert float(row[1]) == pytest.approx(proposed_metrics[key], rel=1e-3)
        assert float(row[3]) == pytest.approx(bound, abs=1e-4)
        assert row[-1] == "within"
    assert "m2s 0.5 / 0.5 / 0.5 s" in text  # the lock-step channel's constant 0.5 s
    assert str(run_dir / "master.mcap") in text and str(run_dir / "metrics.json") in text
    assert "cpu [" not in text  # a lock-step run has no CPU figures of programs
    # a real-time run's: each program's ms of CPU per s, and all of them in cores
    cpu = {"master": 512.4, "slave": 498.6, "relay": 301.0, "log_writers": 88.0,
           "total": 1400.0}
    text = format_summary({**proposed_metrics, "realtime": {"cpu_ms_per_s": cpu}}, run_dir,
                          ["master.mcap"], None)
    line = next(ln for ln in text.splitlines() if ln.startswith("cpu ["))
    assert line == ("cpu [ms per s of run]: master 512, slave 499, relay 301, log writers 88;"
                    " all 1400 (1.40 cores)")


def test_the_summary_says_what_failed(proposed_metrics: dict, tmp_path: Path) -> None:
    bad = dict(proposed_metrics, pos_sync_err_max=0.2,
               run={**proposed_metrics["run"], "valid": False,
                    "invalid_reasons": ["master: 1.2% ticks missed", "slave lost its peer"]})
    text = format_summary(bad, tmp_path, ["master.mcap"],
                          paper_bounds(load_scenario("paper-sim")))
    assert text.splitlines()[0] == ("run NOT VALID: master: 1.2% ticks missed; "
                                    "slave lost its peer")
    row = next(ln for ln in text.splitlines() if ln.split()[:1] == ["pos_sync_err_max"])
    assert row.split()[-1] == "ABOVE"
    # a classic scheme has no bounds of the paper: its sync error and energy figure
    wave = {k: v for k, v in proposed_metrics.items() if not k.startswith("pred_err")}
    wave["wave_channel_energy_min"] = -0.5
    text = format_summary(wave, tmp_path, ["master.mcap"], None)
    assert "bound" not in text and "wave_channel_energy_min" in text


def test_every_command_that_loads_a_scenario_declares_scenario_and_set_alike() -> None:
    from common.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    found = []
    for name, p in sub.choices.items():
        opts = {o: a for a in p._actions for o in a.option_strings}
        if "--set" not in opts:
            continue
        found.append(name)
        args = p.parse_args(["--set", "a=1", "--set", "b.c=[2]"]
                            + (["--out", "x"] if name == "sweep" else []))
        assert args.set == ["a=1", "b.c=[2]"], name
        if name == "schemes":  # runs several scenarios (--scenarios); its --scenario is the
            continue           # delay sweep's, paper-contact, and its --set applies to all
        assert args.scenario == "paper-sim", name
        assert opts["--scenario"].help.startswith("bundled scenario name or TOML file"), name
    assert set(found) >= {"sim", "bounds", "sweep", "up", "relay", "master", "slave"}


def test_a_zero_bound_above_says_why_only_where_the_delay_varied(
        proposed_metrics: dict, tmp_path: Path) -> None:
    """Lemma 2's (21) bounds the slave's prediction error by 0 in free space for a
    constant delay of whole ticks. On the wire the delay varies, and the line reads ABOVE
    for a correct run: the summary then says why, with the run's own spread; at the
    lock-step channel's constant delay an error above 0 is a fault and gets no excuse."""
    bounds = paper_bounds(load_scenario("paper-sim"))
    assert bounds["pred_err_sd"] == 0.0
    above = dict(proposed_metrics, pred_err_sd_max=2e-4)

    def note(metrics: dict) -> list[str]:
        lines = format_summary(metrics, tmp_path, ["master.mcap"], bounds).splitlines()
        at = next(i for i, ln in enumerate(lines) if ln.split()[:1] == ["pred_err_sd_max"])
        assert lines[at].split()[-1] == "ABOVE"
        return [ln for ln in lines[at + 1:at + 2] if ln.startswith("    (")]

    assert note(above) == []  # lock-step, 0.5 s each way exactly
    wire = dict(above, delay_m2s={"n": 100, "p50": 0.5005, "p99": 0.5017, "max": 0.5157},
                delay_s2m={"n": 100, "p50": 0.5005, "p99": 0.5018, "max": 0.5006})
    (line,) = note(wire)
    assert "rose up to 15.2 ms above its median" in line and "clocks" not in line
    clocked = dict(above, delay_meas_err={"m2s": {"p99": 3e-5}})
    (line,) = note(clocked)
    assert "clocks drift" in line and "rose" not in line
    # a contact: the bound's premise tau_env = 0 failed, whatever the delay did
    touched = dict(wire, contact={"tau_env_max": 2.3})
    assert note(touched) == []
    assert note(dict(wire, contact={"tau_env_max": 0.0}))  # a wall never reached
    # a spread within half a tick is not a varied delay
    tight = dict(above, delay_m2s={"n": 100, "p50": 0.5, "p99": 0.5, "max": 0.5004})
    assert note(tight) == []
