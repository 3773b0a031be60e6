"""A law of the user's, outside the project's packages (examples/my_laws.py, found beside the
scenario that names it): `formation check` passes it through the conformance checker, and it
runs in-process and as processes with the same trace, bit for bit."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation import run_inprocess, run_processes
from plant import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture
def example(tmp_path: Path) -> Path:
    """The example's scenario and its law module, copied where nothing else is importable."""
    for name in ("integral_consensus.toml", "my_laws.py"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    return tmp_path / "integral_consensus.toml"


def test_the_example_law_runs_the_same_in_every_layout(example: Path, tmp_path: Path) -> None:
    s = load_scenario(example, ["time.duration_s=6"])
    assert s.robot("r1").controller.law == "my_laws:IntegralConsensus"
    i = run_inprocess(s, tmp_path / "i")
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert i.ok and p.ok, p.error
    assert (tmp_path / "p" / "trace.msgpack").read_bytes() == (
        tmp_path / "i" / "trace.msgpack"
    ).read_bytes()
    # its memory is in the trace: the integral z grows from zero, and the law is not law 3.A
    t = Trace.load(tmp_path / "i")
    z = t.telemetry["z_x"][:, t.column("r2")]
    assert z[0] == 0.0 and np.abs(z[-1]) > 0
    base = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=6"]), tmp_path / "a")
    assert (tmp_path / "a" / "trace.msgpack").read_bytes() != (
        tmp_path / "i" / "trace.msgpack"
    ).read_bytes()
    assert base.ok


def test_check_runs_the_conformance_checker_on_it(example: Path, tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "formation", "check", str(example)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    # the same law changing itself as it runs (its gain), instead of returning a new state
    law = (example.parent / "my_laws.py").read_text()
    careless = law.replace(
        "        new_state = (zx + self.dt_s * sx, zy + self.dt_s * sy)",
        "        object.__setattr__(self, 'alpha', self.alpha * 1.01)\n"
        "        new_state = (zx + self.dt_s * sx, zy + self.dt_s * sy)",
    )
    assert careless != law
    (example.parent / "my_laws.py").write_text(careless)
    out = subprocess.run(
        [sys.executable, "-m", "formation", "check", str(example)], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert "robots.r1.controller (my_laws:IntegralConsensus): update is not deterministic" in (
        out.stderr
    )
