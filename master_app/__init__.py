"""The master program: the operator's side of the teleoperator.

- :mod:`master_app.side`: :class:`~master_app.side.MasterSide`, the master arm driven by
  the operator model (tau_op of eq. 1); the lock-step engine uses it too;
- :mod:`master_app.program`: the real-time program (``teleop master``,
  ``python -m master_app``).
"""

import common  # noqa: F401,E402 -- selects the build of the hot path before .side loads
