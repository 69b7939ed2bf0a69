"""The documentation cannot rot: the site builds strictly, the generated reference covers
what the code accepts and writes, the README stays a front door, and every command the
README and the getting-started page show is run here (or marked, with the reason, as
run elsewhere)."""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from docs_checks import ROOT, generated, reference, undocumented_metric_keys

from common.review.report import review

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

README = ROOT / "README.md"
DOCS = ROOT / "docs"
BANNER = "pybullet build time"


def _sections(markdown: str, level: str) -> dict[str, str]:
    """Heading text -> the text up to the next heading of the same or a higher level."""
    parts = re.split(rf"^{level} (.+)$", markdown, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


# --- the site ---------------------------------------------------------------------------

def test_the_site_builds_strictly_with_its_generated_reference(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                          str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "WARNING" not in res.stderr, res.stderr
    html = (tmp_path / "site" / "cli" / "index.html").read_text()
    assert "teleop sim" in html and "--predictor" in html  # the table, not the marker
    assert "reference: cli" not in html
    assert "max_delay_steps" in (tmp_path / "site" / "scenarios" / "index.html").read_text()


# --- the command line -------------------------------------------------------------------

def test_every_command_and_option_is_in_the_cli_reference() -> None:
    """Options as argparse itself shows them (``teleop X --help``), against the reference
    generated from the parsers."""
    ref = reference()
    sections = _sections(generated("cli"), "###")
    commands = ref.cli_commands()
    assert {name for name, _, _ in commands} >= {
        "teleop sim", "teleop up", "teleop review", "teleop relay", "teleop master",
        "teleop slave", "teleop bench", "teleop trace import", "teleop bounds"}
    seen = 0
    for name, parser, _ in commands:
        body = sections[f"`{name}`"]
        shown = set()
        for line in parser.format_help().splitlines():  # "  --opt X, --other  help..."
            invocation = re.match(r"^  (-\S.*?)(?:\s{2,}|$)", line)
            if invocation:
                shown |= set(re.findall(r"--[a-z0-9][a-z0-9-]*", invocation.group(1)))
        shown -= {"--help"}
        seen += len(shown)
        missing = sorted(o for o in shown if f"`{o}`" not in body)
        assert not missing, (name, missing)
        for action in parser._actions:  # positionals too, by their shown name
            if not action.option_strings and not isinstance(
                    action, argparse._SubParsersAction):
                assert f"`{action.metavar or action.dest}`" in body, (name, action.dest)
    assert seen > 100  # the help texts were read (teleop up alone has 20 options)


# --- the scenario -----------------------------------------------------------------------

def _scenario_sections() -> dict[str, str]:
    text = generated("scenario")
    out = _sections(text, "###")
    out.update(_sections(text, "####"))
    return out


def test_every_key_the_scenario_loader_accepts_is_in_the_reference() -> None:
    import common.scenario as scn
    from common.control.guard import GUARD_KEYS
    from common.control.limits import LIMIT_KEYS
    from common.control.playout import PLAYOUT_KEYS
    from common.control.safety import SAFETY_KEYS
    from netem.models import LINK_KEYS

    sections = _scenario_sections()
    assert "`max_delay_steps`" in sections["[run]"]
    for key in scn.TOP_KEYS:  # a table has a section, a value a row at the top level
        assert any(f"[{key}]" in title or f"[{key}." in title for title in sections) or \
            f"`{key}`" in sections["top level"], key
    for title, keys in (("[master], [slave]", scn.ARM_KEYS), ("[run]", scn.RUN_KEYS),
                        ("[limits]", LIMIT_KEYS), ("[safety]", SAFETY_KEYS),
                        ("[guard]", GUARD_KEYS), ("[playout]", PLAYOUT_KEYS)):
        missing = sorted(k for k in keys if f"`{k}`" not in sections[title])
        assert not missing, (title, missing)
    link = sections["[link.m2s], [link.s2m]"] + "".join(
        body for head, body in sections.items() if head.startswith(("profile", "loss", "`j")))
    assert not [k for k in LINK_KEYS if f"`{k}`" not in link]


def _flat_keys(table: dict) -> list[str]:
    out = []
    for key, value in table.items():
        out.append(key)
        if isinstance(value, dict):
            out += _flat_keys(value)
    return out


@pytest.mark.parametrize("path", sorted((ROOT / "common" / "scenarios").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_every_key_of_the_bundled_scenarios_is_in_the_reference(path: Path) -> None:
    from common.control.schemes import SCHEMES
    from common.world.catalog import ENVIRONMENTS, OPERATORS

    sections = _scenario_sections()
    data = tomllib.loads(path.read_text())
    kinds = {"operator": OPERATORS, "environment": ENVIRONMENTS, "scheme": SCHEMES}
    everything = generated("scenario")
    for table, value in data.items():
        if not isinstance(value, dict):
            assert f"`{table}`" in sections["top level"], table
        elif table in kinds:
            kind = value.get("kind", kinds[table].default_kind)
            body = sections[f'[{table}] `kind = "{kind}"`']
            missing = [k for k in value if k != "kind" and f"`{k}`" not in body]
            assert not missing, (table, kind, missing)
        elif table == "link":
            for direction in value.values():
                missing = [k for k in _flat_keys(direction) if f"`{k}`" not in everything]
                assert not missing, (table, missing)
        else:
            title = "[master], [slave]" if table in ("master", "slave") else f"[{table}]"
            missing = [k for k in value if f"`{k}`" not in sections[title]]
            assert not missing, (table, missing)


# --- the review's metrics ---------------------------------------------------------------

def test_every_metric_key_of_a_paper_run_is_in_the_metrics_reference(
        paper_runs: dict[str, Path]) -> None:
    metrics = review(paper_runs["proposed"])
    assert undocumented_metric_keys(metrics) == []
    # a key nobody documented is found (the check can fail)
    assert undocumented_metric_keys({**metrics, "surprise_err_max": 1.0}) == [
        "surprise_err_max"]


@pytest.mark.parametrize("scheme", ["wave", "tdpa", "pd"])
def test_every_metric_key_of_a_classic_scheme_in_contact_is_in_the_reference(
        scheme: str, tmp_path: Path) -> None:
    from common.lockstep import run_lockstep
    from common.scenario import load_scenario

    sc = load_scenario("paper-contact", [f'scheme.kind="{scheme}"', "duration_s=0.3"])
    run_lockstep(sc, "proposed", tmp_path)
    metrics = review(tmp_path)
    energy = {"wave": "wave_channel_energy_min", "tdpa": "tdpa_observer_energy_min",
              "pd": "pd_passivity_margin_min"}[scheme]
    assert energy in metrics and "contact" in metrics  # the scheme's and the wall's keys
    assert undocumented_metric_keys(metrics) == []


# --- the README -------------------------------------------------------------------------

#: The sections of the README before it became a front door: each is one click away.
FORMER_SECTIONS = (
    "Quick start", "What you get", "Command line", "Running the networked system by hand",
    "The wire format", "Scenario files", "Delay models", "Logs, figures and Foxglove",
    "Viewing a run in Foxglove", "Watching a run live", "The predictors",
    "Variable delay and outages", "Remark 3 in numbers",
    "The paper's experiments (Section VII)", "Teleoperation schemes",
    "The schemes compared", "Errata and reconstructions", "Tests", "Safety and security",
    "Benchmarks", "Extending the testbed", "Layout")


def _slug(heading: str) -> str:
    from markdown.extensions.toc import slugify

    return slugify(heading.replace("`", ""), "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)
    return {_slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.MULTILINE)}


def test_the_readme_is_a_front_door_whose_links_all_resolve() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 300
    links = re.findall(r"\]\(([^)#\s]+)(?:#([^)\s]+))?\)", text)
    assert links
    for target, anchor in links:
        if target.startswith("http"):
            continue
        path = ROOT / target
        assert path.exists(), target
        if anchor:
            assert anchor in _anchors(path), (target, anchor)
    rows = dict(re.findall(r"^\| ([^|]+?) \| (\[.+)$", text, flags=re.MULTILINE))
    for section in FORMER_SECTIONS:
        assert section in rows, section
        assert re.search(r"\]\(docs/[a-z-]+\.md", rows[section]), section


# --- the commands the README and the getting-started page show ----------------------------

#: Commands shown but not run here, with where they are run.
RUN_ELSEWHERE = (
    (re.compile(r"^python3 -m venv \.venv$|pip install"),
     "the installation: .ci/run installs the project this way on every CI run"),
    (re.compile(r"^apt-get install chromium"),
     "the browser: .ci/run installs Debian's chromium where it runs as root, and "
     "tests/test_person_rt.py skips its browser test, saying so, without it"),
    (re.compile(r"(^|/)teleop up .*--operator-web"),
     "a networked run with a person: tests/test_person_rt.py::test_browser_page_drives_"
     "the_master_and_the_slave_follows runs teleop up --operator-web on paper-sim and "
     "drives the page from a headless Chromium"),
    (re.compile(r"(^|/)teleop sweep .*--executor dask"),
     "a Dask cluster (about 10 s to start): tests/test_sweep_cluster.py::test_dask_local_"
     "cluster_gives_the_same_metrics_bit_for_bit runs teleop sweep --seeds 5 on a local "
     "Dask cluster of two workers"),
    (re.compile(r"(^|/)teleop up "),
     "a 15 s networked run: tests/test_realtime.py::test_up_paper_short_with_malformed_"
     "injection runs teleop up on paper-sim (7 s) and checks its summary and output"),
    (re.compile(r"-m pytest"), "the suite itself"),
)


def shown_commands() -> list[tuple[str, str]]:
    """(page, command) of every command line in a ```bash block of the README and of
    docs/getting-started.md (``a && b`` as two)."""
    out = []
    for page in (README, DOCS / "getting-started.md"):
        for block in re.findall(r"```bash\n(.*?)```", page.read_text(), flags=re.DOTALL):
            for line in block.splitlines():
                line = line.split(" # ")[0].strip()
                out += [(page.name, part.strip()) for part in line.split("&&") if part.strip()]
    return out


def _where_else(command: str) -> str | None:
    return next((why for rx, why in RUN_ELSEWHERE if rx.search(command)), None)


def test_every_shown_command_is_run_here_or_marked_with_where_it_runs(tmp_path: Path) -> None:
    commands = shown_commands()
    assert len(commands) >= 8
    local = [c for _, c in commands if _where_else(c) is None]
    assert all(c.startswith("teleop ") for c in local), local
    runs = [c for c in local if "logs/<run>" not in c]
    later = [c for c in local if "logs/<run>" in c]
    # the commands run in a scratch folder: the tree on the path by its absolute name (a
    # relative PYTHONPATH would name nothing from there)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [str(Path(p).resolve()) for p in
                       os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    procs = {c: subprocess.Popen([sys.executable, "-m", "common.cli", *shlex.split(c)[1:]],
                                 cwd=tmp_path, stdout=subprocess.PIPE, env=env,
                                 stderr=subprocess.PIPE, text=True) for c in runs}
    outputs = {}
    for command, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, (command, err[-2000:])
        assert BANNER not in out + err, command
        outputs[command] = out
    # the run folder teleop sim of paper-sim made (the other runs are named otherwise)
    made = sorted(p for p in (tmp_path / "logs").iterdir()
                  if p.name.endswith("-paper-sim-proposed"))
    assert len(made) == 1
    for command in later:
        argv = shlex.split(command.replace("logs/<run>", str(made[0])))
        res = subprocess.run([sys.executable, "-m", "common.cli", *argv[1:]], cwd=tmp_path,
                             capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 0, (command, res.stderr[-2000:])
        assert BANNER not in res.stdout + res.stderr
    assert (made[0] / "fig7_panels.png").stat().st_size > 0
    # the summary the getting-started page shows is what teleop sim prints, line by line
    page = (DOCS / "getting-started.md").read_text()
    shown = re.search(r"```text\n(run VALID.*?)```", page, flags=re.DOTALL)
    assert shown is not None
    sim = outputs["teleop sim --scenario paper-sim --predictor proposed"]
    printed = sim.splitlines()
    start = printed.index("run VALID")
    assert printed[start:start + len(shown.group(1).splitlines())] == \
        shown.group(1).splitlines()
    assert len(printed) - start <= 25
    metrics = json.loads((made[0] / "metrics.json").read_text())
    assert metrics["pos_sync_err_max"] == pytest.approx(0.0485, abs=5e-5)  # the paper's run
    for command, out in outputs.items():
        if command.startswith("teleop sim"):
            assert "run VALID" in out.splitlines(), command
    # clocks 250 ms apart: synchronized, every measured delay is within a tick (1 ms) of
    # the truth, where the unsynchronized pair would be 250 ms off (docs/clocks.md)
    clocks = json.loads((tmp_path / "logs" / "clocks" / "metrics.json").read_text())
    for direction in ("m2s", "s2m"):
        err = clocks["delay_meas_err"][direction]
        assert err["n"] > 0 and err["max"] < 1e-3, (direction, err)


def test_commands_run_elsewhere_name_a_place_that_exists() -> None:
    skipped = [c for _, c in shown_commands() if _where_else(c)]
    assert any("pip install" in c for c in skipped)  # the set-up commands are shown
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install" in ci and "-m pytest" in ci
    assert "apt-get install" in ci and "chromium" in ci
    # the test install the README and getting started show is the one CI makes: the same
    # extras, so that the suite a reader runs is the suite CI runs
    installs = {re.search(r"-e '(\.\[[a-z,]+\])'", c).group(1) for _, c in shown_commands()
                if re.search(r"pip install -e '\.\[", c)}
    ci_install = re.search(r"pip install (?:--quiet )?-e '(\.\[[a-z,]+\])'", ci)
    assert ci_install is not None
    assert installs == {ci_install.group(1)}, (installs, ci_install.group(1))
    for path, test in (("test_realtime.py", "test_up_paper_short_with_malformed_injection"),
                       ("test_person_rt.py",
                        "test_browser_page_drives_the_master_and_the_slave_follows"),
                       ("test_sweep_cluster.py",
                        "test_dask_local_cluster_gives_the_same_metrics_bit_for_bit")):
        assert f"def {test}(" in (ROOT / "tests" / path).read_text(), (path, test)
    # every reason names a place that exists: a test file of the suite, or .ci/run
    for _, why in RUN_ELSEWHERE:
        for name in re.findall(r"tests/(test_[a-z_]+\.py)", why):
            assert (ROOT / "tests" / name).exists(), why
