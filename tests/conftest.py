"""Shared fixtures: scenario runs over the in-memory bus into per-test run directories."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from formation.launch import RunResult, run_inprocess
from plant.trace import Trace
from scenarios import load_scenario


@pytest.fixture
def run_scenario(tmp_path: Path) -> Callable[..., tuple[RunResult, Trace]]:
    """Run a shipped scenario in process with overrides; return the result and its trace."""
    counter = iter(range(1000))

    def run(name: str, overrides: Sequence[str] = ()) -> tuple[RunResult, Trace]:
        scenario = load_scenario(name, overrides)
        out = tmp_path / f"run{next(counter)}"
        result = run_inprocess(scenario, out)
        assert result.ok, result.error
        return result, Trace.load(out)

    return run
