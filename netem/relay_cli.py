"""Command line of the delay relay: ``teleop relay`` and ``python -m netem``.

The delay model of each direction comes from the scenario's ``[link.m2s]`` and
``[link.s2m]`` tables (``--scenario``, ``--set link.m2s.jitter.sigma_ms=5``); the flags
below override single values of both directions or of one (``--m2s-...``/``--s2m-...``).
A delay flag replaces a profile or trace of the scenario by that constant delay.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path
from typing import Any

from common.errors import HelpFormatter
from common.scenario import add_scenario_arguments
from netem.relay import DEFAULT_LISTEN, DEFAULT_PREFIX, DEFAULT_SPIN_US, DIRECTIONS

EPILOG = """\
examples:
  teleop relay                                   # paper-sim links (500 ms each way)
  teleop relay --delay-ms 300 --jitter-ms 5 --loss 0.01 --out logs/run1
  teleop relay --m2s-delay-ms 100 --s2m-delay-ms 200 --reorder --jitter-ms 20
  teleop relay --set link.m2s.profile='{kind="sinusoid",mean_ms=300,amplitude_ms=100}'

master and slave connect to the relay's endpoint and publish on PREFIX/m2s/tx and
PREFIX/s2m/tx; the relay republishes every payload unchanged on PREFIX/m2s/rx and
PREFIX/s2m/rx after the configured delay.
"""


def add_relay_arguments(p: argparse.ArgumentParser) -> None:
    """Add the relay's options to parser ``p``."""
    add_scenario_arguments(p, "giving [link.m2s]/[link.s2m]", "link.m2s.jitter.sigma_ms=5")
    p.add_argument("--seed", type=int, help="random seed (default: the scenario's seed)")
    g = p.add_argument_group("link overrides (both directions, or one with --m2s-/--s2m-)")
    for what, unit, help_ in (("delay", "ms", "constant delay in ms"),
                              ("jitter", "ms", "jitter standard deviation in ms"),
                              ("loss", "", "random loss probability")):
        flag = f"{what}-{unit}" if unit else what
        g.add_argument(f"--{flag}", type=float, metavar="X",
                       help=f"{help_} (both; default: the scenario's)")
        for d in DIRECTIONS:
            g.add_argument(f"--{d}-{flag}", type=float, metavar="X",
                           help=f"{help_} ({d}; default: --{flag} or the scenario's)")
    g.add_argument("--jitter-dist", choices=["uniform", "normal", "pareto", "paretonormal"],
                   help="jitter distribution (both; default: the scenario's)")
    g.add_argument("--duplicate", type=float, metavar="P",
                   help="duplication probability (default: the scenario's)")
    order = g.add_mutually_exclusive_group()
    order.add_argument("--reorder", action="store_true",
                       help="let jittered packets overtake (in_order = false)")
    order.add_argument("--in-order", action="store_true", help="never reorder (in_order = true)")
    z = p.add_argument_group("zenoh and process")
    z.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})")
    z.add_argument("--prefix", default=DEFAULT_PREFIX,
                   help=f"key prefix (default {DEFAULT_PREFIX})")
    z.add_argument("--config", metavar="FILE",
                   help="Zenoh JSON5 config file as base (default: none)")
    z.add_argument("--lowlatency", action="store_true",
                   help="Zenoh lowlatency transport (master and slave must agree; teleop up "
                        "uses it)")
    z.add_argument("--out", metavar="DIR", help="write DIR/relay.mcap (default: no log)")
    z.add_argument("--duration", type=float, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C or SIGTERM)")
    z.add_argument("--t0-ns", type=int, metavar="T",
                   help="the run's common start (CLOCK_REALTIME ns), time 0 of delay profiles "
                        "and traces (default: when the relay starts)")
    z.add_argument("--rt-priority", "--rt", dest="rt", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority where permitted, e.g. 50 as teleop up: cuts the "
                        "release error tail under CPU load (0: off)")
    z.add_argument("--auth", metavar="DIR",
                   help="per-run secret in DIR (`teleop auth DIR`): peers must authenticate, "
                        "access control keeps each side on its own keys")
    z.add_argument("--insecure", action="store_true",
                   help="run without --auth without the warning")
    z.add_argument("--max-bytes", type=int, default=4096, metavar="N",
                   help="drop payloads over N bytes on arrival")
    z.add_argument("--spin-us", type=float, default=DEFAULT_SPIN_US,
                   help="spin this long [us] before each release")


def _override_links(link: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Apply the single-value flags to the scenario's link tables (copied)."""
    link = copy.deepcopy(link)
    for d in DIRECTIONS:
        t = link.setdefault(d, {})
        delay = getattr(args, f"{d}_delay_ms")
        delay = args.delay_ms if delay is None else delay
        if delay is not None:
            t.pop("profile", None)
            t.pop("trace", None)
            t["delay_ms"] = delay
        jit = getattr(args, f"{d}_jitter_ms")
        jit = args.jitter_ms if jit is None else jit
        if jit is not None or args.jitter_dist:
            j = t.setdefault("jitter", {})
            if jit is not None:
                j["sigma_ms"] = jit
            if args.jitter_dist:
                j["distribution"] = args.jitter_dist
        loss = getattr(args, f"{d}_loss")
        loss = args.loss if loss is None else loss
        if loss is not None:
            t["loss"] = {"model": "random", "p": loss}
        if args.duplicate is not None:
            t["duplicate"] = args.duplicate
        if args.reorder or args.in_order:
            t["in_order"] = bool(args.in_order)
    return link


def options_from_args(args: argparse.Namespace) -> Any:
    """Build :class:`~netem.relay.RelayOptions` from parsed arguments."""
    from common.scenario import SCENARIO_DIR, load_scenario
    from netem.models import LinkConfig
    from netem.relay import RelayOptions

    sc = load_scenario(args.scenario, args.set)
    path = Path(args.scenario)
    base_dir = path.parent if path.suffix or path.exists() else SCENARIO_DIR
    from common.errors import check_number
    from common.scenario import check_links

    check_number("--duration", args.duration, 0.0, 7 * 86400.0, "s", lo_open=True)
    check_number("--spin-us", args.spin_us, 0.0, 1000.0, "us")
    check_number("--rt", args.rt, 0, 99, integer=True)
    check_number("--t0-ns", args.t0_ns, 1, 2**63 - 1, "ns", integer=True)
    for d in ("", "m2s_", "s2m_"):
        flag = f"--{d.replace('_', '-')}"
        check_number(f"{flag}delay-ms", getattr(args, f"{d}delay_ms"), 0.0, 600_000.0, "ms")
        check_number(f"{flag}jitter-ms", getattr(args, f"{d}jitter_ms"), 0.0, 600_000.0, "ms")
        check_number(f"{flag}loss", getattr(args, f"{d}loss"), 0.0, 1.0)
    check_number("--duplicate", args.duplicate, 0.0, 1.0)
    check_number("--max-bytes", args.max_bytes, 64, 1 << 20, "bytes", integer=True)
    tables = _override_links(sc.link, args)
    # the flags must fit the receivers' history as the scenario's own tables do
    check_links(tables, sc.duration_s, sc.max_delay_steps, sc.control.dt, base_dir=base_dir)
    links = {}
    for d in DIRECTIONS:
        try:
            links[d] = LinkConfig.from_dict(tables.get(d, {}), base_dir=base_dir)
        except ValueError as exc:
            raise ValueError(f"[link.{d}]: {exc}") from None
    listen = args.listen if args.listen else (None if args.config else [DEFAULT_LISTEN])
    return RelayOptions(links=links, seed=sc.seed if args.seed is None else args.seed,
                        listen=listen, prefix=args.prefix.rstrip("/"),
                        config_file=args.config, lowlatency=args.lowlatency,
                        out_dir=Path(args.out) if args.out else None,
                        duration_s=args.duration, rt_priority=args.rt,
                        spin_us=args.spin_us, scenario=sc.name, t0_ns=args.t0_ns,
                        max_bytes=args.max_bytes, auth_dir=args.auth)


def cmd_relay(args: argparse.Namespace) -> int:
    """Run the relay; exit status 0 on a clean stop, 2 on a configuration error."""
    import zenoh

    from common.errors import TeleopError
    from common.realtime.rate_loop import dump_stacks_on_request
    from netem.relay import run_relay

    dump_stacks_on_request()

    try:
        opts = options_from_args(args)
        if opts.auth_dir is None and not args.insecure:
            print("relay: warning: unauthenticated (no --auth DIR): any process that reaches "
                  "the relay's endpoint can publish on both sides' keys", file=sys.stderr)
        run_relay(opts)
    except zenoh.ZError as exc:
        print(f"relay: error: {exc}\n(is another relay on that endpoint? pick another "
              "with --listen)", file=sys.stderr)
        return 2
    except (TeleopError, ValueError, FileNotFoundError) as exc:
        print(f"relay: error: {exc}", file=sys.stderr)
        return 2
    return 0


def add_relay_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``relay`` subcommand on an ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "relay", help="delay relay between master and slave (Zenoh)",
        description=__doc__, epilog=EPILOG, formatter_class=HelpFormatter)
    add_relay_arguments(p)
    p.set_defaults(func=cmd_relay)
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m netem``: the relay without the ``teleop`` front end."""
    p = argparse.ArgumentParser(prog="python -m netem", description=__doc__,
                                epilog=EPILOG.replace("teleop relay", "python -m netem"),
                                formatter_class=HelpFormatter)
    add_relay_arguments(p)
    return cmd_relay(p.parse_args(argv))
