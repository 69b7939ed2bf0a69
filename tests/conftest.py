"""Shared fixtures: lock-step runs of the paper scenario, computed once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.lockstep import run_lockstep
from common.run_data import load_run
from common.scenario import load_scenario


@pytest.fixture(scope="session")
def paper_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The paper-sim scenario run once with each predictor (MCAP logs on)."""
    sc = load_scenario("paper-sim")
    out = {}
    for predictor in ("proposed", "conventional", "none"):
        d = tmp_path_factory.mktemp(f"paper-{predictor}")
        run_lockstep(sc, predictor, d)
        out[predictor] = d
    return out


@pytest.fixture(scope="session")
def paper_data(paper_runs: dict[str, Path]):
    return {name: load_run(path) for name, path in paper_runs.items()}
