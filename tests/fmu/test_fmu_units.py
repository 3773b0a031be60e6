"""Robot FMUs in their own units and types (tests/fixtures/unitbot: C of its own; wheel speeds in
rpm, a pose in cm and degrees, a half track in mm; or v in m/s, w in deg/s, the heading in
degrees): units declared in the model description (FMI 2 UnitDefinitions, base-unit factors as
a Modelica tool rounds them) or given per variable, Integer and Boolean parameters, and every
equivalent mapping of one FMU giving one trace."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from maps import VW_MAP, WHEELS, WHEELS_MAP, WHEELS_UNITS, fmu_robots, ticks

from formation import run_inprocess
from plant import Trace
from primitives import ScenarioError
from scenarios import load_scenario

pytestmark = pytest.mark.fmu


def test_units_declared_in_the_model_description_are_read(
    unitbot: Callable[..., Path], tmp_path: Path
) -> None:
    """Chapter 3 with every robot a wheeled FMU whose variables mix rpm, cm, mm and degrees,
    declared through UnitDefinitions: within the integrators' error of native robots integrated
    finely (the FMU's RK4 runs on the axle midpoint, at time.substeps steps a tick: 1.7e-8 m over
    10 s at 4 steps, 4.4e-6 at 1 and 5.9e-11 at 16, falling as h^4)."""
    base = ["time.duration_s=10", "time.substeps=4"]
    native = run_inprocess(
        load_scenario("ch3_consensus", ["time.duration_s=10", "time.substeps=40"]),
        tmp_path / "native",
    )
    fmu = unitbot(wheels=True, declared=True)
    r = run_inprocess(
        load_scenario("ch3_consensus", base + fmu_robots(fmu, WHEELS_MAP, **WHEELS)),
        tmp_path / "fmu",
    )
    assert native.ok and r.ok, r.error
    a, b = Trace.load(native.run_dir), Trace.load(r.run_dir)
    assert np.abs(a.state[:, :, :3] - b.state[:, :, :3]).max() < 1e-7


def test_an_fmu_that_declares_no_units_is_mapped_per_variable(
    unitbot: Callable[..., Path], tmp_path: Path
) -> None:
    """The same robot, its model description without units, mapped with ``units`` per variable:
    the same ticks, byte for byte, as the one that declares them."""
    base = ["time.duration_s=3", "time.substeps=4"]
    declared = run_inprocess(
        load_scenario(
            "ch3_consensus", base + fmu_robots(unitbot(wheels=True), WHEELS_MAP, **WHEELS)
        ),
        tmp_path / "declared",
    )
    given = {**WHEELS_MAP, "units": WHEELS_UNITS}
    undeclared = unitbot(wheels=True, declared=False)
    r = run_inprocess(
        load_scenario("ch3_consensus", base + fmu_robots(undeclared, given, **WHEELS)),
        tmp_path / "given",
    )
    assert declared.ok and r.ok, r.error
    assert ticks(declared.run_dir) == ticks(r.run_dir)


def test_one_fmu_mapped_every_equivalent_way_gives_one_trace(
    unitbot: Callable[..., Path], tmp_path: Path
) -> None:
    """u1, u2 or v, w; a unit declared, given per variable, or by the shorthand: one trace."""
    declared, undeclared = unitbot(declared=True), unitbot(declared=False)
    as_u = {**VW_MAP, "inputs": {"u1": "v", "u2": "w"}}
    per_variable = {"w": "deg/s", "heading": "deg", "heading0": "deg"}
    ways = {
        "declared, v w": (declared, VW_MAP),
        "declared, u1 u2": (declared, as_u),
        "per variable": (undeclared, {**VW_MAP, "units": per_variable}),
        "shorthand": (undeclared, {**VW_MAP, "angles": "deg"}),
        "shorthand, u1 u2": (undeclared, {**as_u, "angles": "deg"}),
    }
    runs = {}
    for name, (fmu, m) in ways.items():
        sets = ["time.duration_s=3", "time.substeps=2", *fmu_robots(fmu, m)]
        r = run_inprocess(load_scenario("ch3_consensus", sets), tmp_path / name.replace(" ", "_"))
        assert r.ok, f"{name}: {r.error}"
        runs[name] = ticks(r.run_dir)
    first = runs.pop("declared, v w")
    assert len(first) > 30_000
    for name, got in runs.items():
        assert got == first, name


def test_an_integer_substep_parameter_maps_and_runs(
    unitbot: Callable[..., Path], tmp_path: Path
) -> None:
    """``substeps`` mapped to an FMI Integer: set with fmi2SetInteger, it changes the FMU's
    integration (1 against 8 steps a tick), and the run is refused where a whole number is not
    what an integer parameter is given."""
    fmu = unitbot()
    sets = fmu_robots(fmu, VW_MAP, ("r1",))
    one = run_inprocess(
        load_scenario("ch3_consensus", ["time.duration_s=2", "time.substeps=1", *sets]),
        tmp_path / "one",
    )
    eight = run_inprocess(
        load_scenario("ch3_consensus", ["time.duration_s=2", "time.substeps=8", *sets]),
        tmp_path / "eight",
    )
    assert one.ok and eight.ok, (one.error, eight.error)
    a, b = Trace.load(one.run_dir), Trace.load(eight.run_dir)
    i = a.column("r1")
    assert 0 < np.abs(a.state[:, i, :3] - b.state[:, i, :3]).max() < 1e-3
    wrong = {**VW_MAP, "set": {"nSteps": 2.5, "clockwise": 3}, "parameters": {"d_m": "faultKind"}}
    with pytest.raises(ScenarioError) as info:
        run_inprocess(
            load_scenario("ch3_consensus", fmu_robots(fmu, wrong, ("r1",))), tmp_path / "no"
        )
    problems = "\n".join(info.value.problems)
    assert (
        "robots.r1.fmu_map.set.nSteps: 'nSteps' is Integer: 2.5 is not a whole number" in problems
    )
    assert (
        "robots.r1.fmu_map.set.clockwise: 'clockwise' is Boolean: 3 is neither true nor false"
        in (problems)
    )
    assert (
        "robots.r1.fmu_map.parameters.d_m: 'faultKind' is Integer: 0.2 is not a whole number"
        in (problems)
    )
    assert not (tmp_path / "no").exists()


def formation(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "formation", *args], capture_output=True, text=True, timeout=120
    )


def test_units_that_do_not_fit_are_errors_of_check_naming_robot_and_variable(
    unitbot: Callable[..., Path],
) -> None:
    """A length where an angle is mapped, an unknown unit, a unit given that contradicts the
    declared one, and the shorthand against a declared radian: each an error naming the robot
    and the variable, all at once."""
    declared, undeclared = unitbot(declared=True), unitbot(declared=False)
    sets = fmu_robots(undeclared, {**VW_MAP, "units": {"heading": "cm", "w": "deg/s"}}, ("r1",))
    sets += fmu_robots(declared, {**VW_MAP, "units": {"heading": "rad"}}, ("r2",))
    sets += fmu_robots(unitbot(w_rad=True), {**VW_MAP, "angles": "deg"}, ("r3",))
    sets += fmu_robots(undeclared, {**VW_MAP, "units": {"posX": "m", "nothing": "m"}}, ("r4",))
    out = formation("check", "ch3_consensus", *[x for s in sets for x in ("--set", s)])
    assert out.returncode == 2, out.stdout
    err = out.stderr
    assert (
        "robots.r1.fmu_map.units.heading: 'heading' is in 'cm' (given in units), a unit of "
        "length, but theta is an angle (rad)"
    ) in err
    assert (
        "robots.r2.fmu_map.units.heading: 'rad' contradicts the unit 'heading' declares in the "
        "FMU ('deg')"
    ) in err
    assert "robots.r3.fmu_map.angles: 'deg' contradicts the unit 'w' declares in the FMU" in err
    assert "robots.r4.fmu_map.units.nothing: 'nothing' is not a variable this mapping uses" in err
    unknown = fmu_robots(undeclared, {**VW_MAP, "units": {"heading": "gradian"}}, ("r1",))
    out = formation("check", "ch3_consensus", *[x for s in unknown for x in ("--set", s)])
    assert out.returncode == 2
    assert "robots.r1.fmu_map.units.heading: unknown unit 'gradian'" in out.stderr


def test_check_names_each_variable_s_unit_and_where_it_comes_from(
    unitbot: Callable[..., Path],
) -> None:
    sets = fmu_robots(unitbot(wheels=True), WHEELS_MAP, ("r1",), **WHEELS)
    sets += fmu_robots(unitbot(declared=False), {**VW_MAP, "angles": "deg"}, ("r2",))
    out = formation("check", "ch3_consensus", *[x for s in sets for x in ("--set", s)])
    assert out.returncode == 0, out.stderr
    assert (
        "robot r1: units of its FMU's variables: wheelRight rpm, wheelLeft rpm, posX cm, posY cm, "
        "heading deg, x0 cm, y0 cm, heading0 deg, wheelRadius cm, halfTrack mm (declared in the "
        "FMU)"
    ) in out.stdout
    assert 'w deg/s, heading deg, heading0 deg (angles = "deg")' in out.stdout


def test_fmi_3_units_are_read(tmp_path: Path) -> None:
    """The builtin FMI 3.0 robot declares its units (UnitDefinitions with base units): a unit
    given against them is refused, and the check names them."""
    sets = ['robots.r1.backend="fmu"', 'robots.r1.fmu="builtin:kinematic-fmi3"']
    out = formation("check", "ch3_consensus", *[x for s in sets for x in ("--set", s)])
    assert out.returncode == 0, out.stderr
    assert "theta rad" in out.stdout and "(declared in the FMU)" in out.stdout
    bad = [*sets, 'robots.r1.fmu_map={units = {theta = "deg"}}']
    out = formation("check", "ch3_consensus", *[x for s in bad for x in ("--set", s)])
    assert "robots.r1.fmu_map.units.theta: 'deg' contradicts the unit 'theta' declares" in (
        out.stderr
    )


def test_inspect_shows_units_and_suggests_them(unitbot: Callable[..., Path]) -> None:
    out = formation("fmu", "inspect", str(unitbot(wheels=True)))
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line for line in out.stdout.splitlines() if line.strip()}
    assert "rev/min" in rows["wheelRight"] and "cm" in rows["posX"] and "deg" in rows["heading"]
    assert "# units declared by the FMU (read from it): wheelRight rev/min, wheelLeft rev/min" in (
        out.stdout
    )
    plain = formation("fmu", "inspect", str(unitbot(wheels=True, declared=False)))
    assert "# units not declared by the FMU, guessed from names: check them" in plain.stdout
    assert 'units = { wheelRight = "rad/s", wheelLeft = "rad/s", posX = "m"' in plain.stdout
