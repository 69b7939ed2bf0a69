"""What the person sees of the master: the newest values, handed over by the 1 kHz loop.

:meth:`OperatorFeedback.offer` is called once per tick by the real-time runner and only
stores one tuple (no lock, no copy); the sources' threads read :meth:`OperatorFeedback.view`
at their own rate (the page at 30 Hz). On a task-space hand the view also holds the
positions of the arm's joint origins and tip, the master's now and the slave's as the
master sees it (:meth:`~common.control.arm_model.ArmModel.chain_points` of the hand's
own arm model, which never touches the loop's state from this thread), which the page
projects on two planes."""

from __future__ import annotations

import math
from typing import Any


class OperatorFeedback:
    """The newest tick's values for the page (see the module doc)."""

    def __init__(self, operator: Any, link_lengths: tuple[float, ...] | None = None) -> None:
        self.operator = operator  # the LiveOperator (its hand's target, clutch, weight)
        if link_lengths is None:  # the planar arm's, from its URDF (the page draws them)
            from common.world.urdf import load_link_params

            p = load_link_params()
            link_lengths = (float(p.l1), float(p.l2))
        self.link_lengths = list(link_lengths)
        self._latest: tuple[Any, ...] | None = None

    def chain(self, q: list[float] | None) -> list[list[float]] | None:
        """The points of the arm's drawing at ``q`` [m, world frame, to 0.1 mm]: the base,
        each joint's origin and the tip (the arm model's
        :meth:`~common.control.arm_model.ArmModel.chain_points`; None in joint space or
        without ``q``)."""
        hand = getattr(self.operator.live, "hand", None)
        arm = getattr(hand, "arm", None)
        points = None if q is None or arm is None else arm.chain_points(q)
        return None if points is None else [[round(v, 4) for v in p] for p in points]

    def offer(self, t: float, q: list[float], tau_cmd: list[float], tau_op: list[float],
              peer_q: list[float] | None, delay_s: float, safety: str) -> None:
        """The loop's newest values: master q, the rendered torque (the actuator's
        tau_m, what the hand feels), tau_op, the slave's q as received, the measured
        one-way delay of the newest message and the safety state."""
        self._latest = (t, q, tau_cmd, tau_op, peer_q, delay_s, safety)

    def view(self) -> dict[str, Any] | None:
        """The newest values as a JSON-ready dict (None before the first tick)."""
        latest = self._latest
        if latest is None:
            return None
        t, q, tau_cmd, tau_op, peer_q, delay_s, safety = latest
        live = self.operator.live
        counts = self.operator.mailbox.counts()
        task: dict[str, Any] = {"space": "joint"}
        if getattr(self.operator, "task_space", False):  # the tip the hand last computed
            tip = live.hand.last_tip
            task = {"space": "task", "tip": None if tip is None else list(tip),
                    "box": [list(live.p.q_min), list(live.p.q_max)],
                    "max_speed": live.p.max_rate[0], "frames_master": self.chain(list(q)),
                    "frames_slave": self.chain(None if peer_q is None else list(peer_q))}
        return {**task, "t": t, "q_master": list(q), "q_slave_seen": None if peer_q is None
                else list(peer_q), "rendered_torque": list(tau_cmd), "tau_op": list(tau_op),
                "delay_ms": None if not math.isfinite(delay_s) else delay_s * 1e3,
                "safety": safety, "target": None if live.target is None else list(live.target),
                "clutch": live.clutch, "weight": live.weight,
                "accepted": counts["accepted"], "rejected": counts["rejected_total"],
                "last_error": counts["last_error"], "links": self.link_lengths}
