"""Shared fixtures: scenario runs over the in-memory bus, run directories, free ports."""

from __future__ import annotations

import socket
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


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
