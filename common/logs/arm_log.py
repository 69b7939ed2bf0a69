"""Logging an arm of any URDF for Foxglove: joint states with the URDF's joint names, one
``FrameTransforms`` entry per link, and the URDF itself, so that the 3D panel draws the
robot.

What an arm's log holds (:class:`UrdfPoseLogger`, topics per role):

* ``/<role>/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``<role>/<root link>`` (at
  the base offset of :data:`common.logs.foxglove_log.BASE_OFFSETS`), then one transform
  per further link of the URDF, ``<role>/<parent link>`` -> ``<role>/<link>``, the link's
  pose in its parent's frame at the logged joint angles (forward kinematics with
  Pinocchio, from the URDF);
* ``/<role>/joints`` (``foxglove.JointStates``): position, velocity and actuator torque of
  each controlled joint, by the URDF's joint name;
* ``/<role>/robot_description`` (schema name ``std_msgs/String``, field ``data``): the
  URDF with every link renamed ``<role>/<link>`` (the frames of ``/<role>/tf``) and every
  relative mesh file name made an absolute ``file://`` address, written once at the
  start. Foxglove's 3D panel takes a URDF from any ``std_msgs/String`` topic whose name
  ends in ``robot_description`` and draws its links in those frames (meshes load where
  the files are: the desktop app on the machine that wrote the log);
* ``/<role>/scene`` (``foxglove.SceneUpdate``): a line from each link's origin to each
  child's and a sphere at every joint, locked to the link frames, once a second: the
  robot is drawn even where its meshes cannot be loaded.

The URDF file is also an MCAP attachment of the log (named as the file, media type
``application/xml``). The log's metadata record ``arm`` (:meth:`ArmDescription.metadata`)
names the URDF, the
joints in order, the tip link, and carries the URDF's text unchanged;
:func:`joint_names_of` reads the names back (the planar arm's for a 2-joint log without).

The joint-angle vector ``q`` the logger gets is in the order of
:attr:`ArmDescription.joint_names`; every other movable joint of the URDF (a gripper's
fingers) is held at zero. The poses are computed where the messages are written: in the
lock-step writer processes, and for the real-time programs in this logger's own thread
(:class:`UrdfPoseLogger` with ``threaded=True``): the loop thread only stores ``(t, q, qd,
tau)`` every 20 ms.
"""

from __future__ import annotations

import json
import math
import threading
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import ScenarioError
from common.logs.foxglove_schemas import (
    FRAME_TRANSFORMS,
    FRAME_TRANSFORMS_SCHEMA,
    JOINT_STATES,
    JOINT_STATES_SCHEMA,
    ROBOT_DESCRIPTION,
    ROBOT_DESCRIPTION_SCHEMA,
    SCENE_UPDATE,
    SCENE_UPDATE_SCHEMA,
    timestamp,
)

__all__ = ["ARM_METADATA", "PLANAR_JOINT_NAMES", "ArmDescription", "UrdfPoseLogger",
           "arm_scene_update", "arm_table_of", "arm_transforms", "display_urdf",
           "joint_names_of", "joint_states", "load_arm_description", "make_pose_logger",
           "resolve_urdf"]

#: Name of the metadata record that describes the arm (:meth:`ArmDescription.metadata`).
ARM_METADATA = "arm"
#: The joint names of the paper's planar arm (``common/world/urdf/planar2dof.urdf``).
PLANAR_JOINT_NAMES = ("joint1", "joint2")
_MOVABLE = ("revolute", "continuous", "prismatic")
#: Bundled arm names and where their URDF is: the project's ``common/world/urdf/<name>.urdf``
#: first, else this file of ``pybullet_data``.
DEFAULT_RATE_HZ = 50.0
SCENE_PERIOD_S = 1.0
#: Media type of the URDF attachment (``mcap get attachment`` extracts it).
URDF_MEDIA_TYPE = "application/xml"


def resolve_urdf(name: str, base_dir: Path | None = None) -> Path:
    """The URDF file of ``[arm] urdf``: a bundled arm name (the arm loader's
    :data:`~common.world.urdf_arm.BUNDLED_ARMS`) or a path (relative to ``base_dir``, the
    scenario file's folder, when given)."""
    from common.world.urdf_arm import BUNDLED_ARMS
    from common.world.urdf_arm import resolve_urdf as bundled_urdf

    if name in BUNDLED_ARMS:
        return bundled_urdf(name)
    path = Path(name).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return path


@dataclass
class _Link:
    name: str
    parent: str | None  # the parent link, None for the root
    origin: tuple[float, float, float]  # the joint's origin in the parent link's frame


@dataclass
class ArmDescription:
    """An arm as its logs need it: the URDF (path and text), the controlled joints by name,
    the link tree, and a Pinocchio model for the link poses (built on first use)."""

    urdf_name: str
    urdf_path: Path
    urdf_text: str
    joint_names: tuple[str, ...]
    tip_link: str | None
    links: list[_Link]
    _model: Any = field(default=None, repr=False)
    _data: Any = field(default=None, repr=False)
    _q_index: list[tuple[int, int]] = field(default_factory=list, repr=False)
    _frame_ids: list[int] = field(default_factory=list, repr=False)
    _parent_index: list[int] = field(default_factory=list, repr=False)

    @property
    def n(self) -> int:
        """The number of controlled joints (the length of ``q``)."""
        return len(self.joint_names)

    def metadata(self) -> dict[str, str]:
        """The ``arm`` metadata record: URDF name and file, joint names (JSON list) in the
        order of ``q``, tip link, link names, and the URDF text unchanged (keys that no
        other record uses: the review merges a file's records)."""
        return {"arm_urdf": self.urdf_name, "arm_urdf_file": self.urdf_path.name,
                "joint_names": json.dumps(list(self.joint_names)),
                "n_joints": str(self.n), "arm_tip_link": self.tip_link or "",
                "arm_links": json.dumps([link.name for link in self.links]),
                "arm_urdf_text": self.urdf_text}

    def _build(self) -> None:
        import numpy as np
        import pinocchio as pin

        model = pin.buildModelFromXML(self.urdf_text)
        self._model, self._data = model, model.createData()
        self._q_neutral = np.zeros(model.nq)
        for jid in range(1, model.njoints):  # a continuous joint's q is (cos, sin)
            if model.joints[jid].nq == 2:
                self._q_neutral[model.joints[jid].idx_q] = 1.0
        self._q_index = []
        for name in self.joint_names:
            joint = model.joints[model.getJointId(name)]
            self._q_index.append((joint.idx_q, joint.nq))
        self._frame_ids = [model.getFrameId(link.name, pin.BODY) for link in self.links]
        index = {link.name: i for i, link in enumerate(self.links)}
        self._parent_index = [-1 if link.parent is None else index[link.parent]
                              for link in self.links]

    def _placements(self, q: Sequence[float]) -> Any:
        """Pinocchio's ``data.oMf`` (every frame's placement in the root frame) at ``q``."""
        import pinocchio as pin

        if self._model is None:
            self._build()
        qf = self._q_neutral.copy()
        for (idx, nq), angle in zip(self._q_index, q, strict=True):
            if nq == 2:
                qf[idx], qf[idx + 1] = math.cos(angle), math.sin(angle)
            else:
                qf[idx] = angle
        pin.framesForwardKinematics(self._model, self._data, qf)
        return self._data.oMf

    def link_poses(self, q: Sequence[float]) -> list[list[float]]:
        """Each link's pose in the arm's root frame at joint angles ``q`` (order of
        :attr:`links`): [x, y, z, qx, qy, qz, qw], forward kinematics with Pinocchio."""
        import pinocchio as pin

        omf = self._placements(q)
        return [pin.SE3ToXYZQUAT(omf[fid]).tolist() for fid in self._frame_ids]

    def relative_poses(self, q: Sequence[float]) -> list[list[float]]:
        """Each link's pose in its parent link's frame (the root's: in the root frame), as
        [x, y, z, qx, qy, qz, qw]."""
        import pinocchio as pin

        omf = self._placements(q)
        ids = self._frame_ids
        return [pin.SE3ToXYZQUAT(omf[ids[i]] if parent < 0
                                 else omf[ids[parent]].actInv(omf[ids[i]])).tolist()
                for i, parent in enumerate(self._parent_index)]


def _parse_urdf(path: Path, text: str) -> tuple[ET.Element, list[_Link],
                                                dict[str, tuple[str, str, str]]]:
    """The root element, the link tree (parents before children) and the joints by name
    (type, parent, child) of a URDF; ScenarioError naming the file if it is not one (the
    arm model's parser)."""
    from common.control.urdf_model import ArmModelError, parse_urdf

    try:
        root = parse_urdf(text, str(path))
    except ArmModelError as exc:
        raise ScenarioError(str(exc)) from None
    names = [e.get("name", "") for e in root.findall("link")]
    joints: dict[str, tuple[str, str, str]] = {}
    parent_of: dict[str, tuple[str, tuple[float, float, float]]] = {}
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise ScenarioError(f"[arm] urdf: {path}: joint {j.get('name')!r} lacks its "
                                "parent or child link")
        p, c = parent.get("link", ""), child.get("link", "")
        joints[j.get("name", "")] = (j.get("type", ""), p, c)
        origin = j.find("origin")
        xyz = (0.0, 0.0, 0.0)
        if origin is not None and origin.get("xyz"):
            vals = [float(v) for v in origin.get("xyz", "").split()]
            xyz = (vals[0], vals[1], vals[2])
        parent_of[c] = (p, xyz)
    roots = [n for n in names if n not in parent_of]
    if len(roots) != 1:
        raise ScenarioError(f"[arm] urdf: {path} has {len(roots)} root links {roots}, "
                            "expected one (a serial arm)")
    ordered: list[_Link] = []
    todo = [roots[0]]
    while todo:  # breadth first: every parent before its children
        name = todo.pop(0)
        up = parent_of.get(name)
        ordered.append(_Link(name, None, (0.0, 0.0, 0.0)) if up is None
                       else _Link(name, up[0], up[1]))
        todo.extend(c for _t, p, c in joints.values() if p == name)
    return root, ordered, joints


def _chain_joints(joints: Mapping[str, tuple[str, str, str]], tip: str) -> list[str]:
    """The movable joints from the root to ``tip``, root first."""
    by_child = {c: (name, t, p) for name, (t, p, c) in joints.items()}
    chain: list[str] = []
    link = tip
    while link in by_child:
        name, kind, parent = by_child[link]
        if kind in _MOVABLE:
            chain.append(name)
        link = parent
    return chain[::-1]


def load_arm_description(arm: Mapping[str, Any] | None,
                         base_dir: Path | None = None) -> ArmDescription:
    """The arm of a scenario's ``[arm]`` table (``urdf``, ``tip_link``, ``joints``; None or
    absent: the planar arm), checked: a URDF that does not load, a tip link or joint name
    that is not in it raises :class:`~common.errors.ScenarioError` naming it."""
    arm = dict(arm or {})
    name = str(arm.get("urdf", "planar2dof"))
    path = resolve_urdf(name, base_dir)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"[arm] urdf: cannot read {path} ({exc.strerror}); give a "
                            "bundled name (planar2dof, panda, iiwa) or a .urdf "
                            "path") from None
    _root, links, joints = _parse_urdf(path, text)
    link_names = [link.name for link in links]
    tip = arm.get("tip_link")
    if tip is not None and tip not in link_names:
        raise ScenarioError(f"[arm] tip_link: {tip!r} is not a link of {path.name} "
                            f"(links: {', '.join(link_names)})")
    wanted = arm.get("joints")
    if wanted is not None:
        if not isinstance(wanted, list | tuple) or not all(isinstance(j, str) for j in wanted):
            raise ScenarioError("[arm] joints must be a list of joint names")
        movable = [j for j, (t, _p, _c) in joints.items() if t in _MOVABLE]
        for j in wanted:
            if j not in movable:
                raise ScenarioError(f"[arm] joints: {j!r} is not a movable joint of "
                                    f"{path.name} (movable joints: {', '.join(movable)})")
        names = tuple(wanted)
    elif tip is not None:
        names = tuple(_chain_joints(joints, str(tip)))
    else:
        names = tuple(j for j, (t, _p, _c) in joints.items() if t in _MOVABLE)
    if not names:
        raise ScenarioError(f"[arm] {path.name} has no movable joint"
                            + (f" between its root and {tip!r}" if tip else ""))
    return ArmDescription(name, path, text, names, None if tip is None else str(tip), links)


def joint_names_of(metadata: Mapping[str, str], n_joints: int) -> tuple[str, ...]:
    """The joint names of a run's log (its ``arm`` metadata), for ``n_joints`` joints: the
    planar arm's :data:`PLANAR_JOINT_NAMES` for a 2-joint log without them (every log
    written before arms had names), ``joint1`` ... otherwise."""
    try:
        names = json.loads(metadata.get("joint_names", ""))
    except ValueError:
        names = None
    if isinstance(names, list) and len(names) == n_joints:
        return tuple(str(n) for n in names)
    if n_joints == len(PLANAR_JOINT_NAMES):
        return PLANAR_JOINT_NAMES
    return tuple(f"joint{j + 1}" for j in range(n_joints))


def arm_table_of(scenario_toml: str | None) -> dict[str, Any] | None:
    """The ``[arm]`` table of a run's resolved scenario (its ``scenario_toml`` metadata),
    None without one (the planar arm)."""
    if not scenario_toml:
        return None
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        arm = tomllib.loads(scenario_toml).get("arm")
    except tomllib.TOMLDecodeError:
        return None
    return dict(arm) if isinstance(arm, Mapping) else None


def display_urdf(desc: ArmDescription, prefix: str) -> str:
    """The URDF for Foxglove's 3D panel: every link named ``<prefix>/<link>`` (the logged
    frames) and every relative mesh file (or ``package://`` path found beside the URDF) an
    absolute ``file://`` address."""
    root = ET.fromstring(desc.urdf_text)
    rename = {link.name: f"{prefix}/{link.name}" for link in desc.links}
    for e in root.findall("link"):
        e.set("name", rename.get(e.get("name", ""), e.get("name", "")))
    for j in root.findall("joint"):
        for tag in ("parent", "child"):
            ref = j.find(tag)
            if ref is not None:
                ref.set("link", rename.get(ref.get("link", ""), ref.get("link", "")))
    folder = desc.urdf_path.resolve().parent
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn.startswith("package://") and (folder / fn[len("package://"):]).is_file():
            fn = fn[len("package://"):]  # a package path that is the URDF's own folder
        if fn and "://" not in fn:
            mesh.set("filename", (folder / fn).resolve().as_uri())
    return ET.tostring(root, encoding="unicode")


def _transform(t_ns: int, parent: str, child: str, p: Sequence[float],
               quat: Sequence[float]) -> dict[str, Any]:
    return {"timestamp": timestamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "rotation": {"x": float(quat[0]), "y": float(quat[1]), "z": float(quat[2]),
                         "w": float(quat[3])}}


def arm_transforms(desc: ArmDescription, t_ns: int, q: Sequence[float], prefix: str,
                   base_offset: Sequence[float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    """``foxglove.FrameTransforms`` of the arm at ``q``: ``world`` -> ``<prefix>/<root
    link>`` (at ``base_offset``), then one entry per further link, from its parent link."""
    tfs = []
    for link, pose in zip(desc.links, desc.relative_poses(q), strict=True):
        if link.parent is None:
            tfs.append(_transform(t_ns, "world", f"{prefix}/{link.name}", base_offset,
                                  (0.0, 0.0, 0.0, 1.0)))
        else:
            tfs.append(_transform(t_ns, f"{prefix}/{link.parent}", f"{prefix}/{link.name}",
                                  pose[:3], pose[3:]))
    return {"transforms": tfs}


def joint_states(desc: ArmDescription, t_ns: int, q: Sequence[float],
                 qd: Sequence[float] | None = None,
                 tau: Sequence[float] | None = None) -> dict[str, Any]:
    """``foxglove.JointStates``: each controlled joint by name, with its position and,
    when given, velocity and effort (the actuator torque)."""
    joints = []
    for j, name in enumerate(desc.joint_names):
        js: dict[str, Any] = {"name": name, "position": float(q[j])}
        if qd is not None:
            js["velocity"] = float(qd[j])
        if tau is not None:
            js["effort"] = float(tau[j])
        joints.append(js)
    return {"timestamp": timestamp(t_ns), "joints": joints}


def arm_scene_update(desc: ArmDescription, t_ns: int, prefix: str,
                     color: Sequence[float] = (0.2, 0.5, 0.9, 1.0)) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` drawing the arm as lines from each link's origin to its
    children's and a sphere at each child origin (the joints), locked to the link frames."""
    r, g, b, a = (float(c) for c in color)
    rgba = {"r": r, "g": g, "b": b, "a": a}
    dark = {"r": 0.2, "g": 0.2, "b": 0.2, "a": 1.0}
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    zero = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": ident}
    entities = []
    for link in desc.links:
        children = [c for c in desc.links if c.parent == link.name]
        if not children:
            continue
        lines = [{"type": 2, "pose": zero, "thickness": 0.03, "scale_invariant": False,
                  "points": [p for c in children
                             for p in ({"x": 0.0, "y": 0.0, "z": 0.0},
                                       {"x": c.origin[0], "y": c.origin[1], "z": c.origin[2]})],
                  "color": rgba, "colors": [], "indices": []}]
        spheres = [{"pose": {"position": {"x": c.origin[0], "y": c.origin[1],
                                          "z": c.origin[2]}, "orientation": ident},
                    "size": {"x": 0.05, "y": 0.05, "z": 0.05}, "color": dark}
                   for c in children]
        entities.append({
            "timestamp": timestamp(t_ns), "frame_id": f"{prefix}/{link.name}",
            "id": f"{prefix}/{link.name}", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [{"key": "arm", "value": prefix}],
            "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": lines,
            "triangles": [], "texts": [], "models": []})
    return {"deletions": [], "entities": entities}


class UrdfPoseLogger:
    """Logs one URDF arm for Foxglove (topics in the module doc) at a reduced rate.

    :meth:`write` has the signature of :class:`common.logs.foxglove_log.PoseLogger`'s
    (``t_ns``, ``q``) plus optional ``qd`` and ``tau``; it keeps one sample per period. With
    ``threaded`` (the real-time programs) the samples go to a queue that this logger's
    thread turns into messages every 0.1 s (:meth:`close` drains it); without (the lock-step
    writers, which are the writing thread already), the messages are built in the call.
    """

    def __init__(self, log: Any, role: str, desc: ArmDescription,
                 base_offset: Sequence[float] | None = None,
                 rate_hz: float = DEFAULT_RATE_HZ, threaded: bool = False) -> None:
        from common.logs.foxglove_log import BASE_OFFSETS, COLORS

        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.log, self.role, self.desc = log, role, desc
        self.base_offset = tuple(float(v) for v in (
            base_offset if base_offset is not None else BASE_OFFSETS.get(role, (0.0, 0.0, 0.0))))
        self.color = COLORS.get(role, (0.5, 0.5, 0.5, 1.0))
        self.period_ns = int(round(1e9 / rate_hz))
        self._tf = log.channel(f"/{role}/tf", FRAME_TRANSFORMS, FRAME_TRANSFORMS_SCHEMA)
        self._joints = log.channel(f"/{role}/joints", JOINT_STATES, JOINT_STATES_SCHEMA)
        self._scene = log.channel(f"/{role}/scene", SCENE_UPDATE, SCENE_UPDATE_SCHEMA)
        self._urdf = log.channel(f"/{role}/robot_description", ROBOT_DESCRIPTION,
                                 ROBOT_DESCRIPTION_SCHEMA)
        log.add_metadata(ARM_METADATA, desc.metadata())
        attach = getattr(log, "add_attachment", None)  # the MCAP logs: the file itself
        if attach is not None:
            attach(desc.urdf_path.name, URDF_MEDIA_TYPE, desc.urdf_text.encode())
        self._display_urdf = display_urdf(desc, role)
        self._next_ns: int | None = None
        self._next_scene_ns: int | None = None
        self._urdf_written = False
        self.written = 0
        self._queue: deque[tuple[int, list[float], list[float] | None,
                                 list[float] | None]] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name=f"poses-{role}",
                                            daemon=True)
            self._thread.start()

    def write(self, t_ns: int, q: Sequence[float], qd: Sequence[float] | None = None,
              tau: Sequence[float] | None = None) -> bool:
        """Log the arm at ``q`` (and ``qd``, ``tau``) if a period has passed; True if kept."""
        nxt = self._next_ns
        if nxt is not None and t_ns < nxt:
            return False
        self._next_ns = t_ns + self.period_ns if nxt is None or t_ns - nxt > self.period_ns \
            else nxt + self.period_ns
        sample = (t_ns, list(q), None if qd is None else list(qd),
                  None if tau is None else list(tau))
        if self._thread is not None:
            self._queue.append(sample)  # atomic: the loop thread pays nothing more
        else:
            self._emit(*sample)
        self.written += 1
        return True

    def _emit(self, t_ns: int, q: list[float], qd: list[float] | None,
              tau: list[float] | None) -> None:
        log, role = self.log, self.role
        if not self._urdf_written:
            self._urdf_written = True
            log.write(self._urdf, t_ns, {"data": self._display_urdf})
        log.write(self._tf, t_ns, arm_transforms(self.desc, t_ns, q, role, self.base_offset))
        log.write(self._joints, t_ns, joint_states(self.desc, t_ns, q, qd, tau))
        if self._next_scene_ns is None or t_ns >= self._next_scene_ns:
            self._next_scene_ns = t_ns + int(SCENE_PERIOD_S * 1e9)
            log.write(self._scene, t_ns, arm_scene_update(self.desc, t_ns, role, self.color))

    def _drain(self) -> None:
        queue = self._queue
        while queue:
            self._emit(*queue.popleft())

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self._drain()
        self._drain()

    @property
    def thread_id(self) -> int | None:
        """The native id of the logger's thread (None when it writes inline)."""
        return None if self._thread is None else self._thread.native_id

    def close(self) -> None:
        """Write what is queued and stop the thread (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join()
        self._drain()


def make_pose_logger(log: Any, role: str, arm: Mapping[str, Any] | None,
                     threaded: bool = False, base_dir: Path | None = None) -> Any:
    """The pose logger of a side: today's planar :class:`~common.logs.foxglove_log.PoseLogger`
    when the scenario has no ``[arm]`` table (the 2-DOF logs stay as they were), else a
    :class:`UrdfPoseLogger` of the scenario's arm."""
    if not arm:
        from common.logs.foxglove_log import PoseLogger

        return PoseLogger(log, role)
    return UrdfPoseLogger(log, role, load_arm_description(arm, base_dir), threaded=threaded)
