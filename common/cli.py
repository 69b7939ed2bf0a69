"""``teleop``: the testbed's command line.

lock-step:  sim (simulation in one process), bounds (Lemma 2/3 bounds), scenarios,
            sweep (a parameter grid of lock-step runs in parallel)
real time:  up (relay + slave + master in one command), relay, master, slave,
            auth (a secret for the three programs)
results:    review (metrics and figures of a run), compare (several runs), bench
data:       trace (import a measured delay log as a trace)

``teleop COMMAND --help`` shows a command's options and their defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from common.control.predictors import PREDICTORS
from common.errors import HelpFormatter, TeleopError, apply_help_format
from common.realtime import DEFAULT_SPIN_US
from common.review.summary import add_all_argument
from common.scenario import add_scenario_arguments, add_scheme_argument

#: Commands that need neither Zenoh nor the relay: their parser is built without the
#: real-time programs' (whose modules take ~0.1 s to import), see :func:`main`.
_LOCAL_COMMANDS = frozenset({"sim", "review", "compare", "bounds", "bench", "scenarios",
                             "sweep", "trace", "schemes"})

#: What ``teleop sim`` makes when ``--out`` is not given (see :func:`_run_dir`).
SIM_OUT_HELP = "run folder (default: logs/<YYYYmmdd-HHMMSS>-<scenario>-<predictor>)"


def _run_dir(out: str | None, scenario: str, predictor: str) -> Path:
    if out:
        return Path(out)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("logs") / f"{stamp}-{Path(scenario).stem}-{predictor}"


def cmd_sim(args: argparse.Namespace) -> int:
    from common.lockstep import run_lockstep
    from common.review.report import format_table, review
    from common.review.summary import format_summary, paper_bounds
    from common.scenario import load_scenario, safeguard_warnings, scheme_override

    sc = load_scenario(args.scenario, scheme_override(args.scheme) + args.set)
    for line in safeguard_warnings(sc):
        print(line, file=sys.stderr)
    label = args.predictor if sc.scheme_kind == "paper" else sc.scheme_kind
    out = _run_dir(args.out, args.scenario, label)
    what = f"predictor {args.predictor}" if sc.scheme_kind == "paper" else \
        f"scheme {sc.scheme_kind}"
    print(f"lock-step run: scenario {sc.name}, {what}, {sc.duration_s:g} s -> {out}")
    res = run_lockstep(sc, args.predictor, out, progress=True)
    metrics = review(out)
    metrics["lockstep"] = {"wall_s": res.wall_s, "realtime_factor": res.realtime_factor,
                           "sent": res.sent, "lost": res.lost}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if args.all:
        print(format_table(metrics))
    print(format_summary(metrics, out, ["master.mcap", "slave.mcap"], paper_bounds(sc)))
    return 0


def cmd_review(args: argparse.Namespace) -> int:
    from common.review.report import format_table, parse_window, review

    window = parse_window(args.window)
    metrics = review(Path(args.run), window, cache=not args.no_cache,
                     reference=Path(args.reference) if args.reference else None)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(f"review of {args.run}")
        print(format_table(metrics))
    if getattr(args, "plots", False):
        from common.review.plots import plot_run

        for f in plot_run(Path(args.run), window=window):
            print(f"wrote {f}", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from common.review.compare import compare_runs, format_comparison, plot_comparison
    from common.review.report import parse_window

    window = parse_window(args.window)
    runs, result = compare_runs([Path(r) for r in args.runs], window)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_comparison(result))
    if args.out:
        out = Path(args.out)
        for f in plot_comparison(runs, out, window):
            print(f"wrote {f}", file=sys.stderr if args.json else sys.stdout)
        (out / "compare.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


def cmd_bounds(args: argparse.Namespace) -> int:
    from common.control.bounds import scenario_bounds
    from common.scenario import load_scenario, scheme_override

    sc = load_scenario(args.scenario, scheme_override(args.scheme) + args.set)
    b = scenario_bounds(sc)
    if sc.scheme_kind == "pd":
        return _pd_bounds(sc, b, args.json)
    if args.json:
        print(json.dumps(b, indent=2))
        return 0
    print(f"Lemma 2 / Lemma 3 bounds for {args.scenario} "
          f"(T_m = {b['delays_s']['m2s']:g} s, T_s = {b['delays_s']['s2m']:g} s)")
    print(f"  ||rtilde_md|| <= {b['pred_err_md']:.4f}   (Lemma 2, eq. 20)")
    print(f"  ||rtilde_sd|| <= {b['pred_err_sd']:.4f}   (Lemma 2, eq. 21)")
    print(f"  ||q_m - q_s|| <= {b['pos_err']:.4f}   (Lemma 3, eq. 25)")
    print(f"  ||qd_m - qd_s|| <= {b['vel_err']:.4f}   (Lemma 3, eq. 25)")
    for ch in b["lmi"]:
        eig = ", ".join(f"{e:.3g}" for e in ch["eigenvalues"])
        print(f"  joint {ch['joint'] + 1}: LMI at p = {ch['p']:.4g} has eigenvalues [{eig}] "
              f"({'negative definite' if ch['negative_definite'] else 'NOT negative definite'})"
              f", C_j = {ch['C_numeric']:.6g} (closed form {ch['C_closed_form']:.6g})")
    return 0 if b["lmi_ok"] else 1


def _pd_bounds(sc: Any, b: dict[str, Any], as_json: bool) -> int:
    """``teleop bounds --scheme pd``: the PD scheme's conditions at the delays' upper bound
    (the largest delay of the run's packets on each direction)."""
    from common.control.arm_model import mass_matrix
    from common.control.schemes import scheme_config
    from common.control.schemes.pd import pd_conditions
    from common.world.urdf import load_link_params

    upper = {d: sc.delay_upper_bound(d) for d in ("m2s", "s2m")}
    t_m, t_s = upper["m2s"]["max_s"], upper["s2m"]["max_s"]
    q0 = tuple(float(v) for v in sc.q0["master"])
    if sc.arm_model is not None:  # an arm from a URDF: its model's M(q0)
        m_q0 = sc.arm_model.mass_matrix(q0)
    else:  # the planar arm's closed form
        m_q0 = mass_matrix((q0[0], q0[1]), load_link_params().theta())
    inertia = tuple(float(m_q0[j][j]) for j in range(len(q0)))  # M(q0)'s diagonal
    cond = pd_conditions(scheme_config(sc.scheme), t_m, t_s, inertia)
    if as_json:
        print(json.dumps({"scheme": "pd", "delay_upper_bound_s": upper, **cond}, indent=2))
        return 0 if cond["holds"] else 1
    print(f"PD + damping conditions for {sc.name} at the delays' upper bound, the largest "
          f"delay of the run's packets: T_1 = {t_m:.4g} s m2s, T_2 = {t_s:.4g} s s2m "
          f"(nominal {upper['m2s']['nominal_s']:g} / {upper['s2m']['nominal_s']:g} s, "
          f"p99.9 {upper['m2s']['p999_s']:.4g} / {upper['s2m']['p999_s']:.4g} s)")
    for j in cond["joints"]:
        ok = "holds" if j["passivity_holds"] else "VIOLATED"
        print(f"  joint {j['joint'] + 1}: Kp = {j['kp']:g}, Kv = {j['kv']:g}, B = {j['damping']:g}"
              f"; passivity (Lee-Spong) B >= Kp (T_1 + T_2)/2 = "
              f"{j['passivity_damping_needed']:.4g}: {ok} (Kp <= {j['passivity_max_kp']:.4g})")
        ok = "holds" if j["nuno2009_holds"] else "VIOLATED"
        if not j["nuno2009_applies"]:
            ok += " (applies to Kv = 0 only)"
        print(f"           variable delay (Nuno et al. 2009) 4 B^2 = {j['nuno2009_lhs']:.4g} > "
              f"(T_1^2 + T_2^2) Kp^2 = {j['nuno2009_rhs']:.4g}: {ok}")
        lin = j["linear"]
        if lin["delay_independent"]:
            text = "no delay destabilizes it (B^2 + 2 B Kv >= 2 m Kp)"
        else:
            text = (f"stable only below T_c = {lin['critical_delay_s']:.4g} s "
                    f"(crossing at {lin['omega']:.4g} rad/s): "
                    f"{'holds' if lin['stable'] else 'VIOLATED'} at (T_1 + T_2)/2")
        print(f"           linearized, m = {lin['inertia']:.4g} kg m^2 at q0: {text}")
    print("  verdict: " + ("holds" if cond["holds"] else
                           "VIOLATED (no condition above guarantees stability)"))
    return 0 if cond["holds"] else 1


def cmd_bench(args: argparse.Namespace) -> int:
    from common.bench import sim as bench

    if args.what == "net":
        from common.bench.net import cmd_bench_net

        return cmd_bench_net(args)
    if args.what == "soak":
        from common.bench.soak import bench_soak, print_soak
        from common.errors import check_number

        check_number("--minutes", args.minutes, 0.0, 24 * 60.0, "min", lo_open=True)
        result = bench_soak(args.minutes)
        bench.write_json(result, Path(args.output) if args.output else None)
        if args.json:
            print(json.dumps(result, indent=2))
        else:
            print_soak(result)
        return 0
    if args.what == "hmac":
        from common.bench.msg_auth import bench_hmac

        result = bench_hmac(repeats=max(1, args.repeats))
    elif args.what == "sim":
        result = bench.bench_sim(args.scenario, args.predictor, args.repeats)
    elif args.what == "sweep":
        from common.bench.sweep_speed import bench_sweep

        result = bench_sweep(duration_s=args.duration or 3.0, repeats=max(1, args.repeats))
    elif args.what == "review":
        from common.bench.review_speed import bench_review

        result = bench_review(args.scenario, args.predictor, args.repeats)
    elif args.what == "logging":
        from common.bench.logging_cost import bench_logging_overhead, realtime_lateness_with_logging

        result = bench_logging_overhead(args.scenario, args.predictor, args.repeats)
        rt = realtime_lateness_with_logging(args.duration or 4.0)
        for side in ("logging_off", "logging_on"):
            for key in ("p50_us", "p99_us", "p999_us", "missed_frac"):
                result[f"rt_{side}_{key}"] = rt[side][key]
        for key in ("p50_us", "p99_us", "p999_us"):  # lateness with logs / without
            off = rt["logging_off"][key]
            result[f"rt_ratio_{key[:-3]}"] = rt["logging_on"][key] / off if off else float("nan")
    else:  # pragma: no cover - argparse restricts choices
        raise SystemExit(f"unknown benchmark {args.what}")
    bench.write_json(result, Path(args.output) if args.output else None)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        bench.print_table(result)
    return 0


def cmd_auth(args: argparse.Namespace) -> int:
    from common.net.auth import create_run_auth

    d = create_run_auth(Path(args.dir))
    print(f"wrote a fresh secret into {d} (0600 files); give all three programs "
          f"--auth {d}")


def _write_atomically(files: dict[Path, str]) -> None:
    """Write every file or none: temporary names first, renamed once all are written."""
    tmp = {}
    try:
        for path, text in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            t = path.with_name(f".{path.name}.part")
            t.write_text(text)
            tmp[path] = t
        for path, t in tmp.items():
            t.replace(path)
    finally:
        for t in tmp.values():
            t.unlink(missing_ok=True)


def cmd_trace_import(args: argparse.Namespace) -> int:
    """``teleop trace import``: a ping log or stamp CSV -> a one-way delay trace CSV."""
    from netem.trace_import import TraceImportError, parse_delay_input, scenario_snippet

    src = Path(args.log)
    try:
        text = src.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise TraceImportError(f"cannot read {src}: {exc.strerror or exc}") from None
    trace = parse_delay_input(text, args.split, args.interval, name=str(src))
    out = Path(args.out)
    files = {out: trace.csv_text()}
    if args.scenario_out:
        snippet = Path(args.scenario_out)
        rel = os.path.relpath(out.resolve(), snippet.resolve().parent)
        files[snippet] = scenario_snippet(rel, max(trace.delays_ms))
    _write_atomically(files)
    d = sorted(trace.delays_ms)
    print(f"{src}: {trace.replies} {'replies' if trace.source == 'ping' else 'packets'}"
          + (f", {trace.missing} missing, {trace.reordered} out of order"
             if trace.source == "ping" else "")
          + f"; one-way delay median {d[len(d) // 2]:.1f} ms, max {d[-1]:.1f} ms -> {out}"
          + (f" (+ {args.scenario_out})" if args.scenario_out else ""))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``teleop sweep``: the lock-step grid on an executor (see :mod:`common.bench.sweep`)."""
    from common.bench.sweep import cmd_sweep as run

    return run(args)


def cmd_scenarios(args: argparse.Namespace) -> int:
    from common.scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        print(f"  {name:<16} {load_scenario(name).description}")
    return 0


def build_parser(local_only: bool = False) -> argparse.ArgumentParser:
    """The whole command line; ``local_only`` leaves out relay, master, slave and up."""
    ap = argparse.ArgumentParser(prog="teleop", description=__doc__.replace("``", ""),
                                 formatter_class=HelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    predictors = sorted(PREDICTORS)

    p = sub.add_parser("sim", help="lock-step simulation (one process, simulated time)")
    add_scenario_arguments(p)
    p.add_argument("--predictor", default="proposed", choices=predictors,
                   help="the state predictor of both sides")
    p.add_argument("--out", help=SIM_OUT_HELP)
    add_all_argument(p)
    add_scheme_argument(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("review", help="metrics of a run folder from its MCAP logs")
    p.add_argument("run", help="run folder holding master.mcap and slave.mcap")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--window", help="START:END in seconds, e.g. 5.5:15 (default: the whole "
                                    "time both logs cover)")
    p.add_argument("--plots", action="store_true",
                   help="also draw the paper's figures (PNG) into the run folder")
    p.add_argument("--no-cache", action="store_true",
                   help="decode the MCAP files even if the cache of decoded arrays beside "
                        "them matches (.<name>.mcap.review-cache)")
    p.add_argument("--reference", metavar="DIR",
                   help="a reference run (e.g. `teleop sim --scheme ideal`): report the "
                        "transparency, RMS and max distance of this run's trajectories and "
                        "forces from it")
    p.set_defaults(func=cmd_review)

    p = sub.add_parser("compare", help="metrics of several runs side by side + overlays")
    p.add_argument("runs", nargs="+", help="run folders (each with master.mcap, slave.mcap)")
    p.add_argument("--out", help="folder for the overlay figures (PNG) and compare.json "
                                 "(default: none written)")
    p.add_argument("--window", help="START:END in seconds, e.g. 5.5:15 (default: the whole "
                                    "time all runs cover)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("bounds", help="Lemma 2 / Lemma 3 bounds of a scenario (--scheme pd: "
                                      "the PD scheme's gain/delay conditions)")
    add_scenario_arguments(p)
    add_scheme_argument(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bounds)

    p = sub.add_parser("bench", help="benchmarks (JSON + table)")
    p.add_argument("what", choices=["sim", "logging", "net", "review", "soak", "hmac", "sweep"],
                   help="sim: lock-step speed against PyBullet alone; logging: what MCAP "
                        "logging costs; net: the three real-time programs together; review: "
                        "whole-process sim and review times; soak: memory growth of a long "
                        "run; hmac: the cost of message authentication; sweep: runs per "
                        "second on a 2-worker local Dask cluster against a 2-process pool")
    p.add_argument("--minutes", type=float, default=5.0,
                   help="soak: minutes of the run")
    p.add_argument("--scenario", default="paper-sim",
                   help="sim, logging, net: the scenario to run")
    p.add_argument("--predictor", default="proposed", choices=predictors,
                   help="sim, logging: the predictor")
    p.add_argument("--repeats", type=int, default=3,
                   help="sim, logging: runs (the best counts); net --live: pairs of runs")
    p.add_argument("--duration", type=float,
                   help="net: seconds of real time (default 15); logging: seconds of the "
                        "real-time part (default 4)")
    p.add_argument("--rt-priority", type=int, default=50,
                   help="net: SCHED_FIFO priority for the three programs where permitted "
                        "(default 50, as teleop up; 0: off)")
    p.add_argument("--lowlatency", action=argparse.BooleanOptionalAction, default=True,
                   help="net: Zenoh's lowlatency transport in all three programs (default on, "
                        "as teleop up)")
    p.add_argument("--spin-us", type=float, default=DEFAULT_SPIN_US,
                   help=f"net: busy-wait before each deadline (default {DEFAULT_SPIN_US:g})")
    p.add_argument("--live", action="store_true",
                   help="net: loop lateness without and with the live view (teleop up "
                        "--live, a client subscribed), --repeats pairs of runs")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument("--output", help="also write the JSON to this file (default: none)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("auth", help="make a secret for relay, master and slave (--auth DIR)")
    p.add_argument("dir", help="directory for the credentials (created 0700)")
    p.set_defaults(func=cmd_auth)

    p = sub.add_parser("sweep", help="a grid of lock-step runs in parallel: table + figures")
    add_scenario_arguments(p)
    p.add_argument("--predictor", default="proposed,conventional,none",
                   help="comma-separated predictors (default proposed,conventional,none)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a grid axis; KEY is any --set key, link.*.KEY sets both directions")
    p.add_argument("--metric", default="pos_sync_err_rms",
                   help="metric of the figures (dotted for nested ones, e.g. delay_m2s.p99)")
    p.add_argument("--out", required=True, help="folder for sweep.csv, sweep.json, PNGs")
    from common.bench.sweep import add_sweep_arguments

    add_sweep_arguments(p)  # --executor, --address, --jobs, --seeds, --resume, --keep-runs
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("trace", help="measured delay data: import a ping log as a trace")
    tsub = p.add_subparsers(dest="trace_command", required=True,
                            help="import: a delay log -> a trace")
    t = tsub.add_parser("import", help="a Linux ping log (or a CSV of send_s,recv_s stamps) "
                                       "-> a time_s,delay_ms one-way trace")
    t.add_argument("log", help="ping output (lines 'icmp_seq=N ... time=X ms') or stamp CSV")
    t.add_argument("--out", required=True, help="the trace CSV to write")
    t.add_argument("--split", type=float, default=0.5,
                   help="one-way share of the round trip (default 0.5)")
    t.add_argument("--interval", type=float, default=1.0,
                   help="ping interval in s: time_s = (seq - first seq) x interval (default 1)")
    t.add_argument("--scenario-out", help="also write a scenario snippet replaying the trace "
                                          "both ways, history long enough")
    t.set_defaults(func=cmd_trace_import)

    p = sub.add_parser("scenarios", help="list the bundled scenarios")
    p.set_defaults(func=cmd_scenarios)
    from common.bench.schemes import add_schemes_parser

    add_schemes_parser(sub)  # teleop schemes: the comparison table and sweep
    if local_only:
        return apply_help_format(ap)
    from netem.relay_cli import add_relay_parser

    add_relay_parser(sub)
    add_program_parsers(sub)  # teleop master, teleop slave, teleop up
    return apply_help_format(ap)


def cmd_program(role: str, args: argparse.Namespace) -> int:
    """``teleop master`` / ``teleop slave``: the program of ``master_app`` / ``slave_app``."""
    from common.realtime.options import options_from_args
    from common.realtime.program import guarded

    if role == "master":
        from master_app.program import run
    else:
        from slave_app.program import run
    return guarded(role, run, options_from_args(role, args))


def add_program_parsers(sub: Any) -> None:
    """Register ``teleop master``, ``teleop slave`` and ``teleop up`` on a subparsers object."""
    from common.realtime.launcher import add_up_arguments, cmd_up
    from common.realtime.options import add_arguments

    for role in ("master", "slave"):
        p = sub.add_parser(role, help=f"the {role} program (real time over Zenoh, through "
                                      "the relay)")
        add_arguments(p)
        p.set_defaults(func=lambda a, role=role: cmd_program(role, a))
    p = sub.add_parser("up", help="relay + slave + master in one command, then the review")
    add_scenario_arguments(p)
    add_up_arguments(p)
    p.set_defaults(func=cmd_up)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    local = bool(argv) and argv[0] in _LOCAL_COMMANDS  # `teleop --help` lists them all
    parser = build_parser(local_only=local)
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the subcommand's usage, not the top-level one
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        return int(args.func(args) or 0)
    except (TeleopError, FileNotFoundError) as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
