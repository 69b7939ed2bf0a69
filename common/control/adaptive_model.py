"""Adaptive impedance controller (7)-(9) for any arm behind the arm-model interface.

The same law as :class:`common.control.adaptive.AdaptiveImpedanceController` (which keeps
the planar arm's closed form written out, the fast path), with the regressor of an
:class:`~common.control.arm_model.ArmModel` and gravity in it:

    tau = sign tau_ext + Y_SL(qdd_r, qd, qd_r, q) theta_hat - K_i r_i     (7)(8)
    d theta_hat/dt = -Gamma Y_SL^T r_i                                    (9)

with e = q - q_d, qd_r = qd_d - Lambda_i e, qdd_r = qdd_d - Lambda_i de and
r_i = de + Lambda_i e (Slotine and Li 1987: M a + C(q, qd) v + g = Y_SL(a, qd, v, q) theta).
Forward Euler at the sampling period, as the planar controller. The joint-wise terms on
Python floats, the products with the regressor in numpy (an arm from a URDF has 10
parameters per body: 70 for a 7-DOF arm). Pure numbers in and out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.control.adaptive import ControlOutput
from common.control.arm_model import ArmModel
from common.control.params import ControlParams


class ModelAdaptiveController:
    """Eqs. (7)-(9) for an arm model; ``theta_hat`` starts at the given guess."""

    def __init__(self, params: ControlParams, theta_hat0: tuple[float, ...],
                 tau_ext_sign: float, model: ArmModel) -> None:
        if len(theta_hat0) != model.n_params:
            raise ValueError(f"theta_hat0 must have {model.n_params} entries (the arm's "
                             f"parameters), got {len(theta_hat0)}")
        self.model = model
        self.n = model.n
        self.lam_i = [float(v) for v in params.lam_i]
        self.ki = [float(v) for v in params.ki]
        self.dt_gamma = params.dt * np.array(params.gamma, dtype=float)
        self.sign = float(tau_ext_sign)
        self._theta = np.array(theta_hat0, dtype=float)
        # Y_SL(a, qd, v, q) from lists of n as an n x n_params array: the model's own
        # list form where it has one (UrdfArmModel), else its interface's matrix
        regressor_lists = getattr(model, "regressor_lists", None)
        self._regressor: Any = (regressor_lists if regressor_lists is not None
                                else lambda a, qd, v, q: np.array(model.regressor(
                                    a, qd, v, q), dtype=float))

    @property
    def theta_hat(self) -> list[float]:
        """The estimate theta_hat now."""
        return self._theta.tolist()  # type: ignore[no-any-return]  # a copy

    def step(self, q: list[float], qd: list[float], q_d: list[float], qd_d: list[float],
             qdd_d: list[float], tau_ext: list[float]) -> ControlOutput:
        """Torque at this tick, then one Euler step of the adaptation law (9).

        The joint-wise terms in one plain loop over the n joints (cheaper than numpy for
        seven numbers: each numpy call costs about a microsecond whatever its size);
        numpy only for the products with the n x n_params regressor."""
        lam_i = self.lam_i
        e: list[float] = []
        r: list[float] = []
        v: list[float] = []
        a: list[float] = []
        for j in range(self.n):
            ej = q[j] - q_d[j]  # e = q - q_d
            dej = qd[j] - qd_d[j]
            lam_e = lam_i[j] * ej
            v.append(qd_d[j] - lam_e)  # qd_r = qd_d - Lambda_i e
            a.append(qdd_d[j] - lam_i[j] * dej)  # qdd_r = qdd_d - Lambda_i de
            r.append(dej + lam_e)  # r_i = de + Lambda_i e
            e.append(ej)
        y = self._regressor(a, qd, v, q)  # Y_SL(qdd_r, qd, qd_r, q)
        y_theta = y.dot(self._theta).tolist()  # (ndarray.dot: a third cheaper than @)
        sign, ki = self.sign, self.ki
        tau = [sign * tau_ext[j] + y_theta[j] - ki[j] * r[j]  # (7)/(8)
               for j in range(self.n)]
        self._theta -= self.dt_gamma * np.dot(r, y)  # (9): Gamma Y^T r
        return ControlOutput(tau, e)
