"""What every real-time side program does around its loop: set-up, start-up and shutdown.

A side program (``master_app.program``, ``slave_app.program``) reads::

    with SideProgram("master", opts) as program:       # signals, scenario, run folder
        side = MasterSide.from_scenario(program.scenario, gui=opts.gui)
        node = program.scenario.make_scheme("master", opts.predictor)  # [scheme]
        program.connect()                               # Zenoh link, clock sync, MCAP log
        t0 = program.wait_for_peer(side)                # hellos through the relay, then t0
        summary = RealtimeRunner(program, side, node).run(t0)
    return program.exit_status

:class:`SideProgram` owns everything that must be closed: on leaving the ``with`` block,
normally, on an error or after SIGINT/SIGTERM, it undeclares and closes the Zenoh
sessions, restores the interpreter's switch interval and closes the MCAP log (a
complete, indexed file).

Start-up (:meth:`SideProgram.wait_for_peer`): each side sends *hello* messages
(:mod:`common.net.hello`) through the relay until just before t0 (``SETUP_LEAD_NS``: the
loop's own set-up follows, and its first tick is due at t0). Either t0 (CLOCK_REALTIME ns) is
given with ``--t0-ns`` (``teleop up`` does that), or the master picks
``t0 = now + margin`` when it first hears the slave and announces it in its hellos
(margin = ``--start-margin`` plus the scenario's m2s delay), and the slave adopts it.
Nothing moves before t0. With ``--clock-sync`` the master first estimates the slave's
clock offset on a direct session (:mod:`common.net.clock_sync`) and tells it in its hellos.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import sys
import time
from pathlib import Path
from typing import Any

from common.compiled import build_info
from common.logs.mcap_log import McapLog
from common.net.hello import encode_hello, hello_joint_count, is_hello, parse_hello
from common.net.peer_link import KIND, PEER, PeerLink
from common.net.wire import StateMsg
from common.realtime import say
from common.realtime.options import RtOptions, default_out
from common.review.run_scenario import SCENARIO_TOML_KEY, scenario_toml, scheme_metadata
from common.scenario import Scenario, load_scenario, safeguard_warnings
from common.world.side import Side

#: the start-up hellos end this long before t0, so that the loop's set-up (priorities, a
#: full garbage collection before freezing the heap: ~13 ms in all on the 2-vCPU machine)
#: is done by t0; when it ran after t0, every run began with ~12 catch-up ticks
SETUP_LEAD_NS = 100_000_000
#: The true time (ns) emulated clocks count their drift and step from; ``teleop up`` sets
#: it for both programs, so that either can reconstruct the other's clock (otherwise
#: each program's start)
CLOCK_ORIGIN_ENV = "TELEOP_CLOCK_ORIGIN_NS"


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class StopRequest:
    """SIGINT/SIGTERM set a flag; the loop ends at the next tick."""

    def __init__(self) -> None:
        self.requested = False
        self.signal = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: Any) -> None:
        self.requested = True
        self.signal = signal.Signals(signum).name


class SideProgram:
    """Set-up, start-up and shutdown of one side's real-time program (see module doc)."""

    def __init__(self, role: str, opts: RtOptions) -> None:
        if role not in KIND:
            raise ValueError(f"role must be master or slave, got {role!r}")
        self.role = role
        self.opts = opts
        self.scenario: Scenario = load_scenario(opts.scenario, opts.overrides)
        for line in safeguard_warnings(self.scenario):
            say(role, line)
        self.dt = self.scenario.control.dt
        self.duration = opts.duration if opts.duration else self.scenario.duration_s
        self.n_ticks = int(round(self.duration / self.dt))
        direction_rx = "s2m" if role == "master" else "m2s"
        self.nominal_rx_delay_s = self.scenario.nominal_delay_steps(direction_rx) * self.dt
        self.nominal_m2s_s = self.scenario.nominal_delay_steps("m2s") * self.dt
        self.out = Path(opts.out) if opts.out else default_out(opts.scenario, opts.predictor)
        if opts.live and opts.live_fd is None:
            from common.logs.live import LiveUnavailable, foxglove_available

            if not foxglove_available():  # before anything is opened or written
                raise LiveUnavailable("--live needs the optional foxglove-sdk package: "
                                      "pip install -e '.[live]'")
        self.stop = StopRequest()
        self.offset_ns = 0  # sender clock minus our clock, for received messages
        self.clock: dict[str, Any] = {"mode": "shared system clock"}
        self.counters: dict[str, int] = {"hello_sent": 0, "hello_received": 0,
                                         "catchup_ticks": 0,
                                         "peer_lost_events": 0, "sent": 0}
        self.link: PeerLink | None = None
        self.log: McapLog | None = None
        self.live: Any = None  # a common.logs.live.LiveView with --live
        #: the page's view of the master (common.realtime.operator_sources), or None
        self.operator_feedback: Any = None
        self.exit_status = 1
        self.old_switch_interval: float | None = None
        self._sync_session: Any = None
        self._sync_server: Any = None
        #: the clock and its synchronization (None: the host's shared clock, no sync)
        self.clocks: Any = None
        #: this side's wall clock (the emulated one with a [clock] table)
        self.now_ns = time.time_ns
        self._sides: list[Side] = []
        self._made_dirs: list[Path] = []
        self._started: bool | None = None  # False: waited for the peer and never ran

    # -- lifecycle -----------------------------------------------------------------------

    def __enter__(self) -> SideProgram:
        self.stop.install()
        # the folders this program creates (deepest first), removed again if it never runs
        self._made_dirs = [d for d in (self.out, *self.out.parents) if not d.exists()]
        self.out.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def own(self, side: Side) -> Side:
        """Close ``side`` (its physics client) with the program."""
        self._sides.append(side)
        return side

    def close(self) -> None:
        """Close everything opened, in reverse order; safe to call twice."""
        from common.net.zenoh_io import close_session

        if self.clocks is not None:
            self.clocks.close()
        if self._sync_server is not None:
            with contextlib.suppress(Exception):
                self._sync_server.close()
            self._sync_server = None
        if self._sync_session is not None:
            close_session(self._sync_session)
            self._sync_session = None
        if self.old_switch_interval is not None:
            sys.setswitchinterval(self.old_switch_interval)
            self.old_switch_interval = None
        if self.link is not None:
            self.link.close()
            self.link = None
        if self.live is not None:
            self.live.close()
            self.live = None
        if self.log is not None:
            self.log.close()
            if self._started is False:
                self._remove_unstarted_log()
            self.log = None
        for side in self._sides:
            side.close()
        self._sides.clear()

    # -- set-up --------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the link to the relay, estimate the clock offset if asked, open the log."""
        o = self.opts
        if o.auth is None and not o.insecure:
            say(self.role, "warning: unauthenticated link (no --auth DIR): any process that "
                           "reaches the relay can publish to this side")
        signer = None
        if o.auth_key is not None:
            from common.net.msg_auth import MessageSigner, load_key

            signer = MessageSigner(load_key(o.auth_key))
        self.link = PeerLink(self.role, connect=o.connect, listen=o.listen,
                             config_file=o.config, lowlatency=o.lowlatency, auth_dir=o.auth,
                             signer=signer)
        self._clock_sync(signer)
        # the log's writer process starts now, not at t0
        self.log = McapLog(self.out / f"{self.role}.mcap", metadata={
            "program": self.role, "mode": "realtime", "scenario": self.scenario.name,
            "predictor": o.predictor, "dt": repr(self.dt), "seed": str(self.scenario.seed),
            "duration_s": repr(self.duration),
            "nominal_rx_delay_s": repr(self.nominal_rx_delay_s),
            SCENARIO_TOML_KEY: scenario_toml(self.scenario.raw),
            **scheme_metadata(self.scenario), **build_info()})
        self._open_live_view()

    def _open_live_view(self) -> None:
        """``--live``: this side's newest values to the Foxglove app (its own server on
        ``--live-port``, or through ``--live-fd`` to the one ``teleop up`` runs)."""
        from common.logs.live import FoxgloveSink, LiveView, PipeSink

        o = self.opts
        if o.live_fd is not None:
            self.live = LiveView(self.role, PipeSink(o.live_fd))
        elif o.live:
            sink = FoxgloveSink(port=o.live_port, host=o.live_host,
                                name=f"teleop {self.role}", arm=self.scenario.raw.get("arm"))
            say(self.role, f"live view: open ws://{o.live_host}:{sink.port} in the Foxglove "
                           "app (Open connection -> Foxglove WebSocket)")
            self.live = LiveView(self.role, sink)

    def _clock_sync(self, signer: Any = None) -> None:
        """Continuous synchronization on a direct session (not through the relay), with
        ``--clock-sync`` or a scenario ``[clock]`` table (:mod:`common.realtime.clock_service`):
        the slave listens on ``--sync-endpoint``, the master connects; each serves its
        clock and queries the other's. Waits for the start-up exchanges."""
        from common.net.zenoh_io import make_config, open_session
        from common.realtime.clock_service import ClockService

        o, role = self.opts, self.role
        if not (o.clock_sync or self.scenario.clock.active):
            return
        cfg = make_config(listen=[o.sync_endpoint]) if role == "slave" else \
            make_config(listen=[], connect=[o.sync_endpoint])
        if o.auth is not None:  # the slave's server admits the master alone
            from common.net.auth import apply_sync_auth

            apply_sync_auth(cfg, o.auth, role)
        self._sync_session = open_session(cfg)
        origin = os.environ.get(CLOCK_ORIGIN_ENV)
        clocks = self.clocks = ClockService(role, self.scenario, signer,
                                            int(origin) if origin else None,
                                            rt_priority=o.rt_priority)
        clocks.start(self._sync_session)
        self.now_ns = clocks.now
        say(role, f"clock sync on {o.sync_endpoint} (every {clocks.interval_s * 1e3:g} ms"
                  f"{', emulated clock' if clocks.emulated else ''}) ...")
        if not clocks.wait_ready(o.wait_timeout_s, self.stop):
            raise RuntimeError(f"no clock-sync reply from the {PEER[role]} on "
                               f"{o.sync_endpoint}")
        f = clocks.filter
        self.offset_ns = int(round(f.offset_at(clocks.now())))  # peer minus us
        self.clock = {"mode": "continuous clock sync", "origin_ns": clocks.origin_ns,
                      "offset_ns": self.offset_ns, **f.summary()}
        say(role, f"clock offset {PEER[role]}-{role} {self.offset_ns / 1e3:.1f} us "
                  f"+- {f.uncertainty_ns / 1e3:.1f} us ({f.n} exchanges)")

    # -- start-up ------------------------------------------------------------------------

    def initial_message(self, side: Side) -> StateMsg:
        """This side's initial state as a v1 message (the body of its hellos)."""
        p = self.scenario.control
        q, qd = side.sense()
        r = [p.lam[j] * q[j] for j in range(p.n_joints)]
        return StateMsg(kind=KIND[self.role], seq=0, k=0, t_ns=time.time_ns(), r=r,
                        q_d=list(q), qd_d=[0.0] * p.n_joints, tau=[0.0] * p.n_joints,
                        q=list(q), qd=list(qd))

    def wait_for_peer(self, side: Side) -> int | None:
        """Exchange hellos through the relay until ``SETUP_LEAD_NS`` before t0; return t0
        (our clock) or None (stopped, or gave up: :attr:`exit_status` says which)."""
        t0 = self._handshake(self.initial_message(side))
        if t0 is None:
            if self.exit_status != 2:  # 2: refused (another arm at the other end)
                self.exit_status = 130 if self.stop.requested else 3
            self._started = False
            return None
        self._started = True
        assert self.log is not None
        self.log.add_metadata("start", {"t0_ns": str(t0), "clock": json.dumps(self.clock),
                                        "offset_ns": str(self.offset_ns)})
        return t0

    def _waiting_for(self, link: PeerLink) -> str:
        """What the start-up is waiting for: a relay at all, or the peer behind it."""
        if not link.relay_reachable():
            return (f"no relay reachable at {self.opts.connect} (start it with teleop relay, "
                    "or point --connect at it)")
        return f"the relay at {self.opts.connect} is up; waiting for the {PEER[self.role]}"

    def _refuse_other_arm(self, data: bytes, n_joints: int) -> None:
        """Raise :class:`~common.errors.TeleopError` if ``data`` is the peer's hello from
        an arm with another joint count than this side's ``n_joints``: both sides must
        run the same arm (nothing has started yet)."""
        other = hello_joint_count(data) if is_hello(data) else None
        if other is not None and other != n_joints:
            from common.errors import TeleopError

            raise TeleopError(f"the {PEER[self.role]}'s arm has {other} joints, this "
                              f"{self.role}'s {n_joints}: run the same scenario ([arm]) "
                              "on both sides")

    def _handshake(self, hello_msg: StateMsg) -> int | None:
        o, role, link = self.opts, self.role, self.link
        assert link is not None
        t0 = o.t0_ns  # --t0-ns is the host's CLOCK_REALTIME: on our clock, if emulated
        if t0 is not None and self.clocks is not None:
            t0 = self.clocks.local(t0)
        announced = 0 if t0 is None else t0
        heard = False
        start = time.monotonic()
        next_report = start
        next_hello = 0.0
        while not self.stop.requested:
            now_m = time.monotonic()
            now_ns = self.now_ns()
            if t0 is not None and now_ns >= t0 - SETUP_LEAD_NS:
                break
            if now_m >= next_hello:
                hello_msg.t_ns = now_ns
                off = self.offset_ns if role == "master" else 0
                link.put(encode_hello(hello_msg, announced, off))
                self.counters["hello_sent"] += 1
                next_hello = now_m + 0.02
            n_joints = len(hello_msg.q)
            for data, t_recv in link.drain():
                if self.clocks is not None:
                    t_recv = self.clocks.local(t_recv)
                m = parse_hello(data, n_joints) if is_hello(data) else None
                if m is None:
                    self._refuse_other_arm(data, n_joints)
                    continue
                self.counters["hello_received"] += 1
                if role == "slave" and m["h"] and self.clocks is None:
                    self.offset_ns = -m["h"]  # master minus slave clock (--clock-sync)
                if not heard:
                    heard = True
                    d = (t_recv - m["t"] + self.offset_ns) / 1e9
                    say(role, f"heard the {PEER[role]} (hello delay {d * 1e3:.1f} ms)")
                if role == "master" and t0 is None:
                    margin = o.start_margin_s + self.nominal_m2s_s
                    t0 = announced = self.now_ns() + int(margin * 1e9)
                    say(role, f"starting together in {margin:.2f} s")
                elif role == "slave" and t0 is None and m["t0"] > 0:
                    t0 = m["t0"] - self.offset_ns  # the master's t0 on our clock
                    if t0 <= self.now_ns():
                        say(role, "the announced t0 has already passed; starting late")
                    else:
                        say(role, f"start announced in {(t0 - self.now_ns()) / 1e9:.2f} s")
            if not heard and now_m >= next_report:
                say(role, f"{self._waiting_for(link)} ...")
                next_report = now_m + 2.0
            if not heard and t0 is None and now_m - start > o.wait_timeout_s:
                say(role, f"gave up after {o.wait_timeout_s:g} s: {self._waiting_for(link)}")
                return None
            time.sleep(0.002)
        if self.stop.requested:
            return None
        if not heard:
            say(role, f"starting at t0 without having heard the {PEER[role]}")
        return t0

    def _remove_unstarted_log(self) -> None:
        """A program that never started its loop leaves no log and no empty run folder."""
        assert self.log is not None
        with contextlib.suppress(OSError):
            self.log.path.unlink()
        removed = f"removed {self.log.path} (no data)"
        for d in self._made_dirs:
            try:
                d.rmdir()  # only if empty
            except OSError:
                break
            removed = f"removed {self.log.path} and the empty folder {d}"
        say(self.role, removed)

    # -- the end -------------------------------------------------------------------------

    def finish(self, summary: dict[str, Any]) -> None:
        """Log and print the run's summary and set the exit status (130 if stopped early)."""
        assert self.log is not None
        summary = {**summary, "rss_mb": peak_rss_mb(), "pid": os.getpid()}
        self.log.add_metadata("rt_summary", {k: json.dumps(v) for k, v in summary.items()})
        print("SUMMARY " + json.dumps({"role": self.role, **summary}), flush=True)
        early = self.stop.requested and summary["ticks"] < self.n_ticks
        self.exit_status = 130 if early else 0


def run_program(role: str, body: Any, argv: list[str] | None = None) -> int:
    """Parse a side program's options and run ``body(opts)``, turning user errors into one
    line on stderr and exit status 2 (Zenoh's refusals included)."""
    from common.errors import TeleopError
    from common.realtime.options import parse_options
    from common.realtime.rate_loop import dump_stacks_on_request

    dump_stacks_on_request()
    try:
        opts = parse_options(role, argv)
    except TeleopError as exc:
        print(f"teleop {role}: error: {exc}", file=sys.stderr)
        return 2
    return guarded(role, body, opts)


def guarded(role: str, body: Any, opts: RtOptions) -> int:
    """``body(opts)`` with the programs' error handling (see :func:`run_program`)."""
    from common.errors import TeleopError

    try:
        return int(body(opts))
    except (TeleopError, RuntimeError) as exc:
        print(f"teleop {role}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # Zenoh's ZError: a bad endpoint or config file
        if type(exc).__name__ != "ZError":
            raise
        print(f"teleop {role}: error: Zenoh refused the session: {exc}; check --connect, "
              "--listen (e.g. tcp/127.0.0.1:7447) and --config", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
