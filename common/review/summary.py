"""The short summary ``teleop sim`` and ``teleop up`` end with (at most ~25 lines).

It answers "did it work" at a glance: whether the run can be trusted (``run.valid`` and
its reasons, :mod:`common.review.validity`), the paper's metrics against their bounds
(Lemma 2, eqs. (20)(21), and Lemma 3, eq. (25), from :func:`common.control.bounds.
scenario_bounds`; for a classic scheme its sync errors and passivity figures), the
measured one-way delay per direction (p50 / p99 / max), the safeguards and, for
networked runs, the loops and the messages; then where the logs and the full metrics
are. The full table (:func:`common.review.report.format_table`) is printed with
``--all``, and is always in ``metrics.json`` and in ``teleop review DIR``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

#: The paper's metrics and the bound of each: (metric key, key of
#: :func:`~common.control.bounds.scenario_bounds`, the bound's name).
PAPER_BOUNDS: tuple[tuple[str, str, str], ...] = (
    ("pred_err_md_max", "pred_err_md", "Lemma 2, eq. (20)"),
    ("pred_err_sd_max", "pred_err_sd", "Lemma 2, eq. (21)"),
    ("pos_sync_err_max", "pos_err", "Lemma 3, eq. (25)"),
    ("vel_sync_err_max", "vel_err", "Lemma 3, eq. (25)"),
)

#: A classic scheme's passivity figure (>= 0 when its channel is passive; rounding aside).
SCHEME_ENERGY_KEYS = ("wave_channel_energy_min", "tdpa_observer_energy_min",
                      "pd_passivity_margin_min")

#: Keys ``metrics.json`` holds besides the review's: what the command that ran the run
#: recorded (the metrics reference of the documentation lists them with these words).
RUN_RECORD_DOCS: dict[str, str] = {
    "lockstep": "teleop sim: ``wall_s`` (the run's wall time [s]), ``realtime_factor`` "
                "(simulated / wall time), ``sent`` and ``lost`` (messages per direction)",
    "realtime": "teleop up: ``exit_codes`` of the three programs, ``rss_mb`` (their peak "
                "memory), ``other_runs`` (other runs seen on the machine), ``stop_s`` (how "
                "long each took after its signal), ``authenticated``, ``catchup_ticks`` and "
                "``peer_lost_events`` per program, ``cpu_ms_per_s`` (ms of CPU per second "
                "of run from /proc, threads included: ``master``, ``slave``, ``relay``, "
                "``log_writers``, ``total``) over ``cpu_window_s`` seconds (from 1 s "
                "after the start to 0.2 s before the end)",
}

ROLES = ("master", "slave")
#: A metric at most this much above its bound is within it (floating-point rounding: a
#: zero bound, as Lemma 2's for tau_env = 0 in free space, meets errors of ~1e-14).
ROUNDING = 1e-12


def _num(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def add_all_argument(ap: Any) -> None:
    """``--all`` on ``teleop sim`` and ``teleop up``: the full metrics table before the
    summary."""
    ap.add_argument("--all", action="store_true",
                    help="print the full metrics table before the summary (it is always "
                         "in DIR/metrics.json and in teleop review DIR)")


def paper_bounds(sc: Any) -> dict[str, Any] | None:
    """Lemma 2 / Lemma 3 bounds of scenario ``sc`` for the paper's scheme (None for the
    other schemes: the bounds are the paper's controller's)."""
    if sc.scheme_kind != "paper":
        return None
    from common.control.bounds import scenario_bounds

    return scenario_bounds(sc)


def _bound_lines(metrics: dict[str, Any], bounds: dict[str, Any] | None) -> list[str]:
    lines = []
    if bounds is not None and "pred_err_md_max" in metrics:
        lines.append("the paper's metrics against their bounds (whole run):")
        for key, bound_key, lemma in PAPER_BOUNDS:
            if key not in metrics:
                continue
            value, bound = metrics[key], float(bounds[bound_key])
            verdict = "within" if value <= bound + ROUNDING else "ABOVE"
            lines.append(f"  {key:<18} {_num(value):>10}  bound {_num(bound):<8} "
                         f"{lemma:<18} {verdict}")
            if verdict == "ABOVE" and bound == 0.0:
                lines += _zero_bound_note(metrics)
        return lines
    lines.append("sync errors (whole run):")
    for key in ("pos_sync_err_max", "vel_sync_err_max"):
        if key in metrics:
            lines.append(f"  {key:<18} {_num(metrics[key]):>10}")
    for key in SCHEME_ENERGY_KEYS:
        if key in metrics:
            lines.append(f"  {key:<18} {_num(metrics[key]):>10} J  (>= 0: passive)")
    return lines


#: A one-way delay whose maximum exceeds its median by more than this [s] varied.
DELAY_VARIED_S = 0.5e-3


def _zero_bound_note(metrics: dict[str, Any]) -> list[str]:
    """Why a bound of 0 (Lemma 2's (21) without an environment force) can read ABOVE
    on a run that is right: the lemma's delay is constant and known in whole ticks, and
    a delay that varies, or clocks that drift (ages that are not whole ticks), leave the
    slave's prediction off by that variation. Nothing is said where neither holds (a
    lock-step run at a constant delay: there a value above 0 is a fault), nor where the
    environment acted (a contact: then the bound's premise tau_env = 0 is what failed)."""
    if float((metrics.get("contact") or {}).get("tau_env_max") or 0.0) > 0.0:
        return []
    spread = max((float(x["max"]) - float(x["p50"]) for d in ("m2s", "s2m")
                  if isinstance(x := metrics.get(f"delay_{d}"), dict) and x.get("n")),
                 default=0.0)
    why = []
    if spread > DELAY_VARIED_S:
        why.append(f"this run's delay rose up to {spread * 1e3:.3g} ms above its median")
    if metrics.get("delay_meas_err"):
        why.append("its clocks drift (ages not whole ticks)")
    if not why:
        return []
    return ["    (a bound of 0 holds for a constant delay of whole ticks; " + " and ".join(why)
            + ": expected, docs/getting-started.md)"]


def _delay_line(metrics: dict[str, Any]) -> list[str]:
    parts = []
    for d in ("m2s", "s2m"):
        x = metrics.get(f"delay_{d}")
        if isinstance(x, dict) and x.get("n"):
            parts.append(f"{d} {_num(x['p50'])} / {_num(x['p99'])} / {_num(x['max'])} s")
    return ["one-way delay p50 / p99 / max: " + ", ".join(parts)] if parts else []


def _safeguard_line(metrics: dict[str, Any]) -> list[str]:
    safe = metrics.get("safe_mode") or {}
    spans = sum(len((safe.get(r) or {}).get("intervals") or []) for r in ROLES)
    guard = metrics.get("guard") or {}
    guard_s = sum(float((guard.get(r) or {}).get("active_s") or 0.0) for r in ROLES)
    limits = metrics.get("limits") or {}
    active = "reached" if limits.get("active") else "not reached"
    return [f"safeguards: safe mode {spans} time(s), horizon guard active {_num(guard_s)} s, "
            f"actuator limits {active}"]


def _network_lines(metrics: dict[str, Any]) -> list[str]:
    lines = []
    loop = metrics.get("loop") or {}
    if loop:
        lines.append("loops: " + ", ".join(
            f"{r} missed {loop[r]['missed_frac']:.2%} of ticks, lateness p99 "
            f"{_num(loop[r]['lateness_p99_us'])} us" for r in ROLES if r in loop))
    cpu = (metrics.get("realtime") or {}).get("cpu_ms_per_s") or {}
    if cpu.get("total") is not None:
        parts = [f"{name.replace('_', ' ')} {cpu[name]:.0f}"
                 for name in ("master", "slave", "relay", "log_writers")
                 if cpu.get(name) is not None]
        lines.append(f"cpu [ms per s of run]: {', '.join(parts)}; all {cpu['total']:.0f} "
                     f"({cpu['total'] / 1e3:.2f} cores)")
    messages = metrics.get("messages") or {}
    if messages:
        lines.append("messages: " + ", ".join(
            f"{r} received {m.get('received', 0)}, rejected {m.get('rejected', 0)}, "
            f"lost {m.get('lost', 0)}" for r, m in messages.items()))
    return lines


def format_summary(metrics: dict[str, Any], run_dir: Path, logs: list[str],
                   bounds: dict[str, Any] | None = None) -> str:
    """The summary of a reviewed run (``metrics`` of :func:`~common.review.report.review`)
    in ``run_dir`` holding the MCAP files ``logs``; ``bounds`` from :func:`paper_bounds`."""
    run = metrics.get("run") or {}
    if run.get("valid", True):
        lines = ["run VALID"]
    else:
        lines = ["run NOT VALID: " + "; ".join(run.get("invalid_reasons", []))]
    what = [f"scenario {run.get('scenario', '?')}", f"scheme {run.get('scheme', 'paper')}"]
    if "predictor" in run:
        what.append(f"predictor {run['predictor']}")
    window = metrics.get("window") or [math.nan, math.nan]
    what.append(f"{run.get('mode', '?')}, {_num(window[0])}..{_num(window[1])} s")
    lines.append(", ".join(what))
    lines += _bound_lines(metrics, bounds)
    lines += _delay_line(metrics)
    lines += _safeguard_line(metrics)
    lines += _network_lines(metrics)
    lines.append(f"logs: {', '.join(str(run_dir / f) for f in logs)}")
    lines.append(f"all metrics: {run_dir / 'metrics.json'} (printed with --all; teleop "
                 f"review {run_dir} recomputes them)")
    lines.append(f"figures: teleop review {run_dir} --plots")
    return "\n".join(lines)
