"""The README's examples work as written: its Python runs, its TOML is a robot the loader takes."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from scenarios import build_scenario, scenario_path

ROOT = Path(__file__).resolve().parents[2]

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, re.DOTALL)


def test_the_python_example_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (example,) = blocks("python")
    monkeypatch.chdir(tmp_path)  # (its run directory goes under ./runs)
    exec(compile(example, "README.md", "exec"), {})  # noqa: S102 - the README's own example
    printed = capsys.readouterr().out
    assert "['r1', 'r2', 'r3', 'r4', 'r5', 'r6'] (501, 6, 5)" in printed
    assert any(tmp_path.glob("runs/ch3_consensus-*/trace.msgpack"))


def test_the_fmu_robot_example_is_the_fixture_s_mapping() -> None:
    """The README's FMU example loads (tests/fmu/test_user_fmus.py runs the hand-written FMU of
    tests/fixtures/diffdrive with its mapping)."""
    (example,) = blocks("toml")
    robot = tomllib.loads(example)["robots"][0]
    raw = tomllib.loads(scenario_path("ch3_consensus").read_text())
    raw["robots"] = [robot if r["id"] == robot["id"] else r for r in raw["robots"]]
    spec = build_scenario(raw, "README.md").robot("r1")
    assert spec.backend == "fmu" and spec.fmu == str(ROOT / "models" / "diffdrive.fmu")
    assert spec.fmu_map is not None and spec.fmu_map["pose"] == "axle"
    assert spec.params["wheel_radius_m"] == 0.08 and spec.params["half_axle_m"] == 0.2
