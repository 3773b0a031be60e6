"""Robots as FMUs (FMI 2.0 co-simulation through fmpy): the project's own FMUs, built from C
source on first use, against the native plant; mixed fleets; bad FMUs."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from formation import run_inprocess
from plant import Trace
from plant.fmu.builtin import builtin_fmu
from primitives import ScenarioError
from scenarios import load_scenario

pytestmark = pytest.mark.fmu


def same(a: Trace, b: Trace) -> bool:
    return a.state.tobytes() == b.state.tobytes() and a.command.tobytes() == b.command.tobytes()


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_builtin_fmus_are_valid(model: str) -> None:
    from fmpy.validation import validate_fmu

    path = builtin_fmu(model)
    assert validate_fmu(str(path)) == []
    fmutool = shutil.which("fmutool") or str(Path(__import__("sys").executable).parent / "fmutool")
    out = subprocess.run(
        [fmutool, "-input", str(path), "-check"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    text = out.stdout + out.stderr
    assert "compliant with FMI-2.0" in text and "No semantic error" in text
    with zipfile.ZipFile(path) as z:
        assert "sources/robot.c" in z.namelist()  # reproducible from the shipped source


@pytest.mark.parametrize(
    ("scenario", "duration"), [("ch3_consensus", "10"), ("ch4_adaptive", "2"), ("ch5_robust", "1")]
)
def test_fmu_robots_give_the_native_trace_bit_for_bit(
    tmp_path: Path, scenario: str, duration: str
) -> None:
    over = [f"time.duration_s={duration}"]
    a = run_inprocess(load_scenario(scenario, over), tmp_path / "native")
    b = run_inprocess(load_scenario(scenario, [*over, 'robot.backend="fmu"']), tmp_path / "fmu")
    assert a.ok and b.ok, b.error
    assert same(Trace.load(a.run_dir), Trace.load(b.run_dir))


def test_mixed_fleet(tmp_path: Path) -> None:
    over = ["time.duration_s=5", 'robots.r1.backend="fmu"', 'robots.r4.backend="fmu"']
    b = run_inprocess(load_scenario("ch3_consensus", over), tmp_path / "mixed")
    a = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=5"]), tmp_path / "native")
    assert same(Trace.load(a.run_dir), Trace.load(b.run_dir))
    assert [r["backend"] for r in Trace.load(b.run_dir).scenario["robots"]] == [
        "fmu",
        "native",
        "native",
        "fmu",
        "native",
        "native",
    ]


@pytest.mark.parametrize(
    ("name", "duration"), [("ch3_consensus", "2"), ("ch2_five", "30.1"), ("ch4_adaptive", "0.5")]
)
def test_fmu_robots_in_the_processes_layout(tmp_path: Path, name: str, duration: str) -> None:
    from formation import run_processes

    s = load_scenario(name, [f"time.duration_s={duration}", 'robot.backend="fmu"'])
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    assert same(Trace.load(tmp_path / "p"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir))


def model_exchange_only(tmp_path: Path) -> Path:
    src = builtin_fmu("kinematic")
    out = tmp_path / "me_only.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "modelDescription.xml":
                text = data.decode()
                start = text.index("<CoSimulation")
                end = text.index("/>", start) + 2
                data = (
                    text[:start]
                    + '<ModelExchange modelIdentifier="formation_kinematic"/>'
                    + text[end:]
                ).encode()
            zout.writestr(item, data)
    return out


def test_bad_fmus_are_reported_all_at_once(tmp_path: Path) -> None:
    corrupt = tmp_path / "corrupt.fmu"
    corrupt.write_bytes(b"this is not a zip file")
    me = model_exchange_only(tmp_path)
    s = load_scenario(
        "ch3_consensus",
        [
            "time.duration_s=1",
            'robots.r1.backend="fmu"',
            f'robots.r1.fmu="{tmp_path / "missing.fmu"}"',
            'robots.r2.backend="fmu"',
            f'robots.r2.fmu="{corrupt}"',
            'robots.r3.backend="fmu"',
            f'robots.r3.fmu="{me}"',
            'robots.r4.backend="fmu"',
            'robots.r4.fmu_map={outputs = {x = "x_pos"}, inputs = {u1 = "theta"}}',
        ],
    )
    with pytest.raises(ScenarioError) as info:
        run_inprocess(s, tmp_path / "bad")
    joined = "\n".join(info.value.problems)
    assert "robots.r1.fmu: no such file" in joined
    assert "robots.r2.fmu: corrupt.fmu is not a readable FMU" in joined
    assert "robots.r3.fmu: me_only.fmu has no co-simulation interface" in joined
    assert "robots.r4.fmu_map.outputs.x: formation_kinematic.fmu has no variable 'x_pos'" in joined
    assert "robots.r4.fmu_map.inputs.u1: 'theta' has causality 'output', not input" in joined


def test_a_failing_do_step_stops_the_run_naming_robot_and_tick(tmp_path: Path) -> None:
    # a mass of 1e-300 kg gives r3 a velocity of order 1e298; its neighbours' torques follow,
    # and the first state to overflow makes that FMU's doStep return fmi2Error
    import re

    s = load_scenario(
        "ch4_adaptive", ["time.duration_s=1", 'robot.backend="fmu"', "robots.r3.mass_kg=1e-300"]
    )
    r = run_inprocess(s, tmp_path / "fail")
    assert not r.ok
    m = re.search(
        r"robot (r\d): FMU formation_dynamic\.fmu: fmi2DoStep returned status 3 at tick (\d+)",
        r.error or "",
    )
    assert m, r.error
    k = int(m.group(2))
    tr = Trace.load(tmp_path / "fail")
    assert (
        len(tr.t) == k + 1 and tr.end is not None and tr.end["status"] == "aborted"
    )  # readable up to it


@pytest.mark.parametrize("name", [p.stem for p in __import__("scenarios").shipped_scenarios()])
def test_every_shipped_scenario_runs_with_fmu_robots(tmp_path: Path, name: str) -> None:
    s = load_scenario(name)
    short = [f"time.duration_s={min(s.time.duration_s, 300 * s.time.dt_s, 32.0):.6g}"]
    if any(e.at_s > 0 for e in s.events):  # reach the scheduled events too
        short = [f"time.duration_s={max(e.at_s for e in s.events) + 10 * s.time.dt_s:.6g}"]
    a = run_inprocess(load_scenario(name, short), tmp_path / "native")
    b = run_inprocess(load_scenario(name, [*short, 'robot.backend="fmu"']), tmp_path / "fmu")
    assert a.ok and b.ok, b.error
    assert same(Trace.load(a.run_dir), Trace.load(b.run_dir))


def test_fmu_without_displacement_inputs_is_named(tmp_path: Path) -> None:
    # a user FMU like the builtin one, but without the dx, dy, dtheta inputs
    src = builtin_fmu("kinematic")
    no_disp = tmp_path / "no_displace.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(no_disp, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "modelDescription.xml":
                text = data.decode()
                for n in ("dx", "dy", "dtheta"):
                    a = text.index(f'<ScalarVariable name="{n}"')
                    b = text.index("</ScalarVariable>", a) + len("</ScalarVariable>")
                    text = text[:a] + text[b:]
                data = text.encode()
            zout.writestr(item, data)
    s = load_scenario(
        "ch2_five",
        [
            "time.duration_s=30.02",
            'robots.F1.backend="fmu"',
            f'robots.F1.fmu="{no_disp}"',
            (
                'robots.F1.fmu_map={inputs = {u1 = "v_cmd", u2 = "w_cmd"}, '
                'outputs = {x = "x", y = "y", theta = "theta", v = "v", w = "w"}, '
                'initial = {x = "x0", y = "y0", theta = "theta0", v = "v0", w = "w0"}, '
                'parameters = {d_m = "d"}}'
            ),
        ],
    )
    r = run_inprocess(s, tmp_path / "r")
    assert not r.ok and "robot F1: its FMU no_displace.fmu has no displacement inputs" in (
        r.error or ""
    )
    assert len(Trace.load(tmp_path / "r").t) == 3000  # stopped at the event's tick, trace kept


def test_the_project_fmu_runs_inside_fmucontainer(tmp_path: Path) -> None:
    """Wrapped by an independent importer (fmu-manipulation-toolbox's fmucontainer), the robot
    FMU is a user FMU mapped by name; the run gives the native trace."""
    import sys

    shutil.copy(builtin_fmu("kinematic"), tmp_path / "formation_kinematic.fmu")
    rows = ["rule;from_fmu;from_port;to_fmu;to_port", "FMU;formation_kinematic.fmu;;;"]
    rows += [f"INPUT;;{p};formation_kinematic.fmu;{p}" for p in ("v_cmd", "w_cmd")]
    rows += [f"OUTPUT;formation_kinematic.fmu;{p};;{p}" for p in ("x", "y", "theta")]
    (tmp_path / "robot.csv").write_text("\n".join(rows) + "\n")
    exe = shutil.which("fmucontainer") or str(Path(sys.executable).parent / "fmucontainer")
    out = subprocess.run(
        [exe, "-container", "robot.csv:0.01", "-fmu-directory", str(tmp_path), "-auto-parameter"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    container = tmp_path / "robot.fmu"
    assert out.returncode == 0 and container.exists(), out.stdout + out.stderr
    inner = "formation_kinematic"
    fmu_map = (
        '{inputs = {u1 = "v_cmd", u2 = "w_cmd"}, outputs = {x = "x", y = "y", theta = "theta", v = '
        '"v", w = "w"}, '
        f'initial = {{x = "{inner}.x0", y = "{inner}.y0", theta = "{inner}.theta0", '
        f'v = "{inner}.v0", w = "{inner}.w0"}}, '
        f'parameters = {{d_m = "{inner}.d"}}, substeps = {{substeps = "{inner}.substeps"}}, '
        f'displace = {{dx = "dx", dy = "dy", dtheta = "dtheta"}}}}'
    )
    over = [
        "time.duration_s=3",
        'robots.r1.backend="fmu"',
        f'robots.r1.fmu="{container}"',
        f"robots.r1.fmu_map={fmu_map}",
    ]
    b = run_inprocess(load_scenario("ch3_consensus", over), tmp_path / "container")
    a = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=3"]), tmp_path / "native")
    assert b.ok, b.error
    assert same(Trace.load(a.run_dir), Trace.load(b.run_dir))


def test_fmi_3_co_simulation(tmp_path: Path) -> None:
    """FMI 3.0 through fmpy's FMU3Slave: the kinematic robot from fmpy's FMI 3.0 C template."""
    from fmpy.model_description import read_model_description
    from fmpy.validation import validate_fmu

    path = builtin_fmu("kinematic-fmi3")
    assert read_model_description(str(path)).fmiVersion == "3.0"
    assert validate_fmu(str(path)) == []
    over = ["time.duration_s=5", 'robot.backend="fmu"', 'robot.fmu="builtin:kinematic-fmi3"']
    b = run_inprocess(load_scenario("ch3_consensus", over), tmp_path / "fmi3")
    a = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=5"]), tmp_path / "native")
    assert b.ok, b.error
    assert same(Trace.load(a.run_dir), Trace.load(b.run_dir))


@pytest.mark.parametrize("fmu", ["builtin:dynamic", "builtin:kinematic-fmi3"])
def test_the_one_call_tick_is_fmpy_s_three_calls(fmu: str) -> None:
    """plant.fmu._fmi_step (where the compiled message path is built) makes the tick's set,
    doStep and get in one call: twin instances, one through it and one through fmpy, give the
    same outputs bit for bit, and a failing doStep is named as fmpy's path names it."""
    from formation.message_path import status
    from plant.fmu.instance import FmiFailure, FmuInstance
    from plant.fmu.mapping import resolve

    name = "ch4_adaptive" if fmu.endswith("dynamic") else "ch3_consensus"
    s = load_scenario(name, ['robot.backend="fmu"', f'robot.fmu="{fmu}"'])
    m, problems = resolve(s.robots[0], 2)
    assert m is not None, problems
    fast, slow = FmuInstance(m.plan()), FmuInstance(m.plan(), one_call=False)
    try:
        if fast.stepper is None:
            pytest.skip(f"plant.fmu._fmi_step is not in use here ({status()})")
        assert slow.stepper is None
        for k in range(300):
            u = (0.3 + 0.01 * (k % 7), -0.2 + 0.02 * (k % 5))
            assert tuple(fast.step(*u, k * 0.01, 0.01)) == tuple(slow.step(*u, k * 0.01, 0.01))
        for one in (fast, slow):  # (a negative step: the FMU refuses it)
            with pytest.raises(FmiFailure) as info:
                one.step(0.0, 0.0, 3.0, -0.01)
            assert info.value.function.endswith("DoStep") and "status 3" in info.value.status
    finally:
        fast.close()
        slow.close()
