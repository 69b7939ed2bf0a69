"""Load a run folder's MCAP logs into time-aligned numpy arrays for review.

The MCAP files are the single source of truth: lock-step and networked runs are
reviewed by the same code. Slave signals are interpolated onto the master's time base
(in lock-step the two time bases are identical, so this is exact). The decoded arrays
of a complete log are cached beside it (:mod:`common.review.run_cache`, keyed on the
file, never used stale).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import RunError
from common.logs.mcap_read import McapReadError, TableSpec, read_mcap
from common.review import run_cache

ROLES = ("master", "slave")


@dataclass
class SideData:
    """One side's per-tick signals (rows are ticks, columns joints).

    ``tables`` holds the high-rate topics read as columns (:data:`TABLES`: a message
    per tick or per arrival), ``extra_topics`` every other topic as (log time, message)
    pairs; the markers and FrameTransforms (:data:`SKIPPED`) are not read.
    """

    t: np.ndarray
    series: dict[str, np.ndarray]
    metadata: dict[str, str]
    note: str
    complete: bool
    extra_topics: dict[str, list[tuple[int, dict]]] = field(default_factory=dict)
    tables: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.series[key]


@dataclass
class RunData:
    path: Path
    master: SideData
    slave_raw: SideData
    slave: dict[str, np.ndarray]  # slave series interpolated onto master.t
    notes: list[str]

    @property
    def t(self) -> np.ndarray:
        return self.master.t


_FIELDS = {
    "state": ("q", "qd", "tau_cmd", "tau_ext", "e", "theta_hat"),
    "generator": ("q_d", "qd_d", "qdd_d", "r"),
    "prediction": ("rhat", "replica", "n", "n_replica", "sample_k"),
}
#: The receiver's ``/<role>/rx`` and the loop's ``/<role>/loop`` (or ``/loop/timing``).
RX_TABLE: TableSpec = {"t": "f", "seq": "i", "k": "i", "t_send_ns": "i", "t_recv_ns": "i",
                       "delay_s": "f", "accepted": "?", "reason": "s"}
LOOP_TABLE: TableSpec = {"t": "f", "k": "i", "lateness_us": "f", "missed": "?",
                         "send_us": "f"}  # send_us: NaN in logs from before it was added
#: Topics the review never reads: the 3D view's markers, transforms, joint states and URDF.
SKIPPED = ("/{role}/tf", "/{role}/scene", "/{role}/joints", "/{role}/robot_description")


def tables_of(role: str) -> dict[str, TableSpec]:
    """The topics of a ``role``'s log read as columns, with their fields."""
    from common.logs.topics import LEGACY_LOOP_TOPIC, loop_topic

    node = {f"/{role}/{topic}": {"t": "f", **dict.fromkeys(names, "v")}
            for topic, names in _FIELDS.items()}
    return {**node, f"/{role}/rx": RX_TABLE, loop_topic(role): LOOP_TABLE,
            LEGACY_LOOP_TOPIC: LOOP_TABLE}


def load_side(path: Path, role: str, cache: bool = True) -> SideData:
    """One side's log as arrays; from the cache beside it when that matches the file."""
    key = run_cache.file_key(path) if cache else None
    if key is not None:
        hit = run_cache.load(path, key)
        if hit is not None:
            return SideData(hit["t"], hit["series"], hit["metadata"], hit["note"],
                            hit["complete"], hit["extra_topics"], hit["tables"])
    side = _decode_side(path, role)
    if key is not None and side.complete:
        run_cache.save(path, key, side.t, side.series, side.metadata, side.note,
                       side.complete, side.extra_topics, side.tables)
    return side


def _decode_side(path: Path, role: str) -> SideData:
    contents = read_mcap(path, tables_of(role),
                         skip={name.format(role=role) for name in SKIPPED})
    series: dict[str, np.ndarray] = {}
    t_ref: np.ndarray | None = None
    for topic, names in _FIELDS.items():
        table = contents.tables.pop(f"/{role}/{topic}", None)
        if table is None or not table["t"].size:
            if not contents.complete:
                raise RunError(f"{path}: nothing to review, the file was cut before its "
                               f"first complete chunk ({contents.note})")
            found = ", ".join(sorted([*contents.topics, *contents.tables])[:8]) or "none"
            raise RunError(f"{path}: no messages on /{role}/{topic}; is this a {role} log "
                           f"written by this testbed? (topics in the file: {found})")
        n = min(len(table["t"]), len(t_ref)) if t_ref is not None else len(table["t"])
        if t_ref is None:
            t_ref = table["t"]
        else:
            t_ref = t_ref[:n]
            for key in list(series):
                series[key] = series[key][:n]
        for name in names:
            series[name] = table[name][:n]
    assert t_ref is not None
    meta = {}
    for values in contents.metadata.values():
        meta.update(values)
    tables = {k: v for k, v in contents.tables.items() if v["log_time"].size}
    return SideData(t_ref, series, meta, contents.note, contents.complete,
                    dict(contents.topics), tables)


def _overlap(m: SideData, s: SideData, notes: list[str]) -> SideData:
    """Cut the master's ticks to the time range both logs cover (a log was cut short)."""
    lo, hi = max(m.t[0], s.t[0]), min(m.t[-1], s.t[-1])
    keep = (m.t >= lo - 1e-9) & (m.t <= hi + 1e-9)
    if not keep.any():
        raise RunError(f"master.mcap covers {m.t[0]:.3f}..{m.t[-1]:.3f} s and slave.mcap "
                       f"{s.t[0]:.3f}..{s.t[-1]:.3f} s: no common time range to review")
    if keep.all():
        return m
    notes.append(f"reviewing {lo:.3f}..{hi:.3f} s, the time range both logs cover "
                 f"(master.mcap {m.t[0]:.3f}..{m.t[-1]:.3f} s, slave.mcap "
                 f"{s.t[0]:.3f}..{s.t[-1]:.3f} s)")
    return SideData(m.t[keep], {k: v[keep] for k, v in m.series.items()}, m.metadata,
                    m.note, m.complete, m.extra_topics, m.tables)


#: Logs smaller than this are decoded in one process (a helper would cost more).
PARALLEL_MIN_BYTES = 1 << 20


def _decode_in_child(conn: Any, path: Path, role: str, cache: bool) -> None:
    try:
        conn.send(("ok", load_side(path, role, cache)))
    except Exception as exc:  # noqa: BLE001 - handed to the parent, which raises it
        conn.send(("error", exc))
    finally:
        conn.close()


def _python_threads() -> int:
    """Threads this interpreter started (foreign threads that once called into Python,
    such as a native library's server threads, stay listed as dummies after they end)."""
    import threading

    return sum(1 for t in threading.enumerate() if not isinstance(t, threading._DummyThread))


def _load_sides(files: dict[str, Path], cache: bool) -> dict[str, SideData]:
    """Both sides of a run. When both logs must be decoded (no matching cache), are large
    and a fork is safe (Linux, one thread, two CPUs), the slave's is decoded by a forked
    helper process while this one decodes the master's: the decode is pure-Python JSON
    work, so on two cores this nearly halves a cold review. Anything else: in turn."""
    import os
    import sys

    slave = files["slave"]
    parallel = (sys.platform.startswith("linux") and (os.cpu_count() or 1) >= 2
                and _python_threads() == 1
                and all(f.stat().st_size >= PARALLEL_MIN_BYTES for f in files.values()))
    if parallel and cache:
        key = run_cache.file_key(slave)
        parallel = key is None or run_cache.load(slave, key) is None
    if not parallel:
        return {role: load_side(f, role, cache) for role, f in files.items()}
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_decode_in_child, args=(send, slave, "slave", cache),
                       name="review-slave", daemon=True)
    proc.start()
    send.close()
    try:
        master = load_side(files["master"], "master", cache)
        try:
            status, value = recv.recv()
        except EOFError:  # the helper died: decode here
            status, value = "ok", load_side(slave, "slave", cache)
    finally:
        recv.close()
        proc.join(5.0)
        if proc.is_alive():  # pragma: no cover - only if the parent failed first
            proc.terminate()
            proc.join()
    if status == "error":
        raise value
    return {"master": master, "slave": value}


def load_run(path: Path, cache: bool = True) -> RunData:
    """Read ``master.mcap`` and ``slave.mcap`` of a run folder (clear errors otherwise).

    ``cache=False`` decodes the MCAP files even when a matching cache is beside them.
    """
    path = Path(path)
    if not path.exists():
        raise RunError(f"run folder {path} does not exist")
    if path.is_file():
        raise RunError(f"{path} is a file; give the run folder that holds master.mcap and "
                       "slave.mcap (as written by `teleop sim --out DIR` or `teleop up`)")
    files = {role: path / f"{role}.mcap" for role in ROLES}
    for role, f in files.items():
        if not f.exists():
            raise RunError(f"{path} has no {role}.mcap; a run folder holds master.mcap and "
                           "slave.mcap (written by `teleop sim --out DIR` or `teleop up`)")
    try:
        sides = _load_sides(files, cache)
    except McapReadError as exc:
        raise RunError(str(exc)) from None
    notes = [f"{role}.mcap: {sides[role].note}" for role in ROLES if sides[role].note]
    m, s = sides["master"], sides["slave"]
    if not (m.complete and s.complete) and len(m.t) and len(s.t):
        m = _overlap(m, s, notes)
    return RunData(path, m, s, align_slave(m, s), notes)


def align_slave(m: SideData, s: SideData) -> dict[str, np.ndarray]:
    """The slave's series at the master's ticks (:func:`pairing_times`): the same
    arrays when the two sides' ticks fall at the same times, linear interpolation
    otherwise."""
    m_t, s_t = pairing_times(m, s)
    if len(m_t) == len(s_t) and np.array_equal(m_t, s_t):
        return dict(s.series)
    return {key: np.column_stack([np.interp(m_t, s_t, arr[:, j])
                                  for j in range(arr.shape[1])])
            for key, arr in s.series.items()}


def tick_times(side: SideData, role: str) -> tuple[int, int] | None:
    """``(tick0_true_ns, tick_period_true_ns)`` of a real-time loop that kept time by an
    emulated clock (its end-of-run ``/<role>/clock`` message), or None."""
    msgs = side.extra_topics.get(f"/{role}/clock", [])
    if not msgs:
        return None
    msg = msgs[-1][1]
    t0, period = msg.get("tick0_true_ns"), msg.get("tick_period_true_ns")
    if msg.get("mode") != "realtime-emulated" or not isinstance(t0, int) \
            or not isinstance(period, int) or period <= 0:
        return None
    return t0, period


def pairing_times(m: SideData, s: SideData) -> tuple[np.ndarray, np.ndarray]:
    """The times at which the slave's ticks are placed against the master's.

    Each side's ``t`` is its tick's ``k dt`` on its own clock. In lock-step with emulated
    clocks ``t`` is already the tick's true time; with the host's clock for both loops
    it is the true time too. In real time with emulated clocks each loop keeps time by
    its own clock, which drifts: tick k of the master and tick k of the slave run at
    different true times (80 ppm apart: 48 ms after 10 minutes). Each side's clock
    message then gives its loop's true start and tick length, and the ticks pair by true
    time, as seconds from the master's tick 0."""
    tm, ts = tick_times(m, "master"), tick_times(s, "slave")
    if tm is None or ts is None or not len(m.t):
        return m.t, s.t
    dt = float(np.median(np.diff(m.t))) if len(m.t) > 1 else 1e-3
    k_m = np.rint(m.t / dt)
    k_s = np.rint(s.t / dt)
    return (k_m * tm[1] * 1e-9, (ts[0] - tm[0] + k_s * ts[1]) * 1e-9)
