"""The compiled hot path (common.compiled): the same numbers as the sources, never stale."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common import compiled

REPO = Path(__file__).resolve().parent.parent

needs_compiled = pytest.mark.skipif(
    compiled.build_info()["build"] != "compiled",
    reason=f"no compiled build in use ({compiled.build_info()['build_reason']})")


def _run(code: str, env_extra: dict[str, str], cwd: Path = REPO,
         pythonpath: Path | None = None, args: tuple[str, ...] = ()
         ) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items()
           if k not in (compiled.PURE_ENV, "TELEOP_STALE_BUILD_WARNED")}
    env.update(env_extra)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, text=True,
                          capture_output=True, timeout=300)


_LOCKSTEP = """
import json, sys
from pathlib import Path
from common import compiled
from common.lockstep import run_lockstep
from common.scenario import load_scenario
import common.control.node as node
sc = load_scenario(sys.argv[2])
run_lockstep(sc, "proposed", Path(sys.argv[1]))
print(json.dumps({**compiled.build_info(), "node_file": node.__file__, "ticks": sc.n_ticks}))
"""


@needs_compiled
@pytest.mark.parametrize("scenario", ["paper-sim", "panda-free"])
def test_compiled_and_pure_builds_log_the_same_numbers_bit_for_bit(tmp_path: Path,
                                                                   scenario: str) -> None:
    """paper-sim (15 s, the planar closed form) and panda-free (10 s, the Pinocchio
    regressor and the n-joint controller) in lock-step, once compiled and once from the
    sources: every value of every high-rate topic of both logs is identical (not merely
    close)."""
    from common.logs.mcap_read import read_mcap

    builds = {}
    for name, env in (("compiled", {}), ("python", {compiled.PURE_ENV: "1"})):
        out = tmp_path / name
        proc = _run(_LOCKSTEP, env, args=(str(out), scenario))
        assert proc.returncode == 0, proc.stderr
        builds[name] = json.loads(proc.stdout.strip().splitlines()[-1])
        assert builds[name]["build"] == name
    assert builds["compiled"]["node_file"].endswith(".so")
    assert builds["python"]["node_file"].endswith("node.py")
    for role in ("master", "slave"):
        logs = {name: read_mcap(tmp_path / name / f"{role}.mcap").topics for name in builds}
        assert logs["compiled"].keys() == logs["python"].keys()
        for topic in (f"/{role}/{t}" for t in ("state", "generator", "prediction")):
            a, b = logs["compiled"][topic], logs["python"][topic]
            assert len(a) == builds["compiled"]["ticks"], topic
            differ = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
            assert not differ, f"{topic}: {len(differ)} messages differ, first {a[differ[0]]}"


def _copy_tree(dst: Path) -> None:
    """The three packages with their compiled modules and manifest, as installed here."""
    for package in ("common", "master_app", "slave_app"):
        shutil.copytree(REPO / package, dst / package,
                        ignore=shutil.ignore_patterns("__pycache__"))


_WHICH = """
import json
from common import compiled
import common.control.node as node, master_app.side as side
print(json.dumps({**compiled.build_info(), "node": node.__file__, "side": side.__file__}))
"""


@needs_compiled
def test_an_edited_source_is_run_from_source_and_says_so(tmp_path: Path) -> None:
    """A copy of the installed tree: as installed it runs compiled; after one source is
    edited every module of the group comes from its source, with one warning line."""
    _copy_tree(tmp_path)
    proc = _run(_WHICH, {}, cwd=tmp_path, pythonpath=tmp_path)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["build"] == "compiled" and info["node"].endswith(".so"), info
    assert info["node"].startswith(str(tmp_path))  # the copy, not the install

    generator = tmp_path / "common" / "control" / "generator.py"
    original = generator.read_text()
    generator.write_text(original + "\n# a researcher's edit\n")
    proc = _run(_WHICH, {}, cwd=tmp_path, pythonpath=tmp_path)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["build"] == "python", info
    assert info["node"].endswith("node.py") and info["side"].endswith("side.py")
    assert "common/control/generator.py changed since the build" in info["build_reason"]
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("teleop:")]
    assert len(warnings) == 1 and "pure-Python sources" in warnings[0], proc.stderr

    # a source deleted since the build (a partial copy): importing the rest still works
    generator.write_text(original)
    (tmp_path / "common" / "logs" / "lockstep_log.py").unlink()
    proc = _run(_WHICH, {}, cwd=tmp_path, pythonpath=tmp_path)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["build"] == "python" and "lockstep_log.py missing" in info["build_reason"]

    (tmp_path / "common" / compiled.MANIFEST).unlink()  # a partial or foreign build
    info = json.loads(_run(_WHICH, {}, cwd=tmp_path, pythonpath=tmp_path).stdout)
    assert info["build"] == "python" and "missing" in info["build_reason"]


def test_the_manifest_lists_exactly_the_compiled_modules() -> None:
    """Every module of the group exists as a source; with a compiled build installed,
    each has its extension module beside it and the manifest names them all."""
    for module in compiled.MODULES:
        assert compiled.source_path(module).is_file(), module
    if compiled.build_info()["build"] != "compiled":
        pytest.skip(f"no compiled build in use ({compiled.build_info()['build_reason']})")
    recorded = json.loads((REPO / "common" / compiled.MANIFEST).read_text())["modules"]
    assert set(recorded) == set(compiled.MODULES)
    assert recorded == compiled.source_hashes()
    for module in compiled.MODULES:
        src = compiled.source_path(module)
        assert list(src.parent.glob(src.stem + ".*.so")), f"{module} has no extension"


def test_extensions_left_by_an_earlier_build_are_found(tmp_path: Path) -> None:
    """An extension module of a module no longer in the group would be imported instead
    of its source; the build removes what ``orphan_extensions`` lists, and only that."""
    import importlib.machinery

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    keep = [compiled.source_path(m, tmp_path).with_suffix(suffix) for m in compiled.MODULES[:3]]
    keep.append(tmp_path / "common" / (compiled.GROUP.split(".")[-1] + "__mypyc" + suffix))
    orphans = [tmp_path / "common" / "logs" / ("mcap_log" + suffix),
               tmp_path / "slave_app" / ("program" + suffix)]
    for path in [*keep, *orphans, tmp_path / "common" / "logs" / "mcap_log.py"]:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
    assert compiled.orphan_extensions(tmp_path) == sorted(orphans)


@pytest.mark.parametrize(("argv", "realtime"), [
    (["/venv/bin/python", "-m", "master_app", "--t0-ns", "1"], True),
    (["python3", "-m", "slave_app"], True),
    (["python3", "-m", "netem", "--listen", "tcp/127.0.0.1:7447"], True),
    (["/venv/bin/python", "/venv/bin/teleop", "master", "--scenario", "paper-sim"], True),
    (["/venv/bin/python", "/venv/bin/teleop", "relay"], True),
    (["/venv/bin/python", "/venv/bin/teleop", "up", "--scenario", "paper-sim"], False),
    (["/venv/bin/python", "/venv/bin/teleop", "sim", "--scenario", "paper-sim"], False),
    (["python3", "-m", "pytest", "-q"], False),
    (["python3", "-c", "import common"], False),
])
def test_the_real_time_programs_are_told_from_their_command_line(argv: list[str],
                                                                  realtime: bool) -> None:
    """The real-time programs (as ``teleop up`` starts them, and as ``teleop`` commands)
    run their sources by default; the lock-step engine, the launcher and the tests not."""
    assert compiled.is_realtime_program(argv) is realtime
