"""The ``/slave/contact`` topic: per-tick contact diagnostics of the slave's environment.

Environments with contact (``common.wall``) report through ``Environment.contact_info``
a contact flag, the number of contact points, the penetration depth [m] and the
contact force F_c the slave applies to the environment (magnitude and planar
components, N). Programs write them as ``/slave/contact`` messages (JSON, with ``t`` and
``k`` like every node topic). In lock-step runs they go to ``contact.mcap`` beside
``master.mcap`` and ``slave.mcap`` (the node logs are written by a separate batched
writer); a real-time slave may write the same topic into its own ``slave.mcap``.
``common.review_contact`` reads either.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from common.mcap_log import McapLog

CONTACT_TOPIC = "/slave/contact"
CONTACT_FILE = "contact.mcap"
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
    """Writes ``/slave/contact`` messages to an MCAP log (its own file, or a shared one)."""

    def __init__(self, log: McapLog, owns: bool = False) -> None:
        self.log = log
        self._owns = owns
        self.ch = log.channel(CONTACT_TOPIC, CONTACT_SCHEMA["title"], CONTACT_SCHEMA)

    @classmethod
    def open(cls, out_dir: Path, metadata: dict[str, str] | None = None) -> ContactLog:
        """A ContactLog writing ``out_dir/contact.mcap``."""
        return cls(McapLog(Path(out_dir) / CONTACT_FILE, metadata=metadata), owns=True)

    def write(self, k: int, t: float, t_ns: int, info: dict[str, float]) -> None:
        self.log.write(self.ch, t_ns, {"t": t, "k": k, **info})

    def close(self) -> None:
        if self._owns:
            self.log.close()
