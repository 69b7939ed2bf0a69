"""The adaptive controller (7)-(9) where its terms vanish exactly, against the regressor
of ``common.control.arm_model`` (a separate implementation of Y) and the equations.

tau = sign tau_ext + Y(qdd_r, qd, qd_r, q) theta_hat - K_i r  (7)/(8), and one Euler step
of d theta_hat/dt = -Gamma Y^T r (9). Cases: a zero estimate (the start of a run with
no prior knowledge), a joint with zero tracking error r (the arm exactly on its
reference), and both: then the torque is the external term alone and nothing adapts.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.control.adaptive import AdaptiveImpedanceController
from common.control.arm_model import regressor
from common.control.params import ControlParams

P = ControlParams()


def expected(theta: np.ndarray, q, qd, q_d, qd_d, qdd_d, tau_ext, sign: float):
    lam = np.array(P.lam_i)
    e, de = np.subtract(q, q_d), np.subtract(qd, qd_d)
    v, a, r = np.array(qd_d) - lam * e, np.array(qdd_d) - lam * de, de + lam * e
    y = np.array(regressor(tuple(a), tuple(qd), tuple(v), tuple(q)))
    tau = sign * np.array(tau_ext) + y @ theta - np.array(P.ki) * r
    return tau, theta - P.dt * np.array(P.gamma) * (y.T @ r), e


@pytest.mark.parametrize("theta0", [(0.0, 0.0, 0.0), (0.4, 0.1, 0.05)])
@pytest.mark.parametrize("q, qd", [
    ([0.3, -0.2], [0.1, 0.4]),      # both joints exactly on the reference: r = 0
    ([0.35, -0.2], [0.1, 0.4]),     # joint 1 on it (r1 = 0), joint 0 off
    ([0.3, -0.1], [0.1, 0.45]),     # joint 0 on it (r0 = 0), joint 1 off
])
@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_torque_and_adaptation_with_exact_zeros(theta0, q, qd, sign: float) -> None:
    q_d, qd_d, qdd_d, tau_ext = [0.3, -0.2], [0.1, 0.4], [0.5, -0.3], [0.7, -0.9]
    ctrl = AdaptiveImpedanceController(P, theta0, tau_ext_sign=sign)
    out = ctrl.step(q, qd, q_d, qd_d, qdd_d, tau_ext)
    tau, theta, e = expected(np.array(theta0), q, qd, q_d, qd_d, qdd_d, tau_ext, sign)
    np.testing.assert_allclose(out.tau, tau, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(ctrl.theta_hat, theta, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(out.e, e, atol=0)
    if q == q_d and qd == qd_d and theta0 == (0.0, 0.0, 0.0):
        assert out.tau == [sign * 0.7, sign * -0.9]  # the external term alone
        assert ctrl.theta_hat == [0.0, 0.0, 0.0]  # r = 0: nothing adapts
