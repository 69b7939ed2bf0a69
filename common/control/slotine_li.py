"""The Slotine-Li regressor of a Pinocchio model in two calls: the controller's hot path.

:class:`TwoCallRegressor` is the list form of
:meth:`common.control.urdf_model.UrdfArmModel.regressor_array`:

    Y_SL(a, qd, v, q) = 2 Y(q, s (qd + v), a / 2) - Y(q, (qd - v) / 2, 0),  s = sqrt(2) / 4,

Y Pinocchio's inverse-dynamics regressor (``computeJointTorqueRegressor``; why this is
M a + C(q, qd) v + g with C in Christoffel form: the module doc of
:mod:`common.control.urdf_model`). It takes the controller's lists of n and gives the
same bits as the array form, which scales its arrays with numpy and then calls the same
:meth:`TwoCallRegressor.two_calls`. It is its own module so that the compiled build
(:mod:`common.compiled`) covers it without the model's URDF parsing: at seven joints the
plain Python around the two calls (the scaled velocities, the arrays Pinocchio reads, the
combination) cost as much as one of the calls. Numbers in and out; Pinocchio's model and
data are passed in.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: s of the two-call regressor: 2 s^2 = 1/4
TWO_CALL_SCALE = math.sqrt(2.0) / 4.0


class TwoCallRegressor:
    """``regressor(a, qd, v, q)``: Y_SL as an n x n_params array from lists of n."""

    def __init__(self, model: Any, data: Any, n: int) -> None:
        import pinocchio as pin

        self._model = model
        self._data = data
        self._n = n
        self._y: Any = pin.computeJointTorqueRegressor
        self._zero: Any = np.zeros(n)

    def __call__(self, a: list[float], qd: list[float], v: list[float],
                 q: list[float]) -> Any:
        n = self._n
        s = TWO_CALL_SCALE
        # q, s (qd + v), a / 2 and (qd - v) / 2 in one array, read through four views:
        # one conversion of 4n floats costs a third of four conversions of n
        values = [0.0] * (4 * n)
        for j in range(n):
            qdj = qd[j]
            vj = v[j]
            values[j] = q[j]
            values[n + j] = (qdj + vj) * s
            values[2 * n + j] = 0.5 * a[j]
            values[3 * n + j] = 0.5 * (qdj - vj)
        x = np.array(values, dtype=float)
        return self.two_calls(x[0:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:])

    def two_calls(self, q: Any, u_sum: Any, a_half: Any, u_diff: Any) -> Any:
        """2 Y(q, u_sum, a_half) - Y(q, u_diff, 0) from float arrays of n: Y_SL with
        u_sum = s (qd + v), a_half = a / 2, u_diff = (qd - v) / 2."""
        m, d, y = self._model, self._data, self._y
        y_sl = y(m, d, q, u_sum, a_half)  # a new array each call
        y_sl += y_sl  # times two (exact, and cheaper than a multiplication by 2.0)
        y_sl -= y(m, d, q, u_diff, self._zero)
        return y_sl
