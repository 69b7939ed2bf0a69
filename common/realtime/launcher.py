"""``teleop up``: relay, slave and master as three processes, one command.

::

    teleop up --scenario paper-sim --predictor proposed --duration 15 --out logs/run1

starts the delay relay (``python -m netem``), the slave and the master (``python -m
slave_app`` / ``python -m master_app``) on free loopback ports, gives master and slave a
common start time t0 (``--t0-ns``, CLOCK_REALTIME), shows a live status line (time,
measured delay each way, position sync error, loop lateness), stops everything at the
end or on Ctrl-C, then prints the same summary as ``teleop sim`` (computed from
the MCAP logs by :mod:`common.review.report`) and writes ``DIR/metrics.json``.

The same run by hand, in three terminals, with the configuration ``teleop up`` gives
the programs (the master picks t0 once it hears the slave through the relay, and
announces it)::

    teleop relay --scenario paper-sim --out logs/run1 --lowlatency --rt-priority 50   # 1
    teleop slave --scenario paper-sim --out logs/run1 --lowlatency --rt-priority 50   # 2
    teleop master --scenario paper-sim --out logs/run1 --lowlatency --rt-priority 50  # 3
    teleop review logs/run1     # once master and slave ended and the relay got Ctrl-C

(``--connect tcp/HOST:7447`` points master and slave at a relay elsewhere; the
scenario and ``--set`` overrides must be the same in all three.) With ``--live`` the
launcher also runs one Foxglove WebSocket server for both arms
(:mod:`common.logs.live`), fed by master and slave through pipes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.compiled import tree_env
from common.errors import TeleopError
from common.net.zenoh_io import free_port
from common.realtime import DEFAULT_SPIN_US, write_line
from common.realtime.proc_cpu import CpuMeter

ROLES = ("relay", "slave", "master")
#: With clock sync the common start is this much later than ``--start-delay``: the
#: programs' start-up exchanges (and, on a busy machine, their wait for the peer's
#: server) come before their handshake; without it a loaded machine started the loops up
#: to 1.5 s after t0, catching up every tick of it (docs/clocks.md)
SYNC_STARTUP_S = 1.0


#: Command-line words that mark a process as one of this testbed's real-time programs.
PROGRAM_MARKERS = ("master_app", "slave_app", "netem")


def other_runs() -> list[int]:
    """Pids of this testbed's real-time programs (relay, master, slave, ``teleop up``) that
    are neither this process nor its descendants: another run on the machine."""
    me = os.getpid()
    parent: dict[int, int] = {}
    programs = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        pid = int(d.name)
        try:
            words = [a.decode(errors="replace")
                     for a in (d / "cmdline").read_bytes().split(b"\0")]
            parent[pid] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        module = any(w == "-m" and i + 1 < len(words) and words[i + 1] in PROGRAM_MARKERS
                     for i, w in enumerate(words))
        command = len(words) > 2 and Path(words[1]).name == "teleop" and words[2] in (
            "relay", "master", "slave", "up")
        if module or command:
            programs.append(pid)

    def mine(pid: int) -> bool:
        seen = set()
        while pid > 1 and pid not in seen:
            if pid == me:
                return True
            seen.add(pid)
            pid = parent.get(pid, 0)
        return False

    return sorted(p for p in programs if not mine(p))


def vm_hwm_mb(pid: int) -> float | None:
    """Peak resident set size (VmHWM) of a live process in MiB, or None."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class Child:
    """One started program, its stdout reader and what it reported."""

    name: str
    proc: subprocess.Popen[str]
    status: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    lines: list[str] = field(default_factory=list)
    rss_mb: float | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    stop_s: float | None = None  # from the first stop signal to its exit (None: ended alone)

    def start_reader(self, echo: bool) -> None:
        threading.Thread(target=self._read, args=(echo,), daemon=True,
                         name=f"read-{self.name}").start()

    def _read(self, echo: bool) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if line.startswith("STATUS "):
                with contextlib.suppress(ValueError):
                    self.status = json.loads(line[7:])
                continue
            if line.startswith("SUMMARY "):
                with contextlib.suppress(ValueError):
                    self.summary = json.loads(line[8:])
                continue
            self.lines.append(line)
            if line.startswith("relay: listening"):
                self.ready.set()
            if echo and line.strip() and not line.startswith("pybullet build time"):
                write_line(f"[{self.name}] {line}" if not line.startswith("relay") else line)
        self.ready.set()

    def sample_rss(self) -> None:
        if self.proc.poll() is None:
            v = vm_hwm_mb(self.proc.pid)
            if v is not None:
                self.rss_mb = v


@dataclass
class UpOptions:
    """Options of :func:`run_up` (``teleop up``)."""

    scenario: str = "paper-sim"
    predictor: str = "proposed"
    overrides: list[str] = field(default_factory=list)
    duration: float | None = None
    out: Path = Path("logs/up")
    start_delay_s: float = 4.0
    lowlatency: bool = True
    rt_priority: int = 0
    spin_us: float = DEFAULT_SPIN_US
    gui: bool = False
    clock_sync: bool = False
    slave_listen: str | None = None
    quiet: bool = False
    review: bool = True
    live: bool = False
    live_port: int = 8765
    live_host: str = "127.0.0.1"
    insecure: bool = False  # no per-run secret, no access control (warned about)
    config: str | None = None  # a Zenoh JSON5 config for all three programs
    auth_key: str | None = None  # HMAC key file for master and slave (common.net.msg_auth)
    #: the master's operator-input options (``--operator-web 8780`` ...), passed through
    operator_args: list[str] = field(default_factory=list)


def _fmt_status(children: dict[str, Child]) -> str:
    m, s = children["master"].status, children["slave"].status
    t = max(m.get("t", 0.0), s.get("t", 0.0))

    def num(d: dict[str, Any], key: str, fmt: str) -> str:
        v = d.get(key)
        return format(v, fmt) if isinstance(v, int | float) and v == v else "-"

    return (f"t {t:6.1f} s | delay m2s {num(s, 'delay_ms', '.1f')} ms, s2m "
            f"{num(m, 'delay_ms', '.1f')} ms | sync err {num(m, 'sync_err', '.4f')} | late max "
            f"m {num(m, 'late_max_us', '.0f')} us, s {num(s, 'late_max_us', '.0f')} us | "
            f"missed m {m.get('missed', '-')} s {s.get('missed', '-')}"
            + (" | PEER LOST" if m.get("peer_lost") or s.get("peer_lost") else ""))


def _stop(child: Child, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    """Signal a child, wait, then SIGTERM and SIGKILL if it is stuck; its exit status."""
    p = child.proc
    t_signal = None
    for s, wait in ((sig, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if p.poll() is not None:
            break
        if t_signal is None:
            t_signal = time.monotonic()
        try:
            if s == signal.SIGKILL and hasattr(signal, "SIGUSR1"):
                p.send_signal(signal.SIGUSR1)  # its threads' stacks to its stderr first:
                time.sleep(0.5)  # where a program that outlived its stop was waiting
            p.send_signal(s)
        except ProcessLookupError:
            break
        try:
            p.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    code = p.wait()
    if t_signal is not None:
        child.stop_s = time.monotonic() - t_signal
    return code


def check_up_options(o: UpOptions) -> None:
    """Every numeric option finite and in range (OptionError naming it), before anything
    starts."""
    from common.errors import check_number
    from common.realtime.options import MAX_DURATION_S

    check_number("--duration", o.duration, 0.0, MAX_DURATION_S, "s", lo_open=True)
    check_number("--start-delay", o.start_delay_s, 1.0, 120.0, "s")
    check_number("--rt-priority", o.rt_priority, 0, 99, integer=True)
    check_number("--spin-us", o.spin_us, 0.0, 1000.0, "us")


def run_up(o: UpOptions) -> dict[str, Any]:
    """Run relay + slave + master; return ``{"out", "exit_codes", "summaries", "rss_mb",
    "metrics", "interrupted"}`` (``metrics`` is the review of the run folder)."""
    from common.scenario import load_scenario

    check_up_options(o)
    sc = load_scenario(o.scenario, o.overrides)  # fail early on a bad scenario
    live_sink = None
    if o.live:  # one Foxglove server for both arms; master and slave feed it by pipe
        from common.logs.live import FoxgloveSink

        live_sink = FoxgloveSink(port=o.live_port, host=o.live_host, name="teleop up",
                                 arm=sc.raw.get("arm"))
        print(f"teleop up: live view: open ws://{o.live_host}:{live_sink.port} in the "
              "Foxglove app (Open connection -> Foxglove WebSocket) with "
              "common/foxglove/teleop_layout.json", file=sys.stderr, flush=True)
    duration = o.duration if o.duration else sc.duration_s
    if o.config is not None and not Path(o.config).is_file():
        from common.errors import OptionError

        raise OptionError(f"--config {o.config}: no such file (a Zenoh JSON5 config, e.g. "
                          "one of common/net/zenoh_configs/)")
    others = other_runs()
    if others:
        print(f"teleop up: warning: another run is going on on this machine (pids "
              f"{', '.join(str(p) for p in others)}): both runs' timing suffers, and this "
              "one is marked invalid", file=sys.stderr)
    out = Path(o.out)
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sets = [x for kv in o.overrides for x in ("--set", kv)]
    common = ["--scenario", o.scenario, *sets]
    if o.config is not None:
        common += ["--config", o.config]
    if o.insecure:
        print("teleop up: warning: --insecure: no authentication and no access control; any "
              "local process can publish to the relay, the master and the slave",
              file=sys.stderr)
        common.append("--insecure")
    else:
        from common.net.auth import AUTH_DIR_NAME, create_run_auth

        common += ["--auth", str(create_run_auth(out / AUTH_DIR_NAME))]
    relay_cmd = [sys.executable, "-m", "netem", *common, "--listen", endpoint, "--out",
                 str(out), "--duration", f"{o.start_delay_s + SYNC_STARTUP_S + duration + 30:g}"]
    node_common = [*common, "--predictor", o.predictor, "--connect", endpoint, "--out",
                   str(out), "--duration", f"{duration:g}"]
    if o.auth_key is not None:
        from common.net.msg_auth import load_key

        load_key(o.auth_key)  # a bad key file fails here, before anything starts
        node_common += ["--auth-key", o.auth_key]
    if o.lowlatency:
        relay_cmd.append("--lowlatency")
        node_common.append("--lowlatency")
    if o.rt_priority:
        relay_cmd += ["--rt-priority", str(o.rt_priority)]
        node_common += ["--rt-priority", str(o.rt_priority)]
    relay_cmd += ["--spin-us", str(o.spin_us)]
    node_common += ["--spin-us", str(o.spin_us)]
    if o.gui:
        node_common.append("--gui")
    lead_s = o.start_delay_s
    if o.clock_sync or sc.clock.active:  # emulated clocks are synchronized on a direct link
        node_common += ["--clock-sync", "--sync-endpoint", f"tcp/127.0.0.1:{free_port()}"]
        lead_s += SYNC_STARTUP_S  # the start-up exchanges come before the handshake
    env = tree_env()
    env.setdefault("PYTHONUNBUFFERED", "1")
    # both programs' emulated clocks count from the same true time (the review's truth)
    env.setdefault("TELEOP_CLOCK_ORIGIN_NS", str(time.time_ns()))

    children: dict[str, Child] = {}
    interrupted = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        interrupted["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def spawn(name: str, cmd: list[str]) -> Child:
        fds: tuple[int, ...] = ()
        if live_sink is not None and name != "relay":
            from common.logs.live import read_pipe

            r, w = os.pipe()
            read_pipe(r, live_sink)
            cmd, fds = [*cmd, "--live-fd", str(w)], (w,)
        try:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env,
                                    start_new_session=True, pass_fds=fds)
        finally:
            for fd in fds:
                os.close(fd)  # the child holds the writing end now
        c = Child(name, proc)
        c.start_reader(echo=not o.quiet)
        children[name] = c
        return c

    codes: dict[str, int | None] = {}
    cpu_meter = CpuMeter({}, 0)
    t_start = time.monotonic()
    try:
        # the common start; the relay runs its delay profiles on the same clock
        t0_ns = time.time_ns() + int(lead_s * 1e9)
        relay = spawn("relay", [*relay_cmd, "--t0-ns", str(t0_ns)])
        if not relay.ready.wait(30.0) or relay.proc.poll() is not None:
            raise TeleopError("the relay did not start: " + " | ".join(relay.lines[-5:]))
        if time.time_ns() > t0_ns - 500_000_000:
            raise TeleopError("the relay took longer than --start-delay to start; "
                               "give a larger --start-delay")
        node_t0 = [*node_common, "--t0-ns", str(t0_ns)]
        slave_extra = ["--listen", o.slave_listen] if o.slave_listen else []
        spawn("slave", [sys.executable, "-m", "slave_app", *node_t0, *slave_extra])
        spawn("master", [sys.executable, "-m", "master_app", *node_t0, *o.operator_args])
        # CPU use of each program (threads included) and of the log writers, from /proc,
        # over the run after a settling second (bench net reports it)
        cpu_meter = CpuMeter({n: c.proc.pid for n, c in children.items()},
                             start_ns=t0_ns + 1_000_000_000,
                             end_ns=t0_ns + int((duration - 0.2) * 1e9))
        if not o.quiet:
            write_line(f"teleop up: relay on {endpoint}; master and slave start in "
                      f"{lead_s:g} s and run {duration:g} s -> {out}")
        tty = sys.stderr.isatty()
        deadline = t0_ns + int((duration + 30.0) * 1e9)
        next_line = time.monotonic()
        nodes = (children["master"], children["slave"])
        next_scan = time.monotonic() + 2.0
        while any(c.proc.poll() is None for c in nodes):
            for c in children.values():
                c.sample_rss()
            cpu_meter.sample()
            if time.monotonic() >= next_scan:  # another run started meanwhile?
                others = sorted(set(others) | set(other_runs()))
                next_scan = time.monotonic() + 2.0
            if interrupted["flag"] or time.time_ns() > deadline:
                break
            now = time.monotonic()
            if not o.quiet and now >= next_line and any(c.status for c in nodes):
                line = _fmt_status(children)
                if tty:
                    write_line("\r" + line + "   ", end="")
                    next_line = now + 0.5
                else:
                    write_line(line)
                    next_line = now + 5.0
            time.sleep(0.1)
        if tty and not o.quiet:
            write_line("")
    finally:
        for name in ("master", "slave", "relay"):
            if name in children:
                codes[name] = _stop(children[name])
        for s, h in old.items():
            signal.signal(s, h)
        if live_sink is not None:
            live_sink.close()
    wall = time.monotonic() - t_start
    others = sorted(set(others) | set(other_runs()))
    result: dict[str, Any] = {
        "out": str(out), "exit_codes": codes, "interrupted": interrupted["flag"],
        "wall_s": wall, "endpoint": endpoint,
        "summaries": {n: c.summary for n, c in children.items() if c.summary},
        "stop_s": {n: c.stop_s for n, c in children.items()},
        "rss_mb": {n: (c.summary or {}).get("rss_mb") or c.rss_mb
                   for n, c in children.items()},
        "cpu_ms_per_s": cpu_meter.figures(), "cpu_window_s": cpu_meter.window_s(),
    }
    from common.review.validity import UP_RECORD

    (out / UP_RECORD).write_text(json.dumps({"other_runs": others,
                                             "authenticated": not o.insecure}) + "\n")
    if o.review:
        from common.review.report import review

        metrics = review(out)
        metrics["realtime"] = {
            "exit_codes": codes, "rss_mb": result["rss_mb"], "other_runs": others,
            "stop_s": result["stop_s"],
            "authenticated": not o.insecure,
            "catchup_ticks": {r: s["counters"]["catchup_ticks"]
                              for r, s in result["summaries"].items() if "counters" in s},
            "peer_lost_events": {r: s["counters"]["peer_lost_events"]
                                 for r, s in result["summaries"].items() if "counters" in s},
            # ms of CPU per s of run from /proc (threads and log writers included)
            "cpu_ms_per_s": result["cpu_ms_per_s"], "cpu_window_s": result["cpu_window_s"],
        }
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        result["metrics"] = metrics
    return result


def cmd_up(args: Any) -> int:
    """``teleop up``: run, print the metrics table, write metrics.json."""
    from common.realtime.options import default_out
    from common.review.report import format_table

    out = Path(args.out) if args.out else default_out(args.scenario,
                                                      args.scheme or args.predictor)
    from common.review.summary import format_summary, paper_bounds
    from common.scenario import load_scenario, scheme_override

    overrides = scheme_override(args.scheme) + list(args.set)
    res = run_up(UpOptions(scenario=args.scenario, predictor=args.predictor,
                           overrides=overrides,
                           duration=args.duration, out=out,
                           start_delay_s=args.start_delay, lowlatency=args.lowlatency,
                           rt_priority=args.rt_priority, spin_us=args.spin_us, gui=args.gui,
                           clock_sync=args.clock_sync, slave_listen=args.slave_listen,
                           quiet=args.quiet, live=args.live, live_port=args.live_port,
                           live_host=args.live_host, insecure=args.insecure,
                           config=args.config, auth_key=args.auth_key,
                           operator_args=operator_args(args)))
    bad = {n: c for n, c in res["exit_codes"].items() if c not in (0, None)}
    if args.all:
        print(format_table(res["metrics"]))
    sc = load_scenario(args.scenario, overrides)
    print(format_summary(res["metrics"], out, ["master.mcap", "slave.mcap", "relay.mcap"],
                         paper_bounds(sc)))
    if res["interrupted"]:
        write_line("teleop up: interrupted")
        return 130
    if bad:
        write_line(f"teleop up: programs ended with errors: {bad}")
        return 1
    return 0


def operator_args(args: Any) -> list[str]:
    """The master's ``--operator-*`` options of a ``teleop up`` command line."""
    from common.errors import check_number

    out: list[str] = []
    for opt, value in (("--operator-web", args.operator_web),
                       ("--operator-foxglove", args.operator_foxglove)):
        if value is not None:
            check_number(opt, value, 0, 65535, integer=True)
            out += [opt, str(value)]
    if args.operator_gamepad:
        out.append("--operator-gamepad")
    if out:
        out += ["--operator-host", args.operator_host]
    return out


def add_up_arguments(p: Any) -> None:
    """Options of ``teleop up`` (besides --scenario/--set, added by the CLI)."""
    from common.control.predictors import PREDICTORS
    from common.realtime.options import (
        RT_OUT_PATTERN,
        add_live_arguments,
        add_operator_arguments,
    )
    from common.review.summary import add_all_argument
    from common.scenario import add_scheme_argument

    p.add_argument("--predictor", default="proposed", choices=sorted(PREDICTORS),
                   help="the state predictor of both sides")
    add_scheme_argument(p)
    p.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    p.add_argument("--out", help=f"run folder (default: {RT_OUT_PATTERN})")
    p.add_argument("--start-delay", type=float, default=4.0,
                   help="seconds from launch to the common start t0 (with clock sync "
                        f"{SYNC_STARTUP_S:g} s more: its start-up exchanges come first)")
    p.add_argument("--lowlatency", action=argparse.BooleanOptionalAction, default=True,
                   help="Zenoh's lowlatency transport in all three programs (default on: "
                        "measured p99 one-way delay 0.5 s + 1.8..3.2 ms against 3.6..4.2 ms)")
    p.add_argument("--rt-priority", type=int, default=50, metavar="N",
                   help="SCHED_FIFO priority for all three programs where permitted, "
                        "else the normal scheduler (default 50; 0: off)")
    p.add_argument("--spin-us", type=float, default=DEFAULT_SPIN_US,
                   help="busy-wait [us] before each deadline in all three programs")
    p.add_argument("--gui", action="store_true", help="PyBullet windows for both arms")
    p.add_argument("--clock-sync", action="store_true",
                   help="continuous NTP-style synchronization (offset and rate) between "
                        "master and slave on a direct link; on by itself with a scenario "
                        "[clock] table")
    p.add_argument("--slave-listen", help="extra endpoint the slave listens on (tests; "
                                          "default: none)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_all_argument(p)
    add_live_arguments(p)
    add_operator_arguments(p)
    p.add_argument("--insecure", action="store_true",
                   help="no per-run secret and no access control (prints a warning)")
    p.add_argument("--auth-key", metavar="FILE",
                   help="master and slave sign every message with HMAC-SHA256 (key file of "
                        ">= 16 bytes) and reject wrongly signed ones")
    p.add_argument("--config", metavar="FILE",
                   help="a Zenoh JSON5 config for all three programs (e.g. TLS; see "
                        "common/net/zenoh_configs/)")
