"""Where a person's input comes from: the browser page, the Foxglove app, a gamepad.

The page's server and the Foxglove client-publish server run in a child process of the
master (:mod:`~.server_process`: a client flooding them costs the loop nothing) and hand
the newest checked input to the live operator's
:class:`~common.world.live_operator.InputMailbox` through shared memory; the gamepad
runs in a thread of the master and submits to it directly. The 1 kHz loop takes the
newest at each tick and never waits. :func:`start_sources` starts the ones the master program's
options ask for (``--operator-web``, ``--operator-foxglove``, ``--operator-gamepad``),
on loopback unless ``--operator-host`` says otherwise.
"""

from __future__ import annotations

from typing import Any

from common.realtime import say
from common.realtime.operator_sources.feedback import OperatorFeedback

__all__ = ["OperatorFeedback", "live_scenario", "start_sources"]

LOOPBACK = ("127.0.0.1", "::1", "localhost")


def start_sources(opts: Any, operator: Any, feedback: OperatorFeedback) -> list[Any]:
    """The sources ``opts`` asks for, started (each has ``close()``); one line on stderr
    per source, saying where it listens (and warning when that is not loopback)."""
    sources: list[Any] = []
    host = opts.operator_host
    where = "" if host in LOOPBACK else (f" (listening on {host}: reachable from other "
                                         "machines, unauthenticated)")
    try:
        web = None if opts.operator_web is None else (host, opts.operator_web)
        fox = None if opts.operator_foxglove is None else (host, opts.operator_foxglove)
        if web is not None or fox is not None:  # in a child process: floods cost the loop
            from common.realtime.operator_sources.server_process import OperatorServer

            server = OperatorServer(operator, feedback, web=web, foxglove=fox,
                                    rt_priority=opts.rt_priority)
            sources.append(server)
            if server.web_port is not None:
                say("master", f"operator page: open http://{host}:{server.web_port}/{where}")
            if server.foxglove_port is not None:
                say("master", f"operator input from the Foxglove app: ws://{host}:"
                      f"{server.foxglove_port} (publish on /operator/setpoint or a Twist on "
                      f"/cmd_vel){where}")
        if opts.operator_gamepad:
            from common.realtime.operator_sources.gamepad import GamepadSource

            pad = GamepadSource(operator)
            sources.append(pad)
            say("master", f"operator gamepad: {pad.name}")
    except BaseException:
        for s in sources:
            s.close()
        raise
    return sources


def live_scenario(opts: Any, scenario: Any) -> Any:
    """The scenario the master runs: ``scenario`` itself, or, with an input source asked
    for and an ``[operator]`` that is not ``live``, the same with ``[operator] kind =
    "live"`` (the default hand, :class:`common.world.live_operator.LiveConfig`), said on
    stderr. The run's metadata then records the operator that ran, so that its log can be
    replayed (``kind = "recorded"``)."""
    import dataclasses

    kind = scenario.operator.get("kind", "sinusoid_window")
    if not opts.operator_sources:
        if kind == "live":
            say("master", "warning: [operator] kind = \"live\" without an input source "
                  "(--operator-web, --operator-foxglove, --operator-gamepad): the hand stays "
                  "released")
        return scenario
    if kind == "live":
        return scenario
    say("master", f"a person drives the master: the scenario's [operator] kind = {kind!r} "
          "is replaced by a live operator with the default hand (set [operator] kind = "
          "\"live\" to tune it)")
    table = {"kind": "live"}
    return dataclasses.replace(scenario, operator=table,
                               raw={**scenario.raw, "operator": table})
