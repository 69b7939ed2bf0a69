"""A person in the loop: operator kinds ``live`` and ``recorded`` (tau_op of eq. 1).

``[operator] kind = "live"``: the person's input (a browser page, the Foxglove app, a
gamepad: :mod:`common.realtime.operator_sources`) moves a target, and the pure
:class:`~common.control.hand.LiveHand` turns it into tau_op with a bounded joint-space
spring-damper, a clutch and a stale-input timeout. The sources run in their own threads
and hand inputs to an :class:`InputMailbox`, which checks each one
(:func:`parse_setpoint`, :meth:`InputMailbox.submit`) and keeps only the newest; the
1 kHz loop takes it at the start of a tick (:meth:`LiveOperator.torque`) and never waits.
Every input the hand applied is logged on ``/operator/input`` with its arrival time and
the tick that applied it; the rejected ones are counted by reason (``/operator/status``).

``[operator] kind = "recorded", path = "RUN/master.mcap"``: the ``/operator/input`` of a
live run, offered to the same hand at the same ticks, with the hand's parameters of that
run (its scenario, stored in the MCAP metadata): the same tau_op for the same arm states.

Keys of ``kind = "live"`` (all optional): ``k_h``, ``b_h``, ``tau_max`` (per joint),
``timeout_ms`` (200), ``ramp_ms`` (100), ``max_rate`` (rad/s per joint), ``q_min``,
``q_max`` (targets outside are rejected), ``max_input_hz`` (per source; more frequent
inputs are rejected), ``script`` (lock-step and tests: ``[[t, q1, q2, clutch], ...]``
inputs that arrive at time t).

On an arm from a URDF the hand is in task space (``space = "auto"``, the default, or
``"task"``; ``"joint"`` keeps the joint-space hand): the target is the tip position
[m], :class:`~common.control.hand.TaskSpaceHand` (``tau_op = J^T F``) with the keys
``stiffness``, ``damping``, ``f_max``, the workspace box ``x_min``, ``x_max`` (targets
outside are rejected; default: the box of the tip positions the arm reaches within its
joint limits, :func:`reach_box`, above the base plane z = 0) and ``max_speed`` (the
target's speed limit [m/s] per axis); script rows are then ``[t, x, y, z, clutch]``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.control.hand import (
    JointSpaceHand,
    LiveHand,
    LiveHandParams,
    OperatorInput,
    TaskSpaceHand,
)
from common.world.operators import Operator, register_operator

#: Largest setpoint message accepted [bytes] (a setpoint is ~100 bytes).
MAX_INPUT_BYTES = 4096
#: Topics of the operator's log (the same in lock-step and real time).
INPUT_TOPIC = "/operator/input"
STATUS_TOPIC = "/operator/status"
_SETPOINT_KEYS = {"target", "velocity", "clutch", "t"}


class Rejected(ValueError):
    """An input that fails a check; ``reason`` is the counter it is counted under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def _vector(value: Any, n: int, key: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise Rejected("malformed", f"{key} must be a list of {n} numbers")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise Rejected("malformed", f"{key} must hold numbers, got {x!r}")
        x = float(x)
        if not math.isfinite(x):
            raise Rejected("non_finite", f"{key} holds {x!r}")
        out.append(x)
    return out


def check_setpoint(obj: Any, limits: LiveHandParams, n: int) -> tuple[
        list[float] | None, list[float] | None, bool | None]:
    """A decoded setpoint ``{"target": [...], "velocity": [...], "clutch": bool}`` checked:
    (target, velocity, clutch), or :class:`Rejected`. Targets must lie within
    ``[q_min, q_max]``, velocities within ``max_rate``."""
    if not isinstance(obj, dict):
        raise Rejected("malformed", "a setpoint is a JSON object")
    unknown = set(obj) - _SETPOINT_KEYS
    if unknown:
        raise Rejected("malformed", f"unknown key(s) {sorted(unknown)}; "
                                    f"allowed: {sorted(_SETPOINT_KEYS)}")
    target = velocity = None
    clutch = obj.get("clutch")
    if clutch is not None and not isinstance(clutch, bool):
        raise Rejected("malformed", "clutch must be true or false")
    if obj.get("target") is not None:
        target = _vector(obj["target"], n, "target")
        for j, x in enumerate(target):
            if not limits.q_min[j] <= x <= limits.q_max[j]:
                raise Rejected("out_of_range", f"target[{j}] = {x} outside "
                                               f"[{limits.q_min[j]}, {limits.q_max[j]}] "
                                               f"{limits.unit}")
    if obj.get("velocity") is not None:
        velocity = _vector(obj["velocity"], n, "velocity")
        for j, v in enumerate(velocity):
            if abs(v) > limits.max_rate[j]:
                raise Rejected("out_of_range", f"velocity[{j}] = {v} beyond "
                                               f"+-{limits.max_rate[j]} {limits.unit}/s")
    if target is None and velocity is None and clutch is None:
        raise Rejected("malformed", "a setpoint needs target, velocity or clutch")
    return target, velocity, clutch


def parse_setpoint(data: bytes | str, limits: LiveHandParams, n: int) -> tuple[
        list[float] | None, list[float] | None, bool | None]:
    """:func:`check_setpoint` of one JSON message (at most :data:`MAX_INPUT_BYTES`)."""
    if len(data) > MAX_INPUT_BYTES:
        raise Rejected("oversize", f"{len(data)} bytes > {MAX_INPUT_BYTES}")
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise Rejected("malformed", f"not JSON ({exc})") from None
    return check_setpoint(obj, limits, n)


REASONS = ("malformed", "non_finite", "out_of_range", "oversize", "too_frequent")
#: Inputs one source may send at once above its rate (a burst the network or a client
#: library delivers together is not refused).
SOURCE_BURST = 10.0


class RateGate:
    """Token bucket: :meth:`allow` is True for at most ``rate_hz`` messages per second
    (after a burst of up to ``burst``)."""

    def __init__(self, rate_hz: float, burst: float = 20.0, now_ns: int | None = None) -> None:
        self.rate = rate_hz / 1e9  # tokens per ns
        self.burst = burst
        self.tokens = burst
        self.last_ns = time.monotonic_ns() if now_ns is None else now_ns
        self.dropped = 0  # messages refused (the caller counts them here)

    def allow(self, now_ns: int | None = None) -> bool:
        """Take a token if there is one."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        tokens = min(self.burst, self.tokens + (now - self.last_ns) * self.rate)
        self.last_ns = now
        if tokens >= 1.0:
            self.tokens = tokens - 1.0
            return True
        self.tokens = tokens
        return False

    @property
    def period_s(self) -> float:
        """Seconds per token."""
        return 1e-9 / self.rate


class InputMailbox:
    """Where input sources (threads) hand inputs to the loop: checked, newest only.

    :meth:`submit` (any thread) checks a setpoint and the source's rate and stores it;
    :meth:`take` (the loop) returns the newest since the last take, or None. A lock
    guards one reference swap; the loop never waits for a source."""

    def __init__(self, limits: LiveHandParams, n: int, max_input_hz: float) -> None:
        self.limits = limits
        self.n = n
        self.max_input_hz = max_input_hz
        self._lock = threading.Lock()
        self._newest: tuple[int, str, Any] | None = None
        self._gates: dict[str, RateGate] = {}  # per source, on arrival times
        self.accepted = 0
        self.superseded = 0  # accepted, then replaced by a newer one before a tick took it
        self.rejected = dict.fromkeys(REASONS, 0)
        self.last_error = ""
        self.last_error_ns = 0  # when last_error was set (time.time_ns)
        #: inputs checked in another process (the operator server's child,
        #: :class:`~common.realtime.operator_sources.server_process.RemoteInputs`):
        #: polled by :meth:`take`, their counters merged by :meth:`counts`
        self._remotes: tuple[Any, ...] = ()

    def attach(self, remote: Any) -> None:
        """Also take the inputs of ``remote`` (``poll()`` -> an item or None, never
        blocking; ``counts()``), before any tick runs."""
        self._remotes = (*self._remotes, remote)

    def reject(self, reason: str, detail: str = "") -> None:
        """Count an input rejected before it could be submitted (e.g. a too large frame)."""
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            self.last_error = f"{reason}: {detail}" if detail else reason
            self.last_error_ns = time.time_ns()

    def submit(self, data: bytes | str | dict[str, Any], source: str,
               arrival_ns: int | None = None) -> bool:
        """Check one input (JSON text or an already decoded object) from ``source`` and
        store it as the newest; False (counted by reason) if rejected."""
        now = time.time_ns() if arrival_ns is None else arrival_ns
        try:
            if isinstance(data, dict):
                parsed = check_setpoint(data, self.limits, self.n)
            else:
                parsed = parse_setpoint(data, self.limits, self.n)
        except Rejected as exc:
            self.reject(exc.reason, str(exc))
            return False
        with self._lock:
            gate = self._gates.get(source)
            if gate is None:
                gate = self._gates[source] = RateGate(self.max_input_hz, SOURCE_BURST, now)
            if not gate.allow(now):
                self.rejected["too_frequent"] += 1
                self.last_error = f"too_frequent: {source}"
                self.last_error_ns = time.time_ns()
                return False
            if self._newest is not None:
                self.superseded += 1
            self._newest = (now, source, parsed)
            self.accepted += 1
        return True

    def take(self) -> tuple[int, str, Any] | None:
        """The newest accepted input since the last call (arrival ns, source, parsed),
        of this process's sources or an attached remote's (the later arrival wins; the
        other counts as superseded)."""
        for remote in self._remotes:
            item = remote.poll()
            if item is not None:
                with self._lock:
                    mine = self._newest
                    if mine is None or mine[0] <= item[0]:
                        self._newest = item
                    if mine is not None:
                        self.superseded += 1
        if self._newest is None:  # the common case, without the lock
            return None
        with self._lock:
            item, self._newest = self._newest, None
        return item

    def counts(self) -> dict[str, Any]:
        """Accepted, superseded and rejected counts (by reason), this process's sources'
        and the attached remotes' together."""
        with self._lock:
            out = {"accepted": self.accepted, "superseded": self.superseded,
                   "rejected": dict(self.rejected)}
            last, last_ns = self.last_error, self.last_error_ns
        for remote in self._remotes:
            rc = remote.counts()
            out["accepted"] += rc["accepted"]
            out["superseded"] += rc["superseded"]
            for reason, k in rc["rejected"].items():
                out["rejected"][reason] = out["rejected"].get(reason, 0) + k
            if rc["last_error"] and rc["last_error_ns"] >= last_ns:
                last, last_ns = rc["last_error"], rc["last_error_ns"]
        out["rejected_total"] = sum(out["rejected"].values())
        out["last_error"] = last
        return out


def _per_joint(value: tuple[float, ...], n: int, name: str, positive: bool = True) -> None:
    if len(value) != n:
        raise ValueError(f"{name} needs {n} values (one per joint), got {list(value)}")
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) \
                or (positive and x < 0):
            raise ValueError(f"{name} must hold finite numbers{' >= 0' if positive else ''}, "
                             f"got {list(value)}")


#: Random joint configurations :func:`reach_box` samples (seeded: the same box each time).
REACH_SAMPLES = 2000
HAND_SPACES = ("auto", "joint", "task")


def reach_box(arm: Any, samples: int = REACH_SAMPLES) -> tuple[tuple[float, ...],
                                                               tuple[float, ...]]:
    """The default workspace box of a task-space hand: the bounding box of the tip
    positions of ``samples`` joint configurations drawn uniformly within the arm's joint
    limits (Pinocchio's; +-pi where a joint has none), its floor raised to the base
    plane z = 0 (a target below it would be in the table the arm stands on). Seeded,
    so a run and its replay get the same box."""
    import numpy as np

    n = int(arm.n)
    lo, hi = np.full(n, -math.pi), np.full(n, math.pi)
    pin_model = getattr(arm, "model", None)
    if pin_model is not None and hasattr(pin_model, "lowerPositionLimit"):
        lo = np.maximum(lo, np.asarray(pin_model.lowerPositionLimit, dtype=float))
        hi = np.minimum(hi, np.asarray(pin_model.upperPositionLimit, dtype=float))
    rng = np.random.default_rng(0)
    tips = np.array([arm.tip_position(list(q)) for q in rng.uniform(lo, hi, (samples, n))])
    x_min, x_max = tips.min(axis=0), tips.max(axis=0)
    x_min[2] = max(float(x_min[2]), 0.0)
    return (tuple(round(float(v), 3) for v in x_min),
            tuple(round(float(v), 3) for v in x_max))


def _box(value: tuple[float, ...] | None, name: str) -> None:
    if value is None:
        return
    if len(value) != 3 or not all(isinstance(x, int | float) and not isinstance(x, bool)
                                  and math.isfinite(x) for x in value):
        raise ValueError(f"{name} must be [x, y, z] in metres (finite numbers), got "
                         f"{list(value) if isinstance(value, tuple) else value!r}")


@dataclass(frozen=True)
class LiveConfig:
    k_h: tuple[float, ...] = (3.0, 2.0)  # hand stiffness [N m/rad]
    b_h: tuple[float, ...] = (1.0, 0.5)  # hand damping [N m s/rad]
    tau_max: tuple[float, ...] = (2.0, 1.0)  # the hand's torque bound [N m]
    timeout_ms: float = 200.0  # stale input: the hand lets go
    ramp_ms: float = 100.0  # tau_op ramps to zero (and up on engaging) over this
    max_rate: tuple[float, ...] = (1.5, 1.5)  # target speed limit [rad/s]
    q_min: tuple[float, ...] = (-2.6, -2.6)  # targets outside are rejected [rad]
    q_max: tuple[float, ...] = (2.6, 2.6)  # targets outside are rejected [rad]
    max_input_hz: float = 250.0  # per source; more frequent inputs are rejected
    #: lock-step and tests: inputs ``[t, q_1, ..., q_n, clutch]`` arriving at time t [s]
    #: (``[t, x, y, z, clutch]`` for a task-space hand)
    script: tuple[tuple[float, ...], ...] = field(default_factory=tuple)
    #: "auto": task space on an arm from a URDF, joint space on the planar arm
    space: str = "auto"
    stiffness: float = 300.0  # task space: K [N/m]
    damping: float = 30.0  # task space: D [N s/m]
    f_max: float = 20.0  # task space: bound on |F| [N]
    max_speed: float = 0.25  # task space: target speed limit [m/s per axis]
    x_min: tuple[float, ...] | None = None  # task space: workspace box [m]; None: reach
    x_max: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.space not in HAND_SPACES:
            raise ValueError(f"space must be one of {list(HAND_SPACES)}, got {self.space!r}")
        for name in ("stiffness", "damping", "f_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if isinstance(self.max_speed, bool) or not isinstance(self.max_speed, int | float) \
                or not (math.isfinite(self.max_speed) and 0 < self.max_speed <= 5.0):
            raise ValueError(f"max_speed must be in (0, 5] m/s, got {self.max_speed!r}")
        _box(self.x_min, "x_min")
        _box(self.x_max, "x_max")
        if (self.x_min is None) != (self.x_max is None):
            raise ValueError("x_min and x_max come together (or neither: the arm's reach)")
        if self.x_min is not None and self.x_max is not None and any(
                lo >= hi for lo, hi in zip(self.x_min, self.x_max, strict=True)):
            raise ValueError(f"x_min must be below x_max, got {list(self.x_min)}, "
                             f"{list(self.x_max)}")
        n = len(self.k_h)
        if n == 0:
            raise ValueError("live: k_h needs one value per joint")
        for name in ("k_h", "b_h", "tau_max", "max_rate"):
            _per_joint(tuple(getattr(self, name)), n, name)
        for name in ("q_min", "q_max"):
            _per_joint(tuple(getattr(self, name)), n, name, positive=False)
        if any(lo >= hi for lo, hi in zip(self.q_min, self.q_max, strict=True)):
            raise ValueError(f"q_min must be below q_max, got {list(self.q_min)}, "
                             f"{list(self.q_max)}")
        for name in ("timeout_ms", "ramp_ms", "max_input_hz"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{name} must be a number, got {v!r}")
        if not (math.isfinite(self.timeout_ms) and 0 < self.timeout_ms <= 60_000):
            raise ValueError(f"timeout_ms must be in (0, 60000], got {self.timeout_ms!r}")
        if not (math.isfinite(self.ramp_ms) and 0 <= self.ramp_ms <= 10_000):
            raise ValueError(f"ramp_ms must be in [0, 10000], got {self.ramp_ms!r}")
        if not (math.isfinite(self.max_input_hz) and 0 < self.max_input_hz <= 1000):
            raise ValueError(f"max_input_hz must be in (0, 1000], got {self.max_input_hz!r}")
        allowed = {"joint": {n + 2}, "task": {5}, "auto": {n + 2, 5}}[self.space]
        for row in self.script:
            if not isinstance(row, list | tuple) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in row):
                raise ValueError(f"script rows are lists of numbers, got {row!r}")
            if len(row) not in allowed:
                raise ValueError(f"script rows are [t, q_1..q_{n}, clutch] (joint space) or "
                                 f"[t, x, y, z, clutch] (task space), got {list(row)}")

    def task_space_on(self, arm: Any) -> bool:
        """Whether the hand on ``arm`` (a model, or None) is in task space: ``space =
        "task"``, or ``"auto"`` on an arm from a URDF (anything but the planar arm)."""
        from common.control.arm_model import PlanarArmModel

        if arm is None or self.space == "joint":
            return False
        return self.space == "task" or not isinstance(arm, PlanarArmModel)

    def task_hand(self, arm: Any) -> LiveHand:
        """A fresh task-space :class:`~common.control.hand.LiveHand` on ``arm``'s tip,
        limited to the workspace box (``x_min``, ``x_max``, or :func:`reach_box`) and
        ``max_speed``."""
        if self.x_min is not None and self.x_max is not None:
            lo, hi = tuple(self.x_min), tuple(self.x_max)
        else:
            lo, hi = reach_box(arm)
        params = LiveHandParams(timeout_s=self.timeout_ms / 1e3, ramp_s=self.ramp_ms / 1e3,
                                max_rate=(float(self.max_speed),) * 3,
                                q_min=tuple(float(x) for x in lo),
                                q_max=tuple(float(x) for x in hi), unit="m")
        for row in self.script:
            if len(row) != 5:
                raise ValueError(f"script rows of a task-space hand are [t, x, y, z, "
                                 f"clutch], got {list(row)}")
        return LiveHand(TaskSpaceHand(arm, self.stiffness, self.damping, self.f_max), params)

    def hand_on(self, arm: Any) -> LiveHand:
        """The hand for ``arm`` (:meth:`task_space_on`): task space or joint space."""
        return self.task_hand(arm) if self.task_space_on(arm) else self.hand()

    def params(self) -> LiveHandParams:
        """The pure hand's limits."""
        return LiveHandParams(timeout_s=self.timeout_ms / 1e3, ramp_s=self.ramp_ms / 1e3,
                              max_rate=tuple(float(x) for x in self.max_rate),
                              q_min=tuple(float(x) for x in self.q_min),
                              q_max=tuple(float(x) for x in self.q_max))

    def hand(self) -> LiveHand:
        """A fresh :class:`~common.control.hand.LiveHand` with these parameters."""
        return LiveHand(JointSpaceHand(tuple(self.k_h), tuple(self.b_h), tuple(self.tau_max)),
                        self.params())


class LiveOperator(Operator):
    """tau_op from a person's live input (module doc); sources submit to ``mailbox``."""

    kind = "live"
    config_cls = LiveConfig

    def __init__(self, config: LiveConfig) -> None:
        super().__init__(config)
        self.live = config.hand()
        n = self.live.n
        self.mailbox = InputMailbox(self.live.p, self.live.m, config.max_input_hz)
        self._script = sorted((tuple(r) for r in config.script), key=lambda r: r[0])
        self._script_i = 0
        self.t0_ns: int | None = None  # the run's t0 (CLOCK_REALTIME); None: lock-step
        #: (topic, log time ns, message) to log; the lock-step engine and the runner
        #: write and clear it
        self.events: list[tuple[str, int, dict[str, Any]]] = []
        self.last_tau: list[float] = [0.0] * n
        self._next_status = 1.0

    def attach_arm(self, model: Any) -> None:
        """On an arm from a URDF (or with ``space = "task"``) the hand moves to task space
        (:meth:`LiveConfig.hand_on`); its mailbox then checks 3 coordinates against the
        workspace box. Called when the master side is built, before any source starts."""
        cfg: LiveConfig = self.cfg
        if not cfg.task_space_on(model):
            n = self.live.m
            bad = [list(r) for r in cfg.script if len(r) != n + 2]
            if cfg.space != "task" and bad:
                raise ValueError(f"script rows of a joint-space hand are [t, q_1..q_{n}, "
                                 f"clutch], got {bad[0]} (rows [t, x, y, z, clutch] need an "
                                 "arm from a URDF or space = \"task\")")
            return
        self.live = cfg.task_hand(model)
        self.mailbox = InputMailbox(self.live.p, self.live.m, cfg.max_input_hz)
        self.last_tau = [0.0] * self.live.n

    @property
    def task_space(self) -> bool:
        """Whether the hand's target is the tip position (3 coordinates, metres)."""
        return isinstance(self.live.hand, TaskSpaceHand)

    def start(self, t0_ns: int) -> None:
        """Real time: the run starts at ``t0_ns`` on the host's true clock
        (``time.time_ns``, which stamps the inputs' arrivals, not an emulated clock of the
        side); inputs' arrival times count from it."""
        self.t0_ns = t0_ns

    def _scripted(self, t: float) -> None:
        n = self.live.m
        while self._script_i < len(self._script) and self._script[self._script_i][0] <= t:
            row = self._script[self._script_i]
            self._script_i += 1
            obj = {"target": [float(x) for x in row[1:1 + n]], "clutch": bool(row[1 + n])}
            t_in_ns = int(round(row[0] * 1e9)) + (self.t0_ns or 0)  # on the run's clock
            self.mailbox.submit(obj, "script", arrival_ns=t_in_ns)

    def torque(self, t: float, q: list[float], qd: list[float]) -> list[float]:
        if self._script:
            self._scripted(t)
        item = self.mailbox.take()
        if item is not None:
            arrival_ns, source, (target, velocity, clutch) = item
            t0 = self.t0_ns
            t_in = arrival_ns * 1e-9 if t0 is None else (arrival_ns - t0) * 1e-9
            inp = OperatorInput(t_in, target, velocity, clutch, source)
            self.live.offer(inp)
            apply_ns = time.time_ns() if t0 is not None else int(round(t * 1e9))
            msg: dict[str, Any] = inp.as_dict()
            msg.update(t=t, arrival_ns=arrival_ns, apply_ns=apply_ns,
                       latency_ms=(apply_ns - arrival_ns) / 1e6)
            self.events.append((INPUT_TOPIC, arrival_ns if t0 is not None
                                else int(round(t * 1e9)), msg))
        tau = self.live.step(t, q, qd)
        self.last_tau = tau
        if t >= self._next_status:
            self._next_status += 1.0
            self.emit_status(t)
        return tau

    def emit_status(self, t: float) -> None:
        """Queue an ``/operator/status`` message (the counters) for time t [s]; once a
        second, and at the end of the run."""
        st: dict[str, Any] = self.mailbox.counts()
        st.update(t=t, weight=self.live.weight, clutch=self.live.clutch)
        self.events.append((STATUS_TOPIC, int(round(t * 1e9)) if self.t0_ns is None
                            else time.time_ns(), st))


def _read_recording(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The ``[operator]`` table of the recorded run and its ``/operator/input`` messages."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    from mcap.reader import make_reader

    if not path.is_file():
        raise ValueError(f"recorded operator: {str(path)!r} is not a file (expected a run's "
                         "master.mcap with /operator/input)")
    table: dict[str, Any] | None = None
    inputs: list[dict[str, Any]] = []
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            for meta in reader.iter_metadata():
                toml_text = meta.metadata.get("scenario_toml")
                if toml_text:
                    table = tomllib.loads(toml_text).get("operator", {})
            fh.seek(0)
            for _s, _c, message in make_reader(fh).iter_messages(topics=[INPUT_TOPIC]):
                inputs.append(json.loads(message.data))
    except Exception as exc:  # a truncated or foreign file: one clear line
        raise ValueError(f"recorded operator: cannot read {str(path)!r}: {exc}") from None
    if table is None or table.get("kind") != "live":
        raise ValueError(f"recorded operator: {str(path)!r} is not the log of a run with "
                         "[operator] kind = \"live\"")
    inputs.sort(key=lambda m: m["t"])
    return table, inputs


@dataclass(frozen=True)
class RecordedConfig:
    path: str = ""  # the recorded live run's master.mcap (its /operator/input)

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("recorded operator: set path = \"RUN/master.mcap\" (a live run)")


class RecordedOperator(Operator):
    """The ``/operator/input`` of a live run replayed into the same hand (module doc)."""

    kind = "recorded"
    config_cls = RecordedConfig

    def __init__(self, config: RecordedConfig) -> None:
        super().__init__(config)
        table, self.inputs = _read_recording(Path(config.path).expanduser())
        # the recorded run's hand, without its script (the log holds what it applied)
        table = {k: v for k, v in table.items() if k not in ("kind", "script")}
        try:
            self.live_cfg = LiveConfig(**table)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"recorded operator: the run's [operator] table: {exc}") from None
        self.live = self.live_cfg.hand()
        self._i = 0

    def attach_arm(self, model: Any) -> None:
        """The recorded run's hand on this arm: task space on an arm from a URDF, as the
        live run had it (the same keys, so the same workspace box and limits)."""
        if self.live_cfg.task_space_on(model):
            self.live = self.live_cfg.task_hand(model)

    def torque(self, t: float, q: list[float], qd: list[float]) -> list[float]:
        inputs = self.inputs
        while self._i < len(inputs) and inputs[self._i]["t"] <= t + 1e-9:
            m = inputs[self._i]
            self._i += 1
            self.live.offer(OperatorInput(m["t_in"], m["target"], m["velocity"], m["clutch"],
                                          m["source"]))
        return self.live.step(t, q, qd)


register_operator(LiveOperator)
register_operator(RecordedOperator)
