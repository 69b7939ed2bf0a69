"""Foxglove-ready pose logging of the planar arms (3D panel).

:class:`PoseLogger` writes, at a reduced rate (default 50 Hz, so a 1 kHz loop pays
for one integer comparison per tick and one message every 20 ticks):

* ``/<role>/tf``: ``foxglove.FrameTransforms`` with the frames
  ``world`` -> ``<role>/base`` (the base offset) -> ``<role>/link1`` (joint 1)
  -> ``<role>/link2`` (joint 2) -> ``<role>/ee`` (tip);
* ``/<role>/scene``: ``foxglove.SceneUpdate`` drawing the links as boxes and the joints
  as cylinders, locked to those frames. It is repeated once a second so that seeking
  anywhere in a recording shows the arms.

The master and the slave are placed side by side (:data:`BASE_OFFSETS`) so both arms
show in one 3D panel when both MCAP files are opened together.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from common.control.arm_model import LinkParams
from common.logs.foxglove_schemas import (
    FRAME_TRANSFORMS,
    FRAME_TRANSFORMS_SCHEMA,
    SCENE_UPDATE,
    SCENE_UPDATE_SCHEMA,
    planar_arm_scene_update,
    planar_arm_transforms,
)
from common.world.urdf import load_link_params

__all__ = ["BASE_OFFSETS", "COLORS", "DEFAULT_RATE_HZ", "PoseLogger", "pose_topics"]

#: Default logging rate of the poses [Hz].
DEFAULT_RATE_HZ = 50.0
#: Base of each arm in the ``world`` frame [m]: side by side along y.
BASE_OFFSETS: dict[str, tuple[float, float, float]] = {
    "master": (0.0, 0.4, 0.0),
    "slave": (0.0, -0.4, 0.0),
}
#: RGBA colour of each arm's links.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "master": (0.2, 0.5, 0.9, 1.0),
    "slave": (0.95, 0.45, 0.1, 1.0),
}
#: Seconds between repeated scene updates.
SCENE_PERIOD_S = 1.0


def pose_topics(role: str) -> tuple[str, str]:
    """(transforms topic, scene topic) of a role."""
    return f"/{role}/tf", f"/{role}/scene"


class PoseLogger:
    """Logs one arm's link poses as Foxglove FrameTransforms + SceneUpdate.

    Args:
        log: an :class:`common.logs.mcap_log.McapLog` (anything with ``channel``/``write``).
        role: ``"master"`` or ``"slave"`` (frame prefix and topic namespace).
        link_params: link lengths; read from the arm's URDF when ``None``.
        base_offset: (x, y, z) of the arm's base in ``world``; the role's default of
            :data:`BASE_OFFSETS` when ``None``.
        rate_hz: maximum rate of the transforms (calls in between are skipped).
    """

    def __init__(self, log: Any, role: str, link_params: LinkParams | None = None,
                 base_offset: Sequence[float] | None = None,
                 rate_hz: float = DEFAULT_RATE_HZ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.log = log
        self.role = role
        params = link_params or load_link_params()
        self.link_lengths = (float(params.l1), float(params.l2))
        self.base_offset = tuple(float(v) for v in
                                 (base_offset if base_offset is not None
                                  else BASE_OFFSETS.get(role, (0.0, 0.0, 0.0))))
        self.color = COLORS.get(role, (0.5, 0.5, 0.5, 1.0))
        self.period_ns = int(round(1e9 / rate_hz))
        tf_topic, scene_topic = pose_topics(role)
        self._tf = log.channel(tf_topic, FRAME_TRANSFORMS, FRAME_TRANSFORMS_SCHEMA)
        self._scene = log.channel(scene_topic, SCENE_UPDATE, SCENE_UPDATE_SCHEMA)
        self._next_ns: int | None = None
        self._next_scene_ns: int | None = None
        self.written = 0

    @property
    def thread_id(self) -> int | None:
        """None: it writes in the caller's thread (:class:`~common.logs.arm_log.UrdfPoseLogger`
        may have a thread of its own)."""
        return None

    def close(self) -> None:
        """Nothing to finish: each call has written its messages (as
        :meth:`~common.logs.arm_log.UrdfPoseLogger.close` finishes its thread's)."""

    def write(self, t_ns: int, q: Sequence[float], qd: Sequence[float] | None = None,
              tau: Sequence[float] | None = None) -> bool:
        """Log the arm at joint angles ``q`` if a period has passed; True if written.
        ``qd`` and ``tau`` are not drawn (the signature of
        :class:`common.logs.arm_log.UrdfPoseLogger`'s, which logs them as joint states)."""
        nxt = self._next_ns
        if nxt is not None and t_ns < nxt:
            return False
        self._next_ns = t_ns + self.period_ns if nxt is None or t_ns - nxt > self.period_ns \
            else nxt + self.period_ns
        self.log.write(self._tf, t_ns, planar_arm_transforms(
            t_ns, q, self.link_lengths, base_offset=self.base_offset, prefix=self.role))
        if self._next_scene_ns is None or t_ns >= self._next_scene_ns:
            self._next_scene_ns = t_ns + int(SCENE_PERIOD_S * 1e9)
            self.log.write(self._scene, t_ns, planar_arm_scene_update(
                t_ns, self.link_lengths, prefix=self.role, color=self.color))
        self.written += 1
        return True
