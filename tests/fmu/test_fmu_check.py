"""``formation check`` tries every FMU robot's mapping by how it moves: the working mappings of
every fixture pass, and each mistake the check names is found when a working FMU is mapped
wrongly in that way. During a run, an FMU that moves further than its command and model allow
stops it."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from maps import VW_MAP, WHEELS, WHEELS_MAP, fmu_robots

from formation import run_inprocess
from plant import Trace
from plant.fmu.builtin import builtin_fmu
from scenarios import load_scenario

pytestmark = pytest.mark.fmu


def check(*sets: str, scenario: str = "ch3_consensus") -> subprocess.CompletedProcess[str]:
    args = [x for s in sets for x in ("--set", s)]
    return subprocess.run(
        [sys.executable, "-m", "formation", "check", scenario, *args],
        capture_output=True,
        text=True,
        timeout=180,
    )


def test_the_working_mappings_of_every_fixture_pass(
    unitbot: Callable[..., Path], diffdrive_fmu: Path
) -> None:
    readme = {
        "inputs": {"omega_R": "omegaRight", "omega_L": "omegaLeft"},
        "outputs": {"x": "X", "y": "Y", "theta": "PSI"},
        "initial": {"x": "X_start", "y": "Y_start", "theta": "PSI_start"},
        "parameters": {"wheel_radius_m": "wheelRadius", "half_axle_m": "halfTrack"},
        "pose": "axle",
        "angles": "deg",
    }
    sets = [
        'robots.r1.backend="fmu"',
        'robots.r2.backend="fmu"',
        'robots.r2.fmu="builtin:kinematic-fmi3"',
        *fmu_robots(unitbot(wheels=True), WHEELS_MAP, ("r3",), **WHEELS),
        *fmu_robots(unitbot(declared=False), {**VW_MAP, "angles": "deg"}, ("r4",)),
        *fmu_robots(unitbot(), VW_MAP, ("r5",)),
        *fmu_robots(diffdrive_fmu, readme, ("r6",), wheel_radius_m=0.08, half_axle_m=0.2),
    ]
    out = check(*sets)
    assert out.returncode == 0, out.stderr
    for r in ("r1", "r2", "r3", "r4", "r5", "r6"):
        assert f"robot {r}: its FMU moves as its model does (3 test commands" in out.stdout, r
    dynamic = check('robot.backend="fmu"', scenario="ch4_adaptive")
    assert dynamic.returncode == 0, dynamic.stderr
    assert "robot r1: its FMU moves as its model does (2 test commands" in dynamic.stdout
    single = check('robot.backend="fmu"', scenario="ring6_consensus")
    assert single.returncode == 0, single.stderr
    assert "its FMU moves as its model does" in single.stdout


def diagnosis(out: subprocess.CompletedProcess[str], robot: str = "r1") -> str:
    assert out.returncode == 2, out.stdout
    lines = [ln for ln in out.stderr.splitlines() if ln.strip().startswith(f"- robots.{robot}.")]
    assert lines, out.stderr
    return "\n".join(lines)


def test_an_angle_in_the_wrong_unit(unitbot: Callable[..., Path]) -> None:
    undeclared = unitbot(declared=False)
    every = diagnosis(check(*fmu_robots(undeclared, VW_MAP, ("r1",))))
    assert (
        "likely an angle in the wrong unit: every angle and angular speed it exchanges is in "
        in (every)
    )
    assert (
        'deg, deg/s for the FMU, not rad, rad/s as mapped (units = { w = "deg/s", heading = "deg"'
        in (every)
    )
    assert "the FMU moved" in every and "the model moved" in every  # (both figures)
    heading_only = {**VW_MAP, "units": {"w": "deg/s"}}
    heading = diagnosis(check(*fmu_robots(undeclared, heading_only, ("r1",))))
    assert "its heading (heading, heading0) is in deg for the FMU, not rad as mapped" in heading
    turn_only = {**VW_MAP, "units": {"heading": "deg", "heading0": "deg"}}
    turn = diagnosis(check(*fmu_robots(undeclared, turn_only, ("r1",))))
    assert "its turn input (w) is in deg/s for the FMU, not rad/s as mapped" in turn
    # the shorthand where the FMU's turn rate is in rad/s (its heading in degrees)
    mixed = diagnosis(
        check(
            *fmu_robots(unitbot(declared=False, w_rad=True), {**VW_MAP, "angles": "deg"}, ("r1",))
        )
    )
    assert "its turn input (w) is in rad/s for the FMU, not deg/s as mapped" in mixed


def test_wheels_or_inputs_swapped_and_the_turn_reversed(unitbot: Callable[..., Path]) -> None:
    swapped_wheels = {**WHEELS_MAP, "inputs": {"omega_R": "wheelLeft", "omega_L": "wheelRight"}}
    got = diagnosis(check(*fmu_robots(unitbot(wheels=True), swapped_wheels, ("r1",), **WHEELS)))
    assert (
        "likely the wheels swapped (or the turn's sign reversed): map omega_R to wheelRight" in got
    )
    # (declared units would refuse v, w swapped by their units: here they declare none)
    swapped = {
        **VW_MAP,
        "inputs": {"v": "w", "w": "v"},
        "units": {"heading": "deg", "heading0": "deg"},
    }
    got = diagnosis(check(*fmu_robots(unitbot(declared=False, w_rad=True), swapped, ("r1",))))
    assert "likely the inputs swapped: w, v take (w, v), not (v, w)" in got
    clockwise = {**VW_MAP, "set": {"clockwise": True}}
    got = diagnosis(check(*fmu_robots(unitbot(), clockwise, ("r1",))))
    assert "likely the turn's sign reversed: w turns right for a positive value" in got
    torques = [
        'robots.r1.backend="fmu"',
        'robots.r1.fmu_map={inputs = {tau_R = "tau_l", tau_L = "tau_r"}}',
    ]
    got = diagnosis(check(*torques, scenario="ch4_adaptive"))
    assert "likely the wheels swapped (or the turn's sign reversed)" in got


def test_a_wheel_radius_or_half_axle_off(unitbot: Callable[..., Path], tmp_path: Path) -> None:
    fmu = unitbot(wheels=True)  # its own radius 10 cm and half track 250 mm, where not mapped
    no_radius = {**WHEELS_MAP, "parameters": {"half_axle_m": "halfTrack"}}
    got = diagnosis(check(*fmu_robots(fmu, no_radius, ("r1",), **WHEELS)))
    assert "likely a wheel radius off: the FMU's is 0.1 m, the robot's wheel_radius_m 0.08 m" in got
    no_axle = {**WHEELS_MAP, "parameters": {"wheel_radius_m": "wheelRadius"}}
    got = diagnosis(check(*fmu_robots(fmu, no_axle, ("r1",), **WHEELS)))
    assert "likely a half axle off: the FMU's is 0.25 m, the robot's half_axle_m 0.2 m" in got
    # torques: the project's dynamic FMU, as a user's, keeps its own radius (0.05 m) unmapped
    # where the robot's is 0.04 m
    dyn = shutil.copy(builtin_fmu("dynamic"), tmp_path / "dyn.fmu")
    dynamic_map = {
        "inputs": {"tau_R": "tau_r", "tau_L": "tau_l"},
        "outputs": {"x": "x", "y": "y", "theta": "theta", "v": "v", "w": "w"},
        "initial": {"x": "x0", "y": "y0", "theta": "theta0", "v": "v0", "w": "w0"},
        "parameters": {"d_m": "d", "mass_kg": "m", "inertia_kgm2": "I0", "half_axle_m": "R"},
    }
    dynamic = fmu_robots(dyn, dynamic_map, ("r1",), wheel_radius_m=0.04)
    got = diagnosis(check(*dynamic, scenario="ch4_adaptive"))
    assert (
        "likely a wheel radius off: the FMU's is 0.05 m, the robot's wheel_radius_m 0.04 m" in got
    )


def test_the_axle_midpoint_and_the_front_point_taken_for_each_other(
    unitbot: Callable[..., Path],
) -> None:
    front = {k: v for k, v in WHEELS_MAP.items() if k != "pose"}
    got = diagnosis(check(*fmu_robots(unitbot(wheels=True), front, ("r1",), **WHEELS)))
    said = "likely the axle midpoint taken for the front point: its x, y are the axle midpoint's"
    assert f'{said} (pose = "axle")' in got
    axle = {**VW_MAP, "pose": "axle"}
    got = diagnosis(check(*fmu_robots(unitbot(), axle, ("r1",))))
    said = "likely the front point taken for the axle midpoint: its x, y are the front point's"
    assert f'{said} (pose = "front")' in got


def test_a_start_pose_not_applied(unitbot: Callable[..., Path]) -> None:
    elsewhere = {**VW_MAP, "initial": {"x": "spare", "y": "spare", "theta": "spare"}}
    got = diagnosis(check(*fmu_robots(unitbot(), elsewhere, ("r1",))))
    said = "robots.r1.fmu_map.initial: the start pose is not applied: unitbot_vw_declared.fmu"
    assert f"{said} starts at" in got


def test_a_run_stops_where_an_fmu_moves_further_than_its_model_allows(
    unitbot: Callable[..., Path], tmp_path: Path
) -> None:
    """The shorthand where the FMU's turn rate is in rad/s (its heading in degrees, declaring
    nothing): the robot turns 57 times the commanded angle; the run stops at once, naming the
    robot, the tick and both figures, with the trace and manifest kept (it ran on to 6.8e247
    m/s and ended "ok" before)."""
    fmu = unitbot(declared=False, w_rad=True)
    sets = ["time.duration_s=10", *fmu_robots(fmu, {**VW_MAP, "angles": "deg"}, ("r3",))]
    r = run_inprocess(load_scenario("ch3_consensus", sets), tmp_path / "r")
    assert r.status == "aborted"
    assert r.error is not None
    assert re.search(
        r"robot r3: FMU unitbot_vw_wrad_undeclared\.fmu (moved [0-9.]+ m|turned [0-9.]+ rad) in "
        r"tick 0 \(0\.01 s\), at most [0-9.]+ (m|rad) by its command and model",
        r.error,
    ), r.error
    trace = Trace.load(r.run_dir)
    assert len(trace.t) == 1 and trace.end is not None and trace.end["status"] == "aborted"
    assert r.manifest["status"] == "aborted"


def test_the_check_of_a_robot_that_moves_otherwise_is_a_note(tmp_path: Path) -> None:
    """An FMU that models more than the scenario's model (here: the builtin kinematic robot
    given another front-point offset, d, than the robot's) moves otherwise for no known mistake:
    the check says so and does not refuse it."""
    out = check('robots.r1.backend="fmu"', "robots.r1.fmu_map={set = {d = 0.35}}")
    assert out.returncode == 0, out.stderr
    assert "robot r1: its FMU moves otherwise than its model (" in out.stdout
    assert "no known mapping mistake explains it" in out.stdout
