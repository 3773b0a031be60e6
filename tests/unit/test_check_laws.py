"""`formation check` runs the conformance checker on every robot's law."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

LAWS = Path(__file__).resolve().parents[1] / "fixtures" / "laws"


def test_check_names_a_law_that_is_not_deterministic() -> None:
    env = {**os.environ, "PYTHONPATH": f"{LAWS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "formation",
            "check",
            "ch3_consensus",
            "--set",
            'robots.r4.controller.law="careless_laws:Forgetful"',
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2, out.stdout + out.stderr
    assert (
        "robots.r4.controller (careless_laws:Forgetful): update is not deterministic for equal "
        "inputs" in out.stderr
    )
    assert "robots.r1" not in out.stderr  # the shipped laws pass


def test_check_passes_the_shipped_laws() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "formation", "check", "ch5_nn"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr


def test_check_finds_a_state_changed_in_place_at_a_later_update() -> None:
    """A law that makes its state at its first update (from None) and changes that same object
    at the next one passed a check of one update from the initial state."""
    env = {**os.environ, "PYTHONPATH": f"{LAWS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(
        [sys.executable, "-m", "formation", "check", "ch3_consensus"]
        + ["--set", 'robots.r2.controller.law="careless_laws:InPlace"'],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2, out.stdout + out.stderr
    assert (
        "robots.r2.controller (careless_laws:InPlace): update 2 changed in place the state "
        "update 1 returned (return a new state instead)" in out.stderr
    ), out.stderr
