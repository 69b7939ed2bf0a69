"""Log topics of the master and slave programs and their JSON schemas.

Every program writes one MCAP file; each tick of a node produces three JSON messages
(field names are what Foxglove's plot panel addresses, e.g. ``/slave/prediction.rhat[0]``):

* ``/<role>/state``: robot joint angles q, velocities qd, actuator torque tau_cmd
  (7)/(8), external torque tau_ext (tau_op at the master, tau_env at the slave),
  tracking error e = q - q_d and the adapted parameters theta_hat (9);
* ``/<role>/generator``: q_d, qd_d, qdd_d and r = qd_d + Lambda q_d of (10)-(12);
* ``/<role>/prediction``: rhat (this side's prediction of the other side's r),
  replica (this side's copy of the other side's prediction of its own r), the
  measured delay n in ticks of the sample used, the delay n_replica the replica
  assumed, and the peer tick index sample_k of the sample (-1 before the first one).

Every message carries ``t`` (seconds on the run's clock) and ``k`` (the tick index).

The real-time programs add (not in lock-step runs):

* ``/<role>/rx`` (:data:`RX_SCHEMA`): every message that arrived (send and receive
  time, one-way delay, accepted or the reason it was rejected);
* ``/<role>/loop`` (:data:`LOOP_SCHEMA`): the loop lateness of every tick and whether
  it was a catch-up tick (``missed``); runs from before the per-role name have one
  ``/loop/timing`` topic per file (:data:`LEGACY_LOOP_TOPIC`);
* ``/<role>/status`` (:data:`STATUS_SCHEMA`): once a second in the files, at the live
  rate in the live view: measured delay, position sync error, lateness peak, whether
  the peer is lost, and the safety state when the program reports one.
"""

from __future__ import annotations

from typing import Any

from common.control.node import TickRecord

_VEC = {"type": "array", "items": {"type": ["number", "null"]}}
_TIME = {"t": {"type": "number", "description": "time [s]"},
         "k": {"type": "integer", "description": "tick index"}}


def _schema(title: str, props: dict[str, Any]) -> dict[str, Any]:
    props = {**_TIME, **props}
    return {"title": title, "type": "object", "properties": props,
            "required": sorted(props), "additionalProperties": True}


STATE_SCHEMA = _schema("teleop.RobotState", {
    "q": _VEC, "qd": _VEC, "tau_cmd": _VEC, "tau_ext": _VEC, "e": _VEC, "theta_hat": _VEC})
GENERATOR_SCHEMA = _schema("teleop.GeneratorState", {
    "q_d": _VEC, "qd_d": _VEC, "qdd_d": _VEC, "r": _VEC})
PREDICTION_SCHEMA = _schema("teleop.Prediction", {
    "rhat": _VEC, "replica": _VEC, "n": {"type": "integer"},
    "n_replica": {"type": "integer"}, "sample_k": {"type": "integer"}})

RX_SCHEMA: dict[str, Any] = {
    "title": "teleop.RxMessage", "type": "object",
    "properties": {
        "t": {"type": "number", "description": "receiver's time [s] when handled"},
        "seq": {"type": "integer", "description": "sender's seq (-1: undecodable)"},
        "k": {"type": "integer", "description": "sender's tick index (-1: undecodable)"},
        "t_send_ns": {"type": "integer"}, "t_recv_ns": {"type": "integer"},
        "delay_s": {"type": ["number", "null"], "description": "t_recv - t_send [s]"},
        "accepted": {"type": "boolean"},
        "reason": {"type": "string", "description": "ok, or why it was rejected"}},
    "required": ["t", "seq", "k", "t_send_ns", "t_recv_ns", "delay_s", "accepted", "reason"]}
LOOP_SCHEMA: dict[str, Any] = {
    "title": "teleop.LoopTiming", "type": "object",
    "properties": {"t": {"type": "number"}, "k": {"type": "integer"},
                   "lateness_us": {"type": "number",
                                   "description": "start of the tick after its deadline"},
                   "missed": {"type": "boolean", "description": "a catch-up tick"},
                   "send_us": {"type": "number",
                               "description": "the sample's time stamp (the start of the "
                               "tick) to its hand-off to the transport (encode and put)"}},
    "required": ["t", "k", "lateness_us", "missed"]}
TIMING_SCHEMA = LOOP_SCHEMA  # the name of earlier versions
STATUS_SCHEMA: dict[str, Any] = {
    "title": "teleop.Status", "type": "object",
    "properties": {
        "t": {"type": "number"}, "k": {"type": "integer"},
        "delay_ms": {"type": ["number", "null"],
                     "description": "one-way delay of the newest accepted message [ms]"},
        "sync_err": {"type": ["number", "null"],
                     "description": "|q_own(k_peer) - q_peer(k_peer)| of the newest message"},
        "late_max_us": {"type": "number", "description": "lateness peak since the last one"},
        "missed": {"type": "integer", "description": "catch-up ticks so far"},
        "peer_lost": {"type": "boolean"},
        "rx": {"type": "integer", "description": "messages accepted so far (files)"},
        "rejected": {"type": "integer", "description": "messages rejected so far (files)"},
        "safety": {"type": ["object", "null"],
                   "description": "the safety state, when the program reports one"}},
    "required": ["t", "k", "delay_ms", "sync_err", "late_max_us", "missed", "peer_lost"]}
#: The loop-timing topic of a file written before topics were per role.
LEGACY_LOOP_TOPIC = "/loop/timing"


def loop_topic(role: str) -> str:
    """The loop-timing topic of a role: ``/<role>/loop``."""
    return f"/{role}/loop"


def status_topic(role: str) -> str:
    """The status topic of a role: ``/<role>/status``."""
    return f"/{role}/status"


#: ``/<role>/limits`` of the real-time programs: a tick on which an actuator limit acted.
LIMITS_SCHEMA = {
    "title": "teleop.ActuatorLimit", "type": "object",
    "properties": {"t": {"type": "number"}, "k": {"type": "integer"},
                   "tau_cmd": _VEC, "tau_applied": _VEC,
                   "saturated_ticks": {"type": "integer"},
                   "speed_limited_ticks": {"type": "integer"}},
    "required": ["t", "k", "tau_cmd", "tau_applied", "saturated_ticks",
                 "speed_limited_ticks"]}
#: ``/<role>/safety``: every transition of the link watchdog (common.control.safety).
SAFETY_SCHEMA = {
    "title": "teleop.Safety", "type": "object",
    "properties": {"t": {"type": "number"}, "k": {"type": "integer"},
                   "mode": {"type": "string", "enum": ["normal", "safe", "resuming"]},
                   "reason": {"type": "string"},
                   "silence_ms": {"type": "number",
                                  "description": "time since the last fresh message"},
                   "q": _VEC},
    "required": ["t", "k", "mode", "reason", "silence_ms"]}
#: ``/<role>/playout``: the playout delay T_v whenever it is (re)decided, and at the end.
PLAYOUT_SCHEMA = {
    "title": "teleop.Playout", "type": "object",
    "properties": {"t": {"type": "number"}, "k": {"type": "integer"},
                   "mode": {"type": "string"}, "t_v_ms": {"type": "number"},
                   "switch_k": {"type": "integer"},
                   "late_for_playout": {"type": "integer"}},
    "required": ["t", "k", "mode", "t_v_ms", "late_for_playout"]}
#: ``/<role>/safeguards``: one message at the end of a run (counters of the safeguards).
SAFEGUARDS_SCHEMA = {
    "title": "teleop.Safeguards", "type": "object",
    "properties": {"t": {"type": "number"}, "guard_horizon_steps": {"type": ["integer", "null"]},
                   "guard_active_ticks": {"type": "integer"},
                   "safe_intervals": {"type": "integer"},
                   "playout_mode": {"type": "string"},
                   "late_for_playout": {"type": "integer"},
                   "delays_ticks": {"type": "array", "items": {"type": "integer"},
                                    "description": "lock-step: the channel's delay of every "
                                    "message into this side by send tick (-1 lost)"}},
    "required": ["t", "guard_active_ticks", "safe_intervals", "playout_mode",
                 "late_for_playout"]}

_NUMBERS = {"type": "array", "items": {"type": "number"}}
CLOCK_SCHEMA = {
    "title": "teleop.Clock", "type": "object",
    "description": "end of run, with emulated clocks or continuous synchronization "
                   "(common.control.clock_filter): this side's estimate of the peer's clock "
                   "and its measured delays against the truth",
    "properties": {"t": {"type": "number"}, "mode": {"type": "string"},
                   "sync": {"type": "boolean"}, "rx": {"type": "string"},
                   "clock": {"type": "object"}, "filter": {"type": "object"},
                   "steps_s": _NUMBERS, "held": {"type": "integer"},
                   "dropped_pre_step": {"type": "integer"},
                   "negative_delay": {"type": "integer"},
                   "untrusted_ticks": {"type": "integer"},
                   "err_t": {**_NUMBERS, "description": "true receive time (s) of each "
                             "measured message"},
                   "err_ns": {**_NUMBERS, "description": "its measured minus true one-way "
                              "delay (ns)"},
                   "tick0_true_ns": {"type": "integer", "description": "real time: the "
                                     "true time of the loop's tick 0 (ns)"},
                   "tick_period_true_ns": {"type": "integer", "description": "real time: "
                                           "the true length of its tick (ns; its clock's "
                                           "rate)"},
                   "rec_t": _NUMBERS, "offset_true_ns": _NUMBERS,
                   "offset_est_ns": _NUMBERS, "rate_est_ppm": _NUMBERS,
                   "rate_true_ppm": _NUMBERS, "trusted": _NUMBERS,
                   "ex_t": {**_NUMBERS, "description": "true time (s) of each sync exchange"},
                   "ex_rtt_ns": {**_NUMBERS, "description": "its round trip (ns)"},
                   "ex_err_ns": {**_NUMBERS, "description": "its offset minus the true one "
                                 "(ns; emulated clocks)"},
                   "ex_verdict": {**_NUMBERS, "description": "the filter's verdict (index "
                                  "into common.control.clock_filter.VERDICTS)"}},
    "required": ["t", "mode", "sync", "rx", "err_t", "err_ns"]}

#: the rare per-side topics, by name (``/<role>/<name>``)
EVENT_SCHEMAS = {"safety": SAFETY_SCHEMA, "playout": PLAYOUT_SCHEMA,
                 "safeguards": SAFEGUARDS_SCHEMA, "clock": CLOCK_SCHEMA}

_VEC_OR_NULL = {"type": ["array", "null"], "items": {"type": "number"}}
#: ``/operator/input``: every input a live operator's hand applied (common.world.live_operator)
OPERATOR_INPUT_SCHEMA = {
    "title": "teleop.OperatorInput", "type": "object",
    "properties": {"t": {"type": "number", "description": "the tick that applied it [s]"},
                   "t_in": {"type": "number", "description": "its arrival [s since t0]"},
                   "arrival_ns": {"type": "integer"}, "apply_ns": {"type": "integer"},
                   "latency_ms": {"type": "number",
                                  "description": "arrival to the tick that applied it"},
                   "target": _VEC_OR_NULL, "velocity": _VEC_OR_NULL,
                   "clutch": {"type": ["boolean", "null"]}, "source": {"type": "string"}},
    "required": ["t", "t_in", "arrival_ns", "apply_ns", "latency_ms", "source"]}
#: ``/operator/status``: once a second, the live operator's input counters
OPERATOR_STATUS_SCHEMA = {
    "title": "teleop.OperatorStatus", "type": "object",
    "properties": {"t": {"type": "number"}, "accepted": {"type": "integer"},
                   "superseded": {"type": "integer"}, "rejected_total": {"type": "integer"},
                   "rejected": {"type": "object", "additionalProperties": {"type": "integer"}},
                   "last_error": {"type": "string"}, "weight": {"type": "number"},
                   "clutch": {"type": "boolean"}},
    "required": ["t", "accepted", "rejected_total", "rejected"]}
#: the live operator's topics (absolute names, not under a role)
OPERATOR_SCHEMAS = {"/operator/input": OPERATOR_INPUT_SCHEMA,
                    "/operator/status": OPERATOR_STATUS_SCHEMA}

NODE_TOPICS = {
    "state": STATE_SCHEMA,
    "generator": GENERATOR_SCHEMA,
    "prediction": PREDICTION_SCHEMA,
}


class NodeLogger:
    """Writes a node's TickRecords to its MCAP log (three topics per tick)."""

    def __init__(self, log: Any, role: str) -> None:
        self.log = log
        self.ch = {name: log.channel(f"/{role}/{name}", schema["title"], schema)
                   for name, schema in NODE_TOPICS.items()}

    def write(self, rec: TickRecord, t: float, t_ns: int) -> None:
        k = rec.k
        log, ch = self.log, self.ch
        log.write(ch["state"], t_ns, {
            "t": t, "k": k, "q": rec.q, "qd": rec.qd, "tau_cmd": rec.tau_cmd,
            "tau_ext": rec.tau_ext, "e": rec.e, "theta_hat": rec.theta_hat})
        log.write(ch["generator"], t_ns, {
            "t": t, "k": k, "q_d": rec.q_d, "qd_d": rec.qd_d, "qdd_d": rec.qdd_d, "r": rec.r})
        log.write(ch["prediction"], t_ns, {
            "t": t, "k": k, "rhat": rec.rhat, "replica": rec.replica, "n": rec.n,
            "n_replica": rec.n_replica, "sample_k": rec.sample_k})


#: Topic of a scheme's per-tick diagnostics (``Scheme.diagnostics``: energies, port powers).
SCHEME_TOPIC = "/{role}/scheme"


class SchemeLogger:
    """Writes a scheme's per-tick diagnostics on ``/<role>/scheme`` (nothing if it has none).

    The message holds ``t``, ``k`` and one number per name of ``Scheme.diagnostics[role]``;
    the schema is built from those names, so Foxglove can plot each of them."""

    def __init__(self, log: Any, role: str, names: tuple[str, ...]) -> None:
        self.log = log
        self.names = names
        props = {name: {"type": ["number", "null"]} for name in names}
        schema = _schema("teleop.SchemeDiagnostics", props)
        self.ch = log.channel(SCHEME_TOPIC.format(role=role), schema["title"], schema)

    def write(self, k: int, t: float, t_ns: int, values: list[float]) -> None:
        msg: dict[str, Any] = {"t": t, "k": k}
        msg.update(zip(self.names, values, strict=True))
        self.log.write(self.ch, t_ns, msg)
