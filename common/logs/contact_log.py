"""The ``/slave/contact`` topic: per-tick contact diagnostics of the slave's environment.

Environments with contact (``common.world.wall``) report through ``Environment.contact_info``
a contact flag, the number of contact points, the penetration depth [m] and the
contact force F_c the slave applies to the environment (magnitude and planar
components, N). Programs write them as ``/slave/contact`` messages (JSON, with ``t`` and
``k`` like every node topic) into ``slave.mcap``: the lock-step engine through its
batched writer, the real-time slave program directly. ``common.review.contact`` reads
them from there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # readers of the topic (the review) need not import the writer
    from common.logs.mcap_log import InlineMcapLog, McapLog

CONTACT_TOPIC = "/slave/contact"
_NUM = {"type": "number"}
CONTACT_SCHEMA: dict[str, Any] = {
    "title": "teleop.Contact", "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time [s]"},
        "k": {"type": "integer", "description": "tick index"},
        "in_contact": {"type": "number", "description": "1 if any contact point"},
        "points": {"type": "number", "description": "number of contact points"},
        "penetration": {"type": "number", "description": "largest penetration [m]"},
        "force": {"type": "number", "description": "|F_c|, force on the environment [N]"},
        "fx": _NUM, "fy": _NUM,
        "px": {"type": "number", "description": "mean contact position x [m]"},
        "py": {"type": "number", "description": "mean contact position y [m]"},
        "link": {"type": "number", "description": "touching link index (-1: several)"},
    },
    "required": ["t", "k", "in_contact", "penetration", "force"],
    "additionalProperties": True,
}


class ContactLog:
    """Writes ``/slave/contact`` messages to the slave's MCAP log."""

    def __init__(self, log: McapLog | InlineMcapLog) -> None:
        self.log = log
        self.ch = log.channel(CONTACT_TOPIC, CONTACT_SCHEMA["title"], CONTACT_SCHEMA)

    def write(self, k: int, t: float, t_ns: int, info: dict[str, float]) -> None:
        self.log.write(self.ch, t_ns, {"t": t, "k": k, **info})
