"""The compiled hot path: which modules the install compiles, and whether they are used.

The lock-step engine and the real-time loops spend their time in the pure Python of the
control layer, the two sides and their arms, and (lock-step) the log sink. ``pip
install`` compiles the modules of :data:`MODULES` with mypyc (the same source, as C
extension modules beside it; ``setup.py``) when a C compiler is available, and installs
the pure-Python sources alone otherwise. The compiled modules do the same
floating-point operations in the same order (C doubles, and ``-ffp-contract=off`` so that
no multiply and add are fused into one rounding); ``tests/test_compiled.py`` compares a
lock-step run of both builds bit for bit.

A compiled module is used only while it matches its source. The build writes the
SHA-256 of every source it compiled into :data:`MANIFEST` beside them, and importing
``common`` checks it (:func:`select_build`, ~0.3 ms). If a source has changed since (a
researcher editing the controller), or ``TELEOP_PURE_PYTHON=1`` is set, every module of
the group is imported from its source instead, with one line on stderr when it is
because of an edit. The group is all or nothing because compiled modules call each
other directly, not through the import system.

The real-time programs (master, slave, relay) run their sources unless
``TELEOP_PURE_PYTHON=0``: in the ``teleop up`` runs of paper-sim of the round that added
the compiled build, 9 of 22 with compiled programs were invalid (a stall of 43-216 ms of
every process at once), against 1 of 15 from the sources, and their loop and transport
figures gained nothing measurable. The lock-step engine, where the compiled build is
measured exact and about twice as fast, uses it.

This module imports only the standard library: ``setup.py`` loads it on its own.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

#: the modules compiled into one extension group: those a lock-step tick runs through
MODULES = (
    "common.control.limits",
    "common.control.safety",
    "common.control.guard",
    "common.control.playout",
    "common.control.peer_input",
    "common.control.adaptive",
    "common.control.slotine_li",
    "common.control.adaptive_model",
    "common.control.generator",
    "common.control.predictors.base",
    "common.control.predictors.proposed",
    "common.control.predictors.conventional",
    "common.control.predictors.none",
    "common.control.node",
    "common.control.schemes.paper",
    "common.world.operators",
    "common.world.environments",
    "common.world.sim_arm",
    "common.world.side",
    "common.net.lockstep_channel",
    "common.logs.topics",
    "common.logs.foxglove_log",
    "common.logs.lockstep_log",
    "common.lockstep",
    "master_app.side",
    "slave_app.side",
)
#: the extension group's name (its shared library is ``common/hot_path__mypyc*.so``)
GROUP = "common.hot_path"
#: the build's record of what it compiled: ``{"modules": {name: sha256 of its source}}``
MANIFEST = "hot_path.json"
#: 1: run the pure-Python sources although a compiled build is installed; 0: run the
#: compiled build in the real-time programs too (unset: only outside them)
PURE_ENV = "TELEOP_PURE_PYTHON"
#: the real-time programs, which run their sources unless PURE_ENV is 0: as ``python -m``
#: modules (how ``teleop up`` starts them) and as ``teleop`` commands
REALTIME_MODULES = ("master_app", "slave_app", "netem")
REALTIME_COMMANDS = ("master", "slave", "relay")
_WARNED_ENV = "TELEOP_STALE_BUILD_WARNED"  # one warning per run, not one per process

ROOT = Path(__file__).resolve().parent.parent  # the directory holding common/, master_app/
PACKAGES = ("common", "master_app", "slave_app")  # where compiled modules live


def tree_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child process that runs this tree: ``base`` (default: this
    process's environment) with the tree's directory first on ``PYTHONPATH``, whatever the
    child's working directory (a copy of the tree runs its own modules and build)."""
    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), env.get("PYTHONPATH"))))
    return env


def source_path(module: str, root: Path = ROOT) -> Path:
    """The ``.py`` file of ``module`` under ``root``."""
    return root.joinpath(*module.split(".")).with_suffix(".py")


def source_hashes(modules: Sequence[str] = MODULES, root: Path = ROOT) -> dict[str, str]:
    """SHA-256 of each module's source, by module name (what the build records)."""
    return {m: _sha256(source_path(m, root)) for m in modules}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def orphan_extensions(root: Path = ROOT) -> list[Path]:
    """Extension modules in the packages that are not of the group (:data:`MODULES` and
    its library): left by an earlier build whose list was longer. Python would import one
    instead of its source, so the build deletes them (``setup.py``)."""
    ours = {*MODULES, GROUP + "__mypyc"}
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*")):
            suffix = next((s for s in importlib.machinery.EXTENSION_SUFFIXES
                           if path.name.endswith(s)), None)
            if suffix is None:
                continue
            parts = path.relative_to(root).parts
            name = ".".join((*parts[:-1], path.name[:-len(suffix)]))
            if name not in ours:
                found.append(path)
    return found


def is_realtime_program(argv: Sequence[str]) -> bool:
    """Whether the command line ``argv`` (``sys.orig_argv``) starts a real-time program."""
    for i, word in enumerate(argv[:-1]):
        if word == "-m" and argv[i + 1] in REALTIME_MODULES:
            return True
        if Path(word).name == "teleop":
            return argv[i + 1] in REALTIME_COMMANDS
    return False


def _group_library(directory: Path) -> Path | None:
    stem = GROUP.rsplit(".", 1)[-1] + "__mypyc"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        if (directory / (stem + suffix)).exists():
            return directory / (stem + suffix)
    return None


class _SourceFirst:
    """A meta-path finder that imports the group's modules from their ``.py`` files."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MODULES:
            return None
        return importlib.util.spec_from_file_location(fullname, source_path(fullname))


_build = "python"  # what select_build decided: "compiled" or "python"
_reason = "no compiled build installed"


def _decide(here: Path) -> tuple[str, str, bool]:
    """(build, reason, whether a source changed since the build) with a compiled build
    installed in ``here``."""
    wanted = os.environ.get(PURE_ENV, "")
    if wanted not in ("", "0"):
        return "python", f"{PURE_ENV} is set", False
    if wanted == "" and is_realtime_program(getattr(sys, "orig_argv", sys.argv)):
        return "python", f"a real-time program ({PURE_ENV}=0 runs it compiled)", False
    try:
        recorded = json.loads((here / MANIFEST).read_text())["modules"]
    except (OSError, ValueError, KeyError, TypeError):
        recorded = None
    if not isinstance(recorded, dict) or set(recorded) != set(MODULES):
        return "python", f"common/{MANIFEST} missing or not of this build", False
    changed = [m for m in MODULES if recorded[m] != _digest(source_path(m))]
    if not changed:
        return "compiled", "mypyc build matches its sources", False
    path = source_path(changed[0])
    what = "changed since the build" if path.exists() else "missing (deleted since the build)"
    return "python", f"{path.relative_to(ROOT)} {what}", True


def _digest(path: Path) -> str | None:
    """SHA-256 of a file, None if it cannot be read (a deleted source)."""
    try:
        return _sha256(path)
    except OSError:
        return None


def select_build() -> str:
    """Decide once per process whether the compiled group is used; return the decision.

    Compiled when the group library and the manifest are there and every source still
    has the hash the build recorded; otherwise the sources are imported (see the module
    doc), which is also what happens with no compiled build at all."""
    global _build, _reason
    here = ROOT / "common"
    if _group_library(here) is None:
        _build, _reason = "python", "no compiled build installed"
        return _build
    _build, _reason, stale = _decide(here)
    if _build == "compiled":
        return _build
    if stale and not os.environ.get(_WARNED_ENV):
        os.environ[_WARNED_ENV] = "1"  # the programs a launcher starts inherit it
        print(f"teleop: running the pure-Python sources ({_reason}); reinstall "
              "(pip install -e .) to compile them again", file=sys.stderr)
    if not any(isinstance(f, _SourceFirst) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourceFirst())
    return _build


def build_info() -> dict[str, str]:
    """``{"build": "compiled" | "python", "build_reason": ...}`` (benchmarks report it)."""
    return {"build": _build, "build_reason": _reason}
