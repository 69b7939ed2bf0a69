"""Mutation check of the control math and the receive path (not part of the default suite).

Each mutant is one small, plausible bug: a code snippet of the product tree and what it
becomes. For every mutant the tree is copied to a temporary directory, the snippet is
replaced there (it must occur exactly once in the product packages, or the check stops
with an error naming it: a refactor that moves code keeps the mutant valid, one that
changes the code must update the list), and the mutant's test selection is run with
pytest in that copy. The mutant is *killed* when the selection fails. The unmutated copy
runs every selection first and must pass.

    python tests/mutation/run_mutants.py                 # all mutants
    python tests/mutation/run_mutants.py --list          # what they are
    python tests/mutation/run_mutants.py --only erratum_sign,phi --json out.json

Prints one line per mutant and ``killed K/N``; writes the same as JSON (default
``logs/mutation-report.json``). Exit status 0 when every mutant is killed, 1 when one
survived, 2 when a snippet is missing or the unmutated tree fails.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = ("common", "master_app", "slave_app", "netem")  # where snippets are searched
_IGNORE_ANYWHERE = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info",
                                          ".pytest_cache", ".ruff_cache", ".mypy_cache")
_IGNORE_AT_ROOT = {"build", "logs"}  # the run logs and the build tree, not common/logs


def _ignored(directory: str, names: list[str]) -> set[str]:
    """What the copy of the tree leaves out."""
    ignored = set(_IGNORE_ANYWHERE(directory, names))
    if Path(directory).resolve() == ROOT:
        ignored |= _IGNORE_AT_ROOT & set(names)
    return ignored


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str  # the bug, in words
    snippet: str  # exact code, unique in the product packages
    replacement: str
    tests: tuple[str, ...]  # the pytest selection expected to kill it


CONTROL = ("tests/test_adaptive.py", "tests/test_predictors.py", "tests/test_generator.py")
WIRE = ("tests/test_wire.py",)

MUTANTS: tuple[Mutant, ...] = (
    Mutant("ki_joint2", "(7)/(8): joint 2's feedback uses joint 1's gain K_i[0]",
           "- ki[1] * r1,", "- ki[0] * r1,", CONTROL),
    Mutant("lam_i_qdd_r_joint2", "(7)/(8): joint 2's qdd_r uses joint 1's Lambda_i[0]",
           "a2 = qdd_d[1] - l2 * de1", "a2 = qdd_d[1] - l1 * de1", CONTROL),
    Mutant("lam_i_qd_r_joint1", "(7)/(8): joint 1's qd_r uses joint 2's Lambda_i[1]",
           "v0 = qd_d[0] - l1 * e0", "v0 = qd_d[0] - l2 * e0", CONTROL),
    Mutant("tau_ext_sign", "(7)/(8): the external torque added instead of cancelled",
           "tau_ext_sign=-self.sign", "tau_ext_sign=self.sign", CONTROL),
    Mutant("adaptation_sign", "(9): theta_hat[2] moves up the gradient",
           "th[2] = th2 - dt * gamma[2]", "th[2] = th2 + dt * gamma[2]", CONTROL),
    Mutant("regressor_entry", "Y: sign of the sin(q2) qd1 v1 term of row 2",
           "c2 * a1 + s2 * qd[0] * v[0]", "c2 * a1 - s2 * qd[0] * v[0]",
           ("tests/test_arm_model.py", *CONTROL)),
    Mutant("erratum_sign", "(17): the printed +tau_env (the erratum reverted)",
           "self._peer_f = [neg * t for t in peer.tau]",
           "self._peer_f = [t for t in peer.tau]", CONTROL),
    Mutant("phi", "phi = exp(-a dt) off by 0.1 % in the exponent",
           "math.exp(-aj * self.dt) for aj in self.a", "math.exp(-aj * self.dt * 1.001) "
           "for aj in self.a", CONTROL),
    Mutant("zoh_b_w", "generator ZOH: b_w = (1 - e_l)/lam off by 0.1 %",
           "b_w = (1.0 - e_l) / lam", "b_w = 1.001 * (1.0 - e_l) / lam", CONTROL),
    Mutant("zoh_b_r", "generator ZOH: b_r with the exponentials swapped",
           "(phi - e_l) / (lam - a)", "(e_l - phi) / (lam - a)", CONTROL),
    Mutant("ring_index", "proposed (18): window start read one slot late",
           "slot = (k - n) % self._size\n        x = self._x\n        p0",
           "slot = (k - n + 1) % self._size\n        x = self._x\n        p0", CONTROL),
    Mutant("window_power", "proposed (18): phi^N dropped from joint 2's window sum",
           "(x[1] - p1 * self._xb1[slot])", "(x[1] - self._xb1[slot])", CONTROL),
    Mutant("force_term", "proposed (18): joint 1's (1 - phi^N) f / K as f / K",
           "+ (1.0 - p0) * f_sample[0] / self._kg0", "+ f_sample[0] / self._kg0", CONTROL),
    Mutant("conventional_gain", "conventional (23): error feedback with the sign of E flipped",
           "(1.0 - ph) / a * -e for", "(1.0 - ph) / a * e for", CONTROL),
    Mutant("clamp_off_by_one", "predictor: a delay one tick past the history not clamped",
           "if 0 <= n <= self.k and n <= self.cfg.max_delay_steps:",
           "if 0 <= n <= self.k and n <= self.cfg.max_delay_steps + 1:", CONTROL),
    Mutant("replica_input", "replica driven by its own output instead of this side's prediction",
           "self._rep_commit(rhat)  # ... and ours", "self._rep_commit(rep)  # ... and ours",
           CONTROL),
    Mutant("channel_delay", "lock-step channel: a constant delay one tick longer",
           "self._fifo.append((k + self._fixed_ticks, msg))",
           "self._fifo.append((k + self._fixed_ticks + 1, msg))", ("tests/test_paper_sim.py",)),
    Mutant("lockstep_sample_age", "lock-step receiver: the sample's age one tick too many",
           "            n = k - s.k\n", "            n = k - s.k + 1\n",
           ("tests/test_paper_sim.py",)),
    Mutant("rx_stale", "RxFilter: an older send time accepted when seq is higher",
           "(msg.seq <= newest.seq or msg.t_ns <= newest.t_ns)",
           "(msg.seq <= newest.seq and msg.t_ns <= newest.t_ns)", WIRE),
    Mutant("rx_duplicate", "RxFilter: accepted seqs not remembered (duplicates look stale)",
           "        self._recent_set.add(msg.seq)\n", "", WIRE),
    Mutant("rx_offset_sign", "RxFilter: clock offset subtracted instead of added",
           "delay = t_recv_ns - msg.t_ns + self.offset_ns",
           "delay = t_recv_ns - msg.t_ns - self.offset_ns", WIRE),
    Mutant("rx_negative_tolerance", "RxFilter: negative-delay tolerance ignored",
           "if delay < -self.negative_tolerance_ns:", "if delay < 0:", WIRE),
)


class SnippetError(RuntimeError):
    pass


def locate(tree: Path, m: Mutant) -> Path:
    """The one product file holding ``m.snippet`` exactly once, else SnippetError."""
    hits = []
    for pkg in PRODUCT:
        for path in sorted((tree / pkg).rglob("*.py")):
            n = path.read_text().count(m.snippet)
            hits += [path] * n
    if len(hits) != 1:
        where = ", ".join(str(p.relative_to(tree)) for p in hits) or "nowhere"
        raise SnippetError(f"mutant {m.name}: snippet {m.snippet!r} found {len(hits)} times "
                           f"({where}); it must occur exactly once -- update the mutant list")
    return hits[0]


def copy_tree(dest: Path) -> Path:
    tree = dest / "tree"
    shutil.copytree(ROOT, tree, ignore=_ignored)
    (tree / "logs").mkdir(exist_ok=True)
    return tree


def run_pytest(tree: Path, tests: tuple[str, ...], timeout_s: float) -> tuple[str, float, str]:
    """('passed' | 'failed' | 'timeout', seconds, last lines of output) in ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # pytest and whatever it launched
        out, _ = proc.communicate()
        return "timeout", time.monotonic() - t0, out[-2000:]
    status = "passed" if proc.returncode == 0 else "failed"
    return status, time.monotonic() - t0, out[-2000:]


def check_imports(tree: Path) -> None:
    """The copy's packages, not the installed ones, must be what pytest imports there."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    code = "import common, netem; print(common.__file__); print(netem.__file__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True,
                         text=True, timeout=60).stdout.split()
    if len(out) != 2 or not all(Path(p).resolve().is_relative_to(tree.resolve()) for p in out):
        raise SnippetError(f"the copy imports the installed packages, not its own: {out}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--list", action="store_true", help="print the mutants and exit")
    ap.add_argument("--only", default="", help="comma-separated mutant names")
    ap.add_argument("--json", type=Path, default=ROOT / "logs" / "mutation-report.json",
                    help="where to write the report")
    ap.add_argument("--timeout", type=float, default=900.0,
                    help="seconds per test run (a mutant that hangs counts as killed)")
    a = ap.parse_args(argv)
    mutants = MUTANTS
    if a.only:
        names = {n.strip() for n in a.only.split(",") if n.strip()}
        unknown = names - {m.name for m in MUTANTS}
        if unknown:
            print(f"error: unknown mutant(s) {sorted(unknown)}; --list shows them",
                  file=sys.stderr)
            return 2
        mutants = tuple(m for m in MUTANTS if m.name in names)
    if a.list:
        for m in mutants:
            print(f"{m.name:<24} {m.what}  [{' '.join(m.tests)}]")
        return 0

    results = []
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        pristine = copy_tree(Path(tmp))
        try:
            check_imports(pristine)
            for m in mutants:  # every snippet present before anything runs
                locate(pristine, m)
        except SnippetError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        selections = sorted({t for m in mutants for t in m.tests})
        status, secs, out = run_pytest(pristine, tuple(selections), a.timeout)
        print(f"unmutated tree: {status} ({secs:.0f} s) on {' '.join(selections)}", flush=True)
        if status != "passed":
            print(out, file=sys.stderr)
            print("error: the unmutated tree must pass its selections", file=sys.stderr)
            return 2
        for i, m in enumerate(mutants, 1):
            work = Path(tmp) / f"m{i}"
            work.mkdir()
            tree = copy_tree(work)
            path = locate(tree, m)
            path.write_text(path.read_text().replace(m.snippet, m.replacement, 1))
            status, secs, out = run_pytest(tree, m.tests, a.timeout)
            killed = status != "passed"
            failures = [ln for ln in out.splitlines() if ln.startswith(("FAILED", "ERROR"))]
            results.append({**asdict(m), "file": str(path.relative_to(tree)),
                            "status": status, "killed": killed, "seconds": round(secs, 1),
                            "failures": failures[:5]})
            print(f"[{i}/{len(mutants)}] {'killed  ' if killed else 'SURVIVED'} {m.name:<24} "
                  f"{status:<7} {secs:5.0f} s  {m.what}", flush=True)
            shutil.rmtree(work, ignore_errors=True)
    n_killed = sum(r["killed"] for r in results)
    print(f"killed {n_killed}/{len(results)}")
    report = {"killed": n_killed, "total": len(results), "mutants": results}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {a.json}")
    return 0 if n_killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
