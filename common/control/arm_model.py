"""Rigid-body model of the 2-DOF planar arm in regressor form (paper eqs. 1-2).

The paper writes the arm dynamics as linear in a parameter vector,

    M(q) qdd + C(q, qd) qd = Y(qdd, qd, qd, q) theta,

and the adaptive controller (7)-(9) only ever uses ``Y(.) theta_hat``. For a planar
two-link arm moving in the horizontal plane three parameters suffice:

    theta1 = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2)
    theta2 = I2 + m2 lc2^2
    theta3 = m2 l1 lc2

    M(q)      = [[t1 + 2 t3 cos q2, t2 + t3 cos q2], [t2 + t3 cos q2, t2]]
    C(q, qd)  = [[-t3 sin q2 qd2, -t3 sin q2 (qd1 + qd2)], [t3 sin q2 qd1, 0]]
    Y(a, qd, v, q) = [[a1, a2, cos q2 (2 a1 + a2) - sin q2 (qd2 v1 + (qd1 + qd2) v2)],
                      [0, a1 + a2, cos q2 a1 + sin q2 qd1 v1]]

so that ``M(q) a + C(q, qd) v = Y(a, qd, v, q) theta``. Everything here is pure
arithmetic on Python floats (two joints: faster than numpy on the 1 kHz loop); the
link parameters are read from the URDF by :mod:`common.world.urdf`.

:class:`ArmModel` is the interface the controller sees for any arm, n joints, with
gravity: ``M(q) a + C(q, qd) v + g(q) = Y_SL(a, qd, v, q) theta``. Its two
implementations are :class:`PlanarArmModel` (the closed form here, the fast path) and
:class:`common.control.urdf_model.UrdfArmModel` (any serial arm from a URDF, Pinocchio).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

Vec2 = tuple[float, float]
Theta = tuple[float, float, float]


@dataclass(frozen=True)
class LinkParams:
    """Physical parameters of the two links, as written in the URDF."""

    m1: float
    m2: float
    l1: float  # joint-1 to joint-2 distance [m]
    l2: float  # joint-2 to tip distance [m]
    lc1: float  # joint-1 to centre of mass of link 1 [m]
    lc2: float  # joint-2 to centre of mass of link 2 [m]
    i1: float  # z inertia of link 1 about its centre of mass [kg m^2]
    i2: float

    @abstractmethod
    def theta(self) -> Theta:
        """The true parameter vector theta of the regressor form."""
        t1 = self.i1 + self.i2 + self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2)
        t2 = self.i2 + self.m2 * self.lc2**2
        t3 = self.m2 * self.l1 * self.lc2
        return (t1, t2, t3)


def mass_matrix(q: Vec2, theta: Theta) -> tuple[Vec2, Vec2]:
    """M(q) of eq. (1) for the planar arm."""
    t1, t2, t3 = theta
    c2 = math.cos(q[1])
    m12 = t2 + t3 * c2
    return ((t1 + 2.0 * t3 * c2, m12), (m12, t2))


def coriolis_matrix(q: Vec2, qd: Vec2, theta: Theta) -> tuple[Vec2, Vec2]:
    """C(q, qd) of eq. (1) (Christoffel form, so dM/dt - 2C is skew)."""
    t3 = theta[2]
    h = t3 * math.sin(q[1])
    return ((-h * qd[1], -h * (qd[0] + qd[1])), (h * qd[0], 0.0))


def regressor(a: Vec2, qd: Vec2, v: Vec2, q: Vec2) -> tuple[Theta, Theta]:
    """Y(a, qd, v, q) with M(q) a + C(q, qd) v = Y theta (the regressor of (7)-(9))."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    a1, a2 = a
    return (
        (a1, a2, c2 * (2.0 * a1 + a2) - s2 * (qd[1] * v[0] + (qd[0] + qd[1]) * v[1])),
        (0.0, a1 + a2, c2 * a1 + s2 * qd[0] * v[0]),
    )


def forward_kinematics(q: Vec2, link: LinkParams) -> tuple[Vec2, Vec2]:
    """Planar positions of the elbow (joint 2) and the tip in the arm's base frame."""
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    elbow = (link.l1 * c1, link.l1 * s1)
    return elbow, (elbow[0] + link.l2 * c12, elbow[1] + link.l2 * s12)


# --- the arm-model interface --------------------------------------------------------------

Matrix = list[list[float]]


class ArmModel(ABC):
    """What the controller (7)-(9) knows of an arm: the regressor form of eqs. (1)-(2).

    ``M(q) a + C(q, qd) v + g(q) = Y_SL(a, qd, v, q) theta`` with C in Christoffel form
    (so dM/dt - 2C is skew-symmetric, Property 2 of the paper) and g the gravity torque
    (zero for the planar arm in its horizontal plane). The controller uses only
    :meth:`regressor` (with its own estimate theta_hat); :meth:`theta`,
    :meth:`mass_matrix`, :meth:`coriolis_matrix` and :meth:`gravity` are the truth, for
    checks and tests. :meth:`tip_position` and :meth:`tip_jacobian` give the tip link's
    origin and its translational Jacobian in the world frame (a task-space hand, a
    contact force mapped to joint torques). Built once at load; every method is pure.
    """

    n: int  # number of actuated joints
    joint_names: tuple[str, ...]  # their URDF names, in order
    n_params: int  # len(theta)

    @abstractmethod
    def theta(self) -> tuple[float, ...]:
        """The true parameter vector theta."""

    @abstractmethod
    def regressor(self, a: list[float], qd: list[float], v: list[float],
                  q: list[float]) -> Matrix:
        """Y_SL(a, qd, v, q): n rows of n_params, ``M a + C(q, qd) v + g = Y_SL theta``."""

    @abstractmethod
    def mass_matrix(self, q: list[float]) -> Matrix:
        """M(q), n x n."""

    @abstractmethod
    def coriolis_matrix(self, q: list[float], qd: list[float]) -> Matrix:
        """C(q, qd) in Christoffel form, n x n."""

    @abstractmethod
    def gravity(self, q: list[float]) -> list[float]:
        """g(q), the joint torque that holds the arm still against gravity."""

    @abstractmethod
    def tip_position(self, q: list[float]) -> tuple[float, float, float]:
        """The tip link's origin in the world frame [m]."""

    @abstractmethod
    def tip_jacobian(self, q: list[float]) -> Matrix:
        """d tip_position / dq: 3 rows of n, world frame."""

    def chain_points(self, q: list[float]) -> list[tuple[float, float, float]] | None:
        """The arm's drawing at ``q``: the base, each joint's origin and the tip, in the
        world frame [m] (None: this model has none). Safe from a thread other than the
        loop's: it uses no state the loop's calls use."""
        return None


class PlanarArmModel(ArmModel):
    """The paper's 2-DOF planar arm in closed form (the functions above): the fast path.

    The arm moves in the horizontal plane z = 0 with both joint axes along +z, so g(q) = 0
    and theta has the three parameters of the module docstring.
    """

    def __init__(self, link: LinkParams) -> None:
        self.link = link
        self.n = 2
        self.joint_names = ("joint1", "joint2")
        self.n_params = 3
        self._theta = link.theta()

    def theta(self) -> tuple[float, ...]:
        return self._theta

    def regressor(self, a: list[float], qd: list[float], v: list[float],
                  q: list[float]) -> Matrix:
        y0, y1 = regressor((a[0], a[1]), (qd[0], qd[1]), (v[0], v[1]), (q[0], q[1]))
        return [list(y0), list(y1)]

    def mass_matrix(self, q: list[float]) -> Matrix:
        return [list(row) for row in mass_matrix((q[0], q[1]), self._theta)]

    def coriolis_matrix(self, q: list[float], qd: list[float]) -> Matrix:
        return [list(row) for row in coriolis_matrix((q[0], q[1]), (qd[0], qd[1]),
                                                     self._theta)]

    def gravity(self, q: list[float]) -> list[float]:
        return [0.0, 0.0]

    def tip_position(self, q: list[float]) -> tuple[float, float, float]:
        _, tip = forward_kinematics((q[0], q[1]), self.link)
        return (tip[0], tip[1], 0.0)

    def chain_points(self, q: list[float]) -> list[tuple[float, float, float]]:
        elbow, tip = forward_kinematics((q[0], q[1]), self.link)
        return [(0.0, 0.0, 0.0), (elbow[0], elbow[1], 0.0), (tip[0], tip[1], 0.0)]

    def tip_jacobian(self, q: list[float]) -> Matrix:
        l1, l2 = self.link.l1, self.link.l2
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
        return [[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12], [0.0, 0.0]]
