"""Build script. The package metadata is in ``pyproject.toml``; this compiles the hot path.

The modules of :data:`common.compiled.MODULES` are compiled with mypyc into one extension
group when mypyc (a build requirement) and a C compiler are available. Every extension is
optional: if compiling fails, the install goes on with the pure-Python sources, which is
also what ``TELEOP_PURE_PYTHON=1 pip install ...`` asks for. The C compiler may not fuse a
multiply and an add (``-ffp-contract=off``): the compiled arithmetic is then the sources'
to the last bit on every CPU, not only on those without FMA instructions. After a
complete build the manifest of the compiled sources is written beside them (see
:mod:`common.compiled`).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent


def _compiled_module():
    """``common/compiled.py`` on its own (importing ``common`` would select a build)."""
    path = ROOT / "common" / "compiled.py"
    spec = importlib.util.spec_from_file_location("_teleop_compiled", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and annotations look the module up
    spec.loader.exec_module(module)
    return module


compiled = _compiled_module()


def extensions() -> list:
    if os.environ.get(compiled.PURE_ENV, "") not in ("", "0"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        print("teleop build: mypyc not available; installing the pure-Python sources")
        return []
    paths = [str(compiled.source_path(m, Path("."))) for m in compiled.MODULES]
    try:
        exts = mypycify([*paths, "--ignore-missing-imports", "--follow-imports=silent"],
                        group_name=compiled.GROUP, opt_level="3")
    except (Exception, SystemExit) as exc:  # type errors or a mypyc failure
        print(f"teleop build: mypyc failed ({exc}); installing the pure-Python sources")
        return []
    for ext in exts:
        ext.optional = True
        if os.name == "posix":  # gcc, clang: no fused multiply-add, on any CPU
            ext.extra_compile_args = [*(ext.extra_compile_args or []), "-ffp-contract=off"]
    return exts


class BuildExtWithManifest(build_ext):
    """build_ext that records what it compiled, only when all of the group was built."""

    def run(self) -> None:
        self._built: set[str] = set()
        super().run()
        if not self.extensions:
            return
        lib_dir = Path(self.get_ext_fullpath(compiled.GROUP + "__mypyc")).parent
        root = lib_dir.parent  # the source tree (editable install) or the build's copy
        for path in compiled.orphan_extensions(root):
            print(f"teleop build: removing {path.relative_to(root)}, not of this build")
            path.unlink()
        manifest = lib_dir / compiled.MANIFEST
        if self._built >= {ext.name for ext in self.extensions}:
            manifest.write_text(json.dumps({"modules": compiled.source_hashes(root=ROOT)},
                                           indent=1) + "\n")
        elif manifest.exists():
            manifest.unlink()  # a partial build is never used

    def build_extension(self, ext) -> None:
        super().build_extension(ext)
        self._built.add(ext.name)


setup(ext_modules=extensions(), cmdclass={"build_ext": BuildExtWithManifest})
