"""A lock-step log writer process, started by
:class:`common.logs.lockstep_log.LockstepLogSink`:
``python -m common.logs.lockstep_writer CMD_FD BACK_FD RING_FD RING_BYTES INDEX``
(see :func:`common.logs.lockstep_log.serve`).
"""

from __future__ import annotations

import sys

from common.logs.lockstep_log import serve

if __name__ == "__main__":
    serve(*(int(arg) for arg in sys.argv[1:6]))
