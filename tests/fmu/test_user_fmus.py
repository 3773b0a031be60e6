"""FMUs the project's own FMU code did not make, mapped as a user maps them: a hand-written C
robot with other conventions (wheel speeds in deg/s, the axle midpoint's pose in degrees, no
velocity outputs, its own integrator), FMU paths relative to the scenario file, `formation
check` opening every FMU, `formation fmu inspect`."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation import run_inprocess
from plant import Trace
from primitives import ScenarioError
from scenarios import load_scenario

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[2]


def _readme_robot() -> dict[str, Any]:
    """The robot of the README's FMU example (its one TOML block): the mapping tested here."""
    (block,) = re.findall(r"```toml\n(.*?)```", (ROOT / "README.md").read_text(), re.DOTALL)
    robot: dict[str, Any] = tomllib.loads(block)["robots"][0]
    return robot


def _inline(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_inline(v)}" for k, v in value.items()) + "}"
    return json.dumps(value)


MAP = _inline(_readme_robot()["fmu_map"])


@pytest.fixture(scope="module")
def diffdrive(diffdrive_fmu: Path) -> Path:
    return diffdrive_fmu


def mapped(fmu: Path, robots: tuple[str, ...] = ("r1", "r2", "r3", "r4", "r5", "r6")) -> list[str]:
    sets = []
    for r in robots:
        sets += [
            f'robots.{r}.backend="fmu"',
            f'robots.{r}.fmu="{fmu}"',
            f"robots.{r}.fmu_map={MAP}",
            f"robots.{r}.wheel_radius_m={_readme_robot()['wheel_radius_m']}",
            f"robots.{r}.half_axle_m={_readme_robot()['half_axle_m']}",
        ]
    return sets


def test_the_hand_written_fmu_is_valid(diffdrive: Path) -> None:
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(diffdrive)) == []


def test_a_robot_of_other_conventions_follows_the_native_one(
    diffdrive: Path, tmp_path: Path
) -> None:
    """Chapter 3, every robot the hand-written FMU, against the native robot integrated finely
    (RK4, 20 steps a tick): the trace agrees within the global error of the FMU's integrator,
    Heun's method at 1 ms, which is about 40 h^2 m here (4e-5 m; 4e-7 at 0.1 ms: it is the
    integrator's, not the mapping's; the controllers turn at up to 63 rad/s). v, w are the
    commanded ones (the FMU has no velocity outputs), as the manifest says."""
    base = ["time.duration_s=10"]
    native = run_inprocess(
        load_scenario("ch3_consensus", [*base, "time.substeps=20"]), tmp_path / "native"
    )
    user = run_inprocess(load_scenario("ch3_consensus", base + mapped(diffdrive)), tmp_path / "fmu")
    assert native.ok and user.ok, user.error
    a, b = Trace.load(native.run_dir), Trace.load(user.run_dir)
    assert a.state.shape == b.state.shape
    assert np.abs(a.state[:, :, :3] - b.state[:, :, :3]).max() < 1e-4
    assert np.abs(a.state[:, :, 3:5] - b.state[:, :, 3:5]).max() < 5e-3
    assert user.manifest["fmus"]["r1"]["velocities"] == "commanded"
    assert user.manifest["fmus"]["r1"]["file"] == str(diffdrive)


def test_torque_inputs_without_velocity_outputs_measure_the_pose_s_velocity(
    tmp_path: Path,
) -> None:
    """A dynamic robot through the builtin FMU with its v, w outputs left out: the plant measures
    the axle midpoint's velocity over each tick (chapter 4 runs on it, close to the native)."""
    from plant.fmu.builtin import builtin_fmu

    fmu = shutil.copy(builtin_fmu("dynamic"), tmp_path / "dyn.fmu")
    fmu_map = (
        '{inputs = {tau_R = "tau_r", tau_L = "tau_l"}, outputs = {x = "x", y = "y", theta = '
        '"theta"}, initial = {x = "x0", y = "y0", theta = "theta0", v = "v0", w = "w0"}, '
        'parameters = {d_m = "d", mass_kg = "m", inertia_kgm2 = "I0", wheel_radius_m = "r", '
        'half_axle_m = "R"}, substeps = "substeps"}'
    )
    sets = ["time.duration_s=5", 'robots.r1.backend="fmu"', f'robots.r1.fmu="{fmu}"']
    sets.append(f"robots.r1.fmu_map={fmu_map}")
    r = run_inprocess(load_scenario("ch4_adaptive", sets), tmp_path / "run")
    native = run_inprocess(load_scenario("ch4_adaptive", sets[:1]), tmp_path / "native")
    assert r.ok, r.error
    assert r.manifest["fmus"]["r1"]["velocities"] == "from the pose over each tick"
    a, b = Trace.load(native.run_dir), Trace.load(r.run_dir)
    i = a.column("r1")
    # a one-tick finite difference of a smooth motion: within a few percent of the true v
    assert np.abs(a.state[50:, i, 3] - b.state[50:, i, 3]).max() < 0.05
    assert np.abs(a.state[:, i, :2] - b.state[:, i, :2]).max() < 0.05


def test_fmu_paths_are_relative_to_the_scenario_file(diffdrive: Path, tmp_path: Path) -> None:
    (tmp_path / "models").mkdir()
    shutil.copy(diffdrive, tmp_path / "models" / "robot.fmu")
    text = (ROOT / "scenarios" / "ch3_consensus.toml").read_text()
    (tmp_path / "mine.toml").write_text(text)
    s = load_scenario(tmp_path / "mine.toml", mapped(Path("models/robot.fmu"), ("r2",)))
    assert s.robot("r2").fmu == str(tmp_path / "models" / "robot.fmu")


def formation(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "formation", *args], capture_output=True, text=True, cwd=cwd
    )


def test_check_opens_every_fmu_and_reports_every_problem(diffdrive: Path, tmp_path: Path) -> None:
    bad = MAP.replace('"PSI"', '"psi"').replace('omega_L = "omegaLeft"', 'omega_L = "X"')
    bad = bad.replace('wheel_radius_m = "wheelRadius", ', "")
    sets = ["--set", 'robots.r1.backend="fmu"', "--set", f'robots.r1.fmu="{tmp_path}/none.fmu"']
    sets += ["--set", 'robots.r2.backend="fmu"', "--set", f'robots.r2.fmu="{diffdrive}"']
    sets += ["--set", f"robots.r2.fmu_map={bad}", "--set", "robots.r2.half_axle_m=0.2"]
    out = formation("check", "ch3_consensus", *sets)
    assert out.returncode == 2
    assert "robots.r1.fmu: no such file" in out.stderr
    assert "robots.r2.fmu_map.outputs.theta: diffdrive.fmu has no variable 'psi'" in out.stderr
    assert "robots.r2.fmu_map.inputs.omega_L: 'X' has causality 'output', not input" in out.stderr
    assert "robots.r2.wheel_radius_m: wheel-speed inputs need the robot's wheel_radius_m" in (
        out.stderr
    )


def test_what_a_mapping_gets_wrong_without_its_fmu_is_found_with_the_scenario(
    tmp_path: Path,
) -> None:
    """A mapping's keys, roles, units and values are checked as the scenario is read, every
    problem at once, each under its key."""
    fmu_map = (
        '{inputs = {v = "a", omega = "b"}, outputs = {x = "X", v = "V"}, pose = "middle", '
        'units = {X = "furlong"}, set = {flag = "yes"}, parameters = {wheel_radius_m = "r"}, '
        'colour = "red"}'
    )
    sets = ['robots.r1.backend="fmu"', 'robots.r1.fmu="x.fmu"', f"robots.r1.fmu_map={fmu_map}"]
    with pytest.raises(ScenarioError) as info:
        load_scenario("ch3_consensus", sets)
    joined = "\n".join(info.value.problems)
    for expected in (
        "robots.r1.fmu_map.inputs: got v, omega: map one of",
        "robots.r1.fmu_map.outputs.w: map both v and w, or neither",
        "robots.r1.fmu_map.pose: 'middle' is not one of 'front', 'axle'",
        "robots.r1.fmu_map.units.X: unknown unit 'furlong' (known: rad, deg",
        "robots.r1.fmu_map.set.flag: must be true, false or a finite number (got 'yes')",
        "robots.r1.fmu_map.parameters.wheel_radius_m: the robot has no wheel_radius_m: give it",
        "robots.r1.fmu_map.colour: unknown key",
    ):
        assert expected in joined, joined


def test_check_lists_the_fmu_s_parameters_nothing_maps(diffdrive: Path) -> None:
    sets = [x for s in mapped(diffdrive, ("r3",)) for x in ("--set", s)]
    out = formation("check", "ch3_consensus", *sets)
    assert out.returncode == 0, out.stderr
    assert "robot r3: parameters of its FMU nothing maps (they keep these): dtInternal = 0.001" in (
        out.stdout
    )


def test_an_fmu_starting_elsewhere_than_the_scenario_is_refused(
    diffdrive: Path, tmp_path: Path
) -> None:
    no_initial = MAP.replace('initial = {x = "X_start", y = "Y_start", theta = "PSI_start"}, ', "")
    sets = mapped(diffdrive, ("r1",))
    sets[2] = f"robots.r1.fmu_map={no_initial}"
    with pytest.raises(ScenarioError) as info:
        run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=1", *sets]), tmp_path / "r")
    assert "robots.r1.fmu_map.initial: not mapped, and diffdrive.fmu starts at (0.2, 0, 0)" in str(
        info.value
    )
    out = formation("check", "ch3_consensus", *[x for o in sets for x in ("--set", o)])
    assert out.returncode == 2  # found before any run
    assert "robots.r1.fmu_map.initial: not mapped, and diffdrive.fmu starts at" in out.stderr


def test_inspect_prints_the_variables_and_a_mapping_that_works(
    diffdrive: Path, tmp_path: Path
) -> None:
    out = formation("fmu", "inspect", str(diffdrive))
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split()[1:] for line in out.stdout.splitlines() if line.strip()}
    assert rows["omegaRight"][:4] == ["input", "continuous", "Real", "deg/s"]
    assert rows["PSI"][:4] == ["output", "continuous", "Real", "deg"]
    suggested = out.stdout.split("[robots.fmu_map]\n", 1)[1]
    assert 'inputs = { omega_R = "omegaRight", omega_L = "omegaLeft" }' in suggested
    assert 'outputs = { x = "X", y = "Y", theta = "PSI" }' in suggested
    assert 'initial = { x = "X_start", y = "Y_start", theta = "PSI_start" }' in suggested
    assert "# units declared by the FMU (read from it): omegaRight deg/s, omegaLeft deg/s" in (
        suggested
    )
    missing = formation("fmu", "inspect", str(tmp_path / "nope.fmu"))
    assert missing.returncode == 2 and "no such file" in missing.stderr


def test_an_fmu_exported_by_pythonfmu_runs_through_the_same_mapping(tmp_path: Path) -> None:
    """A robot a user writes as a Python class and exports with PythonFMU (a third-party
    exporter, its own C++ wrapper around an embedded interpreter; tests/fixtures/pythonfmu):
    `formation fmu inspect`'s suggestion maps it as it is, and chapter 3 on it follows the
    native robot integrated finely within 1e-8 m (it integrates the arcs exactly: measured
    1.1e-10, the fine RK4's own error)."""
    exe = shutil.which("pythonfmu") or str(Path(sys.executable).parent / "pythonfmu")
    if not Path(exe).exists():
        pytest.skip("pythonfmu is not installed (it is in the test extras)")
    src = ROOT / "tests" / "fixtures" / "pythonfmu" / "unicycle.py"
    built = subprocess.run(
        [exe, "build", "-f", str(src), "-d", str(tmp_path)], capture_output=True, text=True
    )
    assert built.returncode == 0, built.stdout + built.stderr
    fmu = tmp_path / "Unicycle.fmu"
    inspected = formation("fmu", "inspect", str(fmu))
    assert inspected.returncode == 0, inspected.stderr
    suggested = tomllib.loads(inspected.stdout.split("\n[robots.fmu_map]\n", 1)[1])
    assert suggested["inputs"] == {"v": "speed", "w": "turn_rate"}
    fmu_map = _inline({**suggested, "parameters": {"d_m": "offset"}})
    sets = ["time.duration_s=5"]
    for r in ("r1", "r2", "r3", "r4", "r5", "r6"):
        sets += [f'robots.{r}.backend="fmu"', f'robots.{r}.fmu="{fmu}"']
        sets += [f"robots.{r}.fmu_map={fmu_map}"]
    native = run_inprocess(
        load_scenario("ch3_consensus", ["time.duration_s=5", "time.substeps=20"]),
        tmp_path / "native",
    )
    user = run_inprocess(load_scenario("ch3_consensus", sets), tmp_path / "fmu")
    assert user.ok, user.error
    a, b = Trace.load(native.run_dir), Trace.load(user.run_dir)
    assert np.abs(a.state[:, :, :3] - b.state[:, :, :3]).max() < 1e-8
    assert user.manifest["fmus"]["r1"]["velocities"] == "commanded"
    checked = formation("check", "ch3_consensus", *[x for o in sets[1:4] for x in ("--set", o)])
    assert checked.returncode == 0, checked.stderr
    assert "robot r1: its FMU moves as its model does (3 test commands" in checked.stdout
