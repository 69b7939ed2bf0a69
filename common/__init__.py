"""The testbed's shared layers; importing the package selects the build of its hot path
(compiled or pure-Python sources, :mod:`common.compiled`) before any of it loads."""

from common.compiled import select_build as _select_build

_select_build()
