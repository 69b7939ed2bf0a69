"""The planar arm's model interface (``PlanarArmModel``) against mechanics done in the test.

Independent expectations, from the link parameters (masses, lengths, centres of mass,
inertias), never from the code's theta:

* M(q) from the kinetic energy of the two links, T = 1/2 qd^T M qd, with the velocity of
  each centre of mass written out (the textbook two-link form);
* C(q, qd) in Christoffel form, c_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)
  qd_k, the derivatives of M taken by central differences;
* the regressor: Y theta = M a + C v (eqs. 1-2), g = 0 in the horizontal plane;
* the tip: l1 (cos q1, sin q1) + l2 (cos q12, sin q12), its Jacobian by differences.
"""

from __future__ import annotations

import math

import numpy as np

from common.control.arm_model import LinkParams, PlanarArmModel

LINK = LinkParams(m1=1.3, m2=0.7, l1=0.5, l2=0.45, lc1=0.22, lc2=0.19, i1=0.031, i2=0.012)


def mass_from_energy(q: np.ndarray, lk: LinkParams = LINK) -> np.ndarray:
    """M(q) of T = sum_i 1/2 m_i |v_ci|^2 + 1/2 I_i w_i^2, with w1 = qd1, w2 = qd1 + qd2."""
    q1, q2 = q
    # Jacobians of the centres of mass (rows x, y; columns qd1, qd2)
    j1 = np.array([[-lk.lc1 * math.sin(q1), 0.0], [lk.lc1 * math.cos(q1), 0.0]])
    j2 = np.array([[-lk.l1 * math.sin(q1) - lk.lc2 * math.sin(q1 + q2),
                    -lk.lc2 * math.sin(q1 + q2)],
                   [lk.l1 * math.cos(q1) + lk.lc2 * math.cos(q1 + q2),
                    lk.lc2 * math.cos(q1 + q2)]])
    w1, w2 = np.array([1.0, 0.0]), np.array([1.0, 1.0])
    return (lk.m1 * j1.T @ j1 + lk.m2 * j2.T @ j2 + lk.i1 * np.outer(w1, w1)
            + lk.i2 * np.outer(w2, w2))


def christoffel(q: np.ndarray, qd: np.ndarray, h: float = 1e-6) -> np.ndarray:
    dm = [(mass_from_energy(q + h * e) - mass_from_energy(q - h * e)) / (2 * h)
          for e in np.eye(2)]
    c = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            c[i, j] = sum(0.5 * (dm[k][i, j] + dm[j][i, k] - dm[i][j, k]) * qd[k]
                          for k in range(2))
    return c


def tip(q: np.ndarray, lk: LinkParams = LINK) -> np.ndarray:
    return np.array([lk.l1 * math.cos(q[0]) + lk.l2 * math.cos(q[0] + q[1]),
                     lk.l1 * math.sin(q[0]) + lk.l2 * math.sin(q[0] + q[1]), 0.0])


def test_interface_shape_and_names() -> None:
    arm = PlanarArmModel(LINK)
    assert (arm.n, arm.n_params, arm.joint_names) == (2, 3, ("joint1", "joint2"))
    assert arm.link is LINK
    assert arm.gravity([0.4, -1.0]) == [0.0, 0.0]


def test_mass_and_coriolis_follow_the_kinetic_energy() -> None:
    arm = PlanarArmModel(LINK)
    rng = np.random.default_rng(12)
    for _ in range(20):
        q, qd = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        np.testing.assert_allclose(arm.mass_matrix(list(q)), mass_from_energy(q),
                                   rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(arm.coriolis_matrix(list(q), list(qd)),
                                   christoffel(q, qd), rtol=1e-6, atol=1e-8)


def test_regressor_times_theta_is_m_a_plus_c_v() -> None:
    arm = PlanarArmModel(LINK)
    theta = np.array(arm.theta())
    assert len(theta) == 3
    rng = np.random.default_rng(13)
    for _ in range(20):
        q, qd, a, v = (rng.uniform(-2, 2, 2) for _ in range(4))
        y = np.array(arm.regressor(list(a), list(qd), list(v), list(q)))
        assert y.shape == (2, 3)
        expect = mass_from_energy(q) @ a + christoffel(q, qd) @ v
        np.testing.assert_allclose(y @ theta, expect, rtol=1e-6, atol=1e-8)


def test_tip_position_and_jacobian() -> None:
    arm = PlanarArmModel(LINK)
    rng = np.random.default_rng(14)
    h = 1e-6
    for _ in range(20):
        q = rng.uniform(-3, 3, 2)
        assert len(arm.tip_position(list(q))) == 3
        np.testing.assert_allclose(arm.tip_position(list(q)), tip(q), rtol=1e-12, atol=1e-14)
        jac = np.column_stack([(tip(q + h * e) - tip(q - h * e)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(arm.tip_jacobian(list(q)), jac, rtol=1e-6, atol=1e-8)


def test_chain_points_are_the_base_the_elbow_and_the_tip() -> None:
    """The drawing's points (the operator page's view): the base at the origin, the
    elbow l1 along q1, the tip where ``tip`` puts it, all in the plane z = 0."""
    arm = PlanarArmModel(LINK)
    rng = np.random.default_rng(15)
    for _ in range(10):
        q = rng.uniform(-3, 3, 2)
        base, elbow, end = arm.chain_points(list(q))
        assert base == (0.0, 0.0, 0.0)
        np.testing.assert_allclose(elbow, (LINK.l1 * math.cos(q[0]), LINK.l1 * math.sin(q[0]),
                                           0.0), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(end, tip(q), rtol=1e-12, atol=1e-14)
