"""Any serial arm from a URDF: the regressor form of eqs. (1)-(2) from Pinocchio.

The adaptive controller (7)-(9) needs the Slotine-Li regressor Y_SL with

    M(q) a + C(q, qd) v + g(q) = Y_SL(a, qd, v, q) theta,

C in Christoffel form (Slotine and Li, "On the adaptive control of robot manipulators",
1987). Pinocchio's ``computeJointTorqueRegressor`` gives the inverse-dynamics regressor
Y(q, qd, qdd) with ``M qdd + C(q, qd) qd + g = Y theta``, theta the stacked
``model.inertias[i].toDynamicParameters()`` (mass, first moments, inertia about the joint
frame: ten per body). The velocity term h(qd) = C(q, qd) qd is a quadratic form whose
symmetric bilinear form is the Christoffel product C(q, qd) v (the Christoffel symbols
are symmetric in their two velocity indices), so by polarization

    Y_SL = Y(q, 0, a) + (Y(q, qd + v, 0) - Y(q, qd - v, 0)) / 4.

Gravity is counted once: Y(q, 0, a) holds M a + g, and the two velocity calls each hold
g, which cancels in their difference.

The controller's hot path needs only two calls (each call costs about as much as the
rest of a 7-DOF controller step). With h(c qd + d v) = c^2 h(qd) + 2 c d B + d^2 h(v),
B = C(q, qd) v, the combination

    Y_SL = 2 Y(q, s (qd + v), a / 2) - Y(q, (qd - v) / 2, 0),     s = sqrt(2) / 4,

holds M a once (2 * a/2), g once (2 - 1), h(qd) and h(v) with weight 2 s^2 - 1/4 = 0,
and B with weight 2 (2 s^2) + 2 (1/4) = 1: the same identity as the three-call form, to
rounding (:meth:`UrdfArmModel.regressor_array`; the three-call form is
:meth:`UrdfArmModel.regressor_array_three_calls`).

Joints of the URDF that the controller does not drive (the Panda's fingers) are locked
at their neutral position (``pin.buildReducedModel``); the bodies they carry are merged
into their parent. A ``continuous`` joint is read as a revolute joint without limits, so
that q has one angle per joint. Pure numbers in and out; the model is built once.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pinocchio as pin

from common.control.arm_model import ArmModel, Matrix
from common.control.slotine_li import TWO_CALL_SCALE, TwoCallRegressor

#: movable URDF joint types, and the ones a controller drives by default (the chain's)
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
DEFAULT_DRIVEN_TYPES = ("revolute", "continuous")


class ArmModelError(ValueError):
    """A URDF, joint or link that cannot make an arm model (one line naming it)."""


def parse_urdf(text: str, path: str) -> ET.Element:
    """The URDF's XML root (ArmModelError naming the file if it is not a URDF)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ArmModelError(f"[arm] urdf {path}: not a readable URDF ({exc})") from None
    if root.tag != "robot":
        raise ArmModelError(f"[arm] urdf {path}: not a URDF (its root element is "
                            f"<{root.tag}>, not <robot>)")
    return root


def chain_joints(root: ET.Element, tip_link: str, path: str) -> list[ET.Element]:
    """The URDF joints from the root link to ``tip_link``, root first."""
    by_child = {}
    for j in root.findall("joint"):
        child = j.find("child")
        if child is not None:
            by_child[child.get("link")] = j
    links = [link.get("name") for link in root.findall("link")]
    if tip_link not in links:
        raise ArmModelError(f"[arm] tip_link {tip_link!r} is not a link of {path}; its "
                            f"links: {', '.join(str(n) for n in links)}")
    chain = []
    link = tip_link
    while link in by_child:
        j = by_child[link]
        chain.append(j)
        parent = j.find("parent")
        link = parent.get("link") if parent is not None else None
    return chain[::-1]


def select_joints(root: ET.Element, tip_link: str, joint_names: list[str] | None,
                  path: str) -> tuple[str, ...]:
    """The driven joints: ``joint_names`` (checked to be movable joints of the chain to
    the tip) or, by default, the revolute joints of that chain, root first."""
    chain = chain_joints(root, tip_link, path)
    movable = [j.get("name") for j in chain if j.get("type") in MOVABLE_TYPES]
    if joint_names is None:
        names = tuple(str(j.get("name")) for j in chain
                      if j.get("type") in DEFAULT_DRIVEN_TYPES)
        if not names:
            raise ArmModelError(f"[arm] urdf {path}: no revolute joint between the root and "
                                f"tip_link {tip_link!r}")
        return names
    for name in joint_names:
        if name not in movable:
            raise ArmModelError(f"[arm] joints: {name!r} is not a movable joint of {path} on "
                                f"the chain to {tip_link!r}; its movable joints: "
                                f"{', '.join(str(n) for n in movable)}")
    if len(set(joint_names)) != len(joint_names):
        raise ArmModelError(f"[arm] joints: a joint is listed twice: {joint_names}")
    order = {name: i for i, name in enumerate(movable)}
    return tuple(sorted(joint_names, key=lambda n: order[n]))


def continuous_as_revolute(text: str) -> str:
    """The URDF text with every ``continuous`` joint made a revolute joint without limits
    (one angle per joint in Pinocchio, the same dynamics)."""
    root = ET.fromstring(text)
    for j in root.findall("joint"):
        if j.get("type") == "continuous":
            j.set("type", "revolute")
            for old in j.findall("limit"):
                j.remove(old)
            ET.SubElement(j, "limit", {"lower": "-1e9", "upper": "1e9", "effort": "0",
                                       "velocity": "0"})
    return ET.tostring(root, encoding="unicode")


class UrdfArmModel(ArmModel):
    """A serial arm from a URDF on Pinocchio (see the module docstring).

    ``urdf_text``: the URDF's XML (the caller reads the file: this layer opens none);
    ``source``: where it came from, for messages. ``joint_names``: the driven joints
    (default: the revolute joints of the chain from the root to ``tip_link``); every other
    movable joint is locked at zero. ``gravity``: the world's gravity vector [m/s^2] (the
    arm's base is the world frame).
    """

    def __init__(self, urdf_text: str, source: str, joint_names: list[str] | None = None,
                 tip_link: str | None = None,
                 gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)) -> None:
        path = source
        self.urdf_path = path
        text = urdf_text
        root = parse_urdf(text, path)
        if tip_link is None:
            raise ArmModelError(f"[arm] tip_link is required for {path}")
        self.tip_link = tip_link
        self.joint_names = select_joints(root, tip_link, joint_names, path)
        self.locked_joints = tuple(str(j.get("name")) for j in root.findall("joint")
                                   if j.get("type") in MOVABLE_TYPES
                                   and j.get("name") not in self.joint_names)
        try:
            full = pin.buildModelFromXML(continuous_as_revolute(text))
        except (RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ArmModelError(f"[arm] urdf {path}: Pinocchio cannot build it ({first})") \
                from None
        lock = [full.getJointId(name) for name in self.locked_joints]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        model.gravity = pin.Motion(np.array(gravity, dtype=float), np.zeros(3))
        names = tuple(model.names[1:])
        if names != self.joint_names or model.nq != model.nv:
            raise ArmModelError(f"[arm] urdf {path}: the model's joints {names} are not the "
                                f"driven joints {self.joint_names} (a joint type Pinocchio "
                                "reads with more than one coordinate?)")
        self._args = (text, path, list(self.joint_names), tip_link, tuple(gravity))
        self.model = model
        self.data = model.createData()
        self.n = model.nv
        self.n_params = 10 * (model.njoints - 1)
        self._theta = np.concatenate([model.inertias[i].toDynamicParameters()
                                      for i in range(1, model.njoints)])
        self._tip_frame = model.getFrameId(tip_link)
        self._chain_data: Any = None  # chain_points' own (another thread's) Pinocchio data
        self._zero = np.zeros(self.n)
        self._regressor = pin.computeJointTorqueRegressor
        #: :meth:`regressor_array` with lists of n in and the same bits out, the
        #: controller's hot path (:class:`~common.control.slotine_li.TwoCallRegressor`,
        #: compiled with the engine)
        self.regressor_lists = TwoCallRegressor(model, self.data, self.n)
        self.effort_limits = tuple(float(v) for v in model.effortLimit)
        self.velocity_limits = tuple(float(v) for v in model.velocityLimit)

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its arguments (a scenario sent to another process builds it anew)."""
        return (UrdfArmModel, self._args)

    def theta(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self._theta)

    def theta_array(self) -> np.ndarray:
        """theta as a numpy vector (a copy)."""
        return self._theta.copy()

    def regressor_array(self, a: Any, qd: Any, v: Any, q: Any) -> np.ndarray:
        """Y_SL(a, qd, v, q) as an n x n_params array, from two regressor calls (module
        doc, :data:`~common.control.slotine_li.TWO_CALL_SCALE`); the arguments as float
        arrays of n."""
        return self.regressor_lists.two_calls(  # type: ignore[no-any-return]
            q, (qd + v) * TWO_CALL_SCALE, 0.5 * a, 0.5 * (qd - v))

    def regressor_array_three_calls(self, a: Any, qd: Any, v: Any, q: Any) -> np.ndarray:
        """Y_SL by the three-call polarization of the module doc (the reference form the
        two-call one is checked against)."""
        m, d, y = self.model, self.data, self._regressor
        zero = self._zero
        y_sl = y(m, d, q, zero, a).copy()  # M a + g
        y_sl += 0.25 * y(m, d, q, qd + v, zero)  # (h(qd + v) + g) / 4
        y_sl -= 0.25 * y(m, d, q, qd - v, zero)  # (h(qd - v) + g) / 4
        return y_sl

    def regressor(self, a: list[float], qd: list[float], v: list[float],
                  q: list[float]) -> Matrix:
        return self.regressor_lists(list(a), list(qd), list(v),  # type: ignore[no-any-return]
                                    list(q)).tolist()

    def mass_matrix(self, q: list[float]) -> Matrix:
        m = pin.crba(self.model, self.data, np.asarray(q, dtype=float))
        m = np.triu(m) + np.triu(m, 1).T  # crba fills the upper triangle
        return m.tolist()  # type: ignore[no-any-return]

    def coriolis_matrix(self, q: list[float], qd: list[float]) -> Matrix:
        c = pin.computeCoriolisMatrix(self.model, self.data, np.asarray(q, dtype=float),
                                      np.asarray(qd, dtype=float))
        return c.tolist()  # type: ignore[no-any-return]

    def gravity(self, q: list[float]) -> list[float]:
        g = pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float))
        return g.tolist()  # type: ignore[no-any-return]

    def inverse_dynamics(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """tau = M qdd + C qd + g (Pinocchio's ``rnea``)."""
        return pin.rnea(self.model, self.data, np.asarray(q, dtype=float),
                        np.asarray(qd, dtype=float), np.asarray(qdd, dtype=float)).copy()

    def tip_position(self, q: list[float]) -> tuple[float, float, float]:
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        x = self.data.oMf[self._tip_frame].translation
        return (float(x[0]), float(x[1]), float(x[2]))

    def chain_points(self, q: list[float]) -> list[tuple[float, float, float]]:
        if self._chain_data is None:
            self._chain_data = self.model.createData()
        model, data = self.model, self._chain_data
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        points = [data.oMi[j].translation for j in range(1, model.njoints)]
        points.append(data.oMf[self._tip_frame].translation)
        return [(0.0, 0.0, 0.0)] + [(float(x[0]), float(x[1]), float(x[2])) for x in points]

    def tip_jacobian(self, q: list[float]) -> Matrix:
        j = pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float),
                                     self._tip_frame, pin.LOCAL_WORLD_ALIGNED)
        return j[:3].tolist()  # type: ignore[no-any-return]

