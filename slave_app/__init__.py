"""The slave program: the remote side of the teleoperator.

- :mod:`slave_app.side`: :class:`~slave_app.side.SlaveSide`, the slave arm in its
  environment, which it measures as tau_env (eq. 2); the lock-step engine uses it too;
- :mod:`slave_app.program`: the real-time program (``teleop slave``,
  ``python -m slave_app``).
"""

import common  # noqa: F401,E402 -- selects the build of the hot path before .side loads
