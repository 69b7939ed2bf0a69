"""Command-line options of the master and slave programs (``teleop master|slave``)."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.control.predictors import PREDICTORS
from common.errors import check_number
from common.net.peer_link import DEFAULT_CONNECT
from common.realtime import DEFAULT_SPIN_US
from common.scenario import add_scenario_arguments, add_scheme_argument, scheme_override

#: The run folder a program makes without ``--out`` (see :func:`default_out`).
RT_OUT_PATTERN = "logs/<YYYYmmdd-HHMMSS>-<scenario>-<predictor>-rt"
DEFAULT_SYNC_ENDPOINT = "tcp/127.0.0.1:7448"


def default_out(scenario: str, predictor: str) -> Path:
    """The run folder of :data:`RT_OUT_PATTERN` for now."""
    return Path("logs") / (time.strftime("%Y%m%d-%H%M%S")
                           + f"-{Path(scenario).stem}-{predictor}-rt")


@dataclass
class RtOptions:
    """Options of one real-time program (see :func:`add_arguments`)."""

    role: str
    scenario: str = "paper-sim"
    predictor: str = "proposed"
    overrides: list[str] = field(default_factory=list)
    out: str | None = None
    duration: float | None = None
    connect: str = DEFAULT_CONNECT
    listen: str | None = None
    config: str | None = None
    lowlatency: bool = False
    rt_priority: int = 0
    spin_us: float = DEFAULT_SPIN_US
    gui: bool = False
    t0_ns: int | None = None
    start_margin_s: float = 1.0
    wait_timeout_s: float = 120.0
    clock_sync: bool = False
    sync_endpoint: str = "tcp/127.0.0.1:7448"
    quiet: bool = False
    live: bool = False
    live_port: int = 8765
    live_host: str = "127.0.0.1"
    live_fd: int | None = None
    auth: str | None = None  # auth directory (common.net.auth); None: unauthenticated
    insecure: bool = False
    auth_key: str | None = None  # shared HMAC key file (common.net.msg_auth)
    # a person in the loop (master; common.realtime.operator_sources)
    operator_web: int | None = None  # the operator page's port
    operator_foxglove: int | None = None  # the Foxglove client-publish server's port
    operator_gamepad: bool = False
    operator_host: str = "127.0.0.1"

    @property
    def operator_sources(self) -> bool:
        """Whether a person drives the master (any operator input source asked for)."""
        return (self.operator_web is not None or self.operator_foxglove is not None
                or self.operator_gamepad)


def add_live_arguments(ap: argparse.ArgumentParser) -> None:
    """``--live``, ``--live-port``, ``--live-host`` (``teleop master|slave|up``)."""
    ap.add_argument("--live", action="store_true",
                    help="stream the arms, prediction, delay, sync error and loop lateness "
                         "to the Foxglove app at 30 Hz (Foxglove WebSocket; needs pip install "
                         "-e '.[live]')")
    ap.add_argument("--live-port", type=int, default=8765, metavar="PORT",
                    help="port of the live view's WebSocket server")
    ap.add_argument("--live-host", default="127.0.0.1", metavar="ADDR",
                    help="address the live view listens on (0.0.0.0: reachable from other "
                         "machines)")


#: Default ports of the operator's input sources.
OPERATOR_WEB_PORT = 8780
OPERATOR_FOXGLOVE_PORT = 8766


def add_operator_arguments(ap: argparse.ArgumentParser) -> None:
    """``--operator-web``, ``--operator-foxglove``, ``--operator-gamepad``, ``--operator-host``
    (``teleop master|up``): a person drives the master (``[operator] kind = "live"``)."""
    ap.add_argument("--operator-web", type=int, nargs="?", const=OPERATOR_WEB_PORT,
                    metavar="PORT", help="a person drives the master from a browser page "
                    f"served on PORT (default {OPERATOR_WEB_PORT}; 0: any free port)")
    ap.add_argument("--operator-foxglove", type=int, nargs="?", const=OPERATOR_FOXGLOVE_PORT,
                    metavar="PORT", help="... from the Foxglove app's Publish or Teleop panel "
                    f"(a Foxglove WebSocket server on PORT, default {OPERATOR_FOXGLOVE_PORT})")
    ap.add_argument("--operator-gamepad", action="store_true",
                    help="... from a gamepad (needs pip install -e '.[gamepad]')")
    ap.add_argument("--operator-host", default="127.0.0.1", metavar="ADDR",
                    help="address the operator's page and server listen on (0.0.0.0: "
                         "reachable from other machines, unauthenticated)")


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The command-line options shared by ``teleop master`` and ``teleop slave``."""
    add_scenario_arguments(ap, "(the same in all three programs)", "operator.t_end=3")
    ap.add_argument("--predictor", default="proposed", choices=sorted(PREDICTORS),
                    help="this side's state predictor")
    add_scheme_argument(ap)
    ap.add_argument("--out", help=f"run folder for <role>.mcap (default: {RT_OUT_PATTERN})")
    ap.add_argument("--duration", type=float, help="seconds to run (default: the scenario's)")
    ap.add_argument("--connect", default=DEFAULT_CONNECT,
                    help=f"the relay's endpoint (default {DEFAULT_CONNECT})")
    ap.add_argument("--listen", help="also listen on this endpoint (default: loopback, any "
                                     "port)")
    ap.add_argument("--config", help="Zenoh JSON5 config file as base (TLS, auth, ...; "
                                     "default: none)")
    ap.add_argument("--lowlatency", action="store_true",
                    help="Zenoh transport/unicast/lowlatency (the relay and the peer must "
                         "use it too; teleop up does)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="SCHED_FIFO priority N where permitted (0: off; teleop up uses 50)")
    ap.add_argument("--spin-us", type=float, default=DEFAULT_SPIN_US,
                    help="busy-wait this long [us] before each tick's deadline, after "
                         "sleeping")
    ap.add_argument("--gui", action="store_true", help="show the arm in a PyBullet window")
    ap.add_argument("--t0-ns", type=int, help="common start time, CLOCK_REALTIME ns "
                                              "(default: negotiated through the relay)")
    ap.add_argument("--start-margin", type=float, default=1.0,
                    help="master: seconds added to the m2s delay when it picks t0")
    ap.add_argument("--wait-timeout", type=float, default=120.0,
                    help="seconds to wait for the relay and the peer before giving up "
                         "(exit status 3, nothing left in the run folder)")
    ap.add_argument("--clock-sync", action="store_true",
                    help="synchronize the master's and slave's clocks continuously (offset "
                         "and rate) on a direct link; on by itself with a scenario [clock] "
                         "table")
    ap.add_argument("--sync-endpoint", default=DEFAULT_SYNC_ENDPOINT,
                    help="clock-sync link: the slave listens, the master connects")
    ap.add_argument("--quiet", action="store_true", help="no STATUS lines")
    add_live_arguments(ap)
    ap.add_argument("--live-fd", type=int, metavar="FD",
                    help="internal (teleop up --live): write live samples to this pipe")
    ap.add_argument("--auth", metavar="DIR",
                    help="authenticate with the per-run secret in DIR (made by `teleop auth "
                         "DIR`; `teleop up` makes one per run)")
    ap.add_argument("--insecure", action="store_true",
                    help="run without --auth without the warning")
    ap.add_argument("--auth-key", metavar="FILE",
                    help="sign every message with HMAC-SHA256 and check the peer's, with the "
                         "key in FILE (>= 16 bytes; master and slave use the same file)")
    add_operator_arguments(ap)


#: Longest run of the real-time programs (the scenario files' limit too).
MAX_DURATION_S = 3600.0


def check_options(o: RtOptions) -> RtOptions:
    """Every numeric option finite and in range (OptionError naming the option)."""
    check_number("--duration", o.duration, 0.0, MAX_DURATION_S, "s", lo_open=True)
    check_number("--spin-us", o.spin_us, 0.0, 1000.0, "us")
    check_number("--rt-priority", o.rt_priority, 0, 99, integer=True)
    check_number("--start-margin", o.start_margin_s, 0.0, 60.0, "s")
    check_number("--wait-timeout", o.wait_timeout_s, 0.0, 86400.0, "s", lo_open=True)
    check_number("--t0-ns", o.t0_ns, 1, 2**63 - 1, "ns (CLOCK_REALTIME)", integer=True)
    check_number("--live-port", o.live_port, 0, 65535, integer=True)
    check_number("--operator-web", o.operator_web, 0, 65535, integer=True)
    check_number("--operator-foxglove", o.operator_foxglove, 0, 65535, integer=True)
    if o.role != "master" and o.operator_sources:
        from common.errors import OptionError

        raise OptionError("--operator-web/--operator-foxglove/--operator-gamepad: only the "
                          "master has an operator")
    return o


def options_from_args(role: str, a: argparse.Namespace) -> RtOptions:
    """The checked options of one program (OptionError on a bad value)."""
    return check_options(RtOptions(role=role, scenario=a.scenario, predictor=a.predictor,
                     overrides=scheme_override(a.scheme) + list(a.set), out=a.out,
                     duration=a.duration, connect=a.connect,
                     listen=a.listen, config=a.config, lowlatency=a.lowlatency,
                     rt_priority=a.rt_priority, spin_us=a.spin_us, gui=a.gui, t0_ns=a.t0_ns,
                     start_margin_s=a.start_margin, wait_timeout_s=a.wait_timeout,
                     clock_sync=a.clock_sync, sync_endpoint=a.sync_endpoint, quiet=a.quiet,
                     live=a.live, live_port=a.live_port, live_host=a.live_host,
                     live_fd=a.live_fd, auth=a.auth, insecure=a.insecure,
                     auth_key=a.auth_key, operator_web=a.operator_web,
                     operator_foxglove=a.operator_foxglove,
                     operator_gamepad=a.operator_gamepad, operator_host=a.operator_host))


def parse_options(role: str, argv: list[str] | None = None) -> RtOptions:
    """The options of ``python -m master_app`` / ``python -m slave_app`` from ``argv``."""
    from common.errors import HelpFormatter

    ap = argparse.ArgumentParser(prog=f"teleop {role}", formatter_class=HelpFormatter,
                                 description=f"the {role} program (real time over Zenoh)")
    add_arguments(ap)
    return options_from_args(role, ap.parse_args(argv))

