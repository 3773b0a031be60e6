"""``docker compose up``, for real: the image built once, the run's containers on a Docker engine.

Each run's trace is compared bit for bit with the in-process layout's; the manifest says which
code ran in each container (the compiled message path) and as whom (the owner of ./runs). Without
an engine (``DOCKER_HOST``, or the default socket) these tests skip, saying why; ``.ci/run``
starts one with ../shared/tools/docker-engine.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from harness import free_port, wait_until

from formation import run_inprocess
from plant import TRACE_FILE, Trace
from scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]
OWNER = 4242  # ./runs belongs to this unprivileged user: what the containers write must too
KILLS = (
    "events=[{kind='kill_agent', at_s=2.0, until_s=3.0, robot='r3'},"
    " {kind='kill_agent', at_s=4.0, robot='r6', policy='hold'}]"
)

pytestmark = [
    pytest.mark.docker,
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(1500),  # (the first test builds the image)
]


def _no_engine() -> str | None:
    """Why compose cannot run here, or None."""
    if shutil.which("docker") is None:
        return "no docker CLI on this machine (.ci/run installs one: ../shared/tools/docker-engine)"
    info = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if info.returncode != 0:
        where = os.environ.get("DOCKER_HOST", "the default socket")
        last = (info.stderr.strip().splitlines() or ["?"])[-1]
        return f"no Docker engine at {where}: {last}"
    version = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if version.returncode != 0:
        return f"no Compose v2 plugin: {version.stderr.strip()}"
    return None


@pytest.fixture(scope="session")
def image() -> None:
    """The image, built once for the session the way the README's command builds it (the
    repository's compose file, whose router service builds it with the host's network)."""
    reason = _no_engine()
    if reason is not None:
        pytest.skip(reason)
    build = subprocess.run(
        ["docker", "compose", "-f", str(ROOT / "docker-compose.yml"), "build"],
        capture_output=True,
        text=True,
        timeout=1400,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]


@dataclass
class Project:
    """One compose project: a directory (./runs owned by ``OWNER``) and its compose file."""

    name: str
    directory: Path
    file: Path
    env: dict[str, str] = field(default_factory=dict)

    def compose(self, *args: str) -> list[str]:
        return [
            "docker",
            "compose",
            "-p",
            self.name,
            "-f",
            str(self.file),
            "--project-directory",
            str(self.directory),
            *args,
        ]

    def up(self, *args: str, timeout_s: float = 600) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            self.compose("up", "--no-build", *args),
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env={**os.environ, **self.env},
        )

    def start(self, *args: str) -> subprocess.Popen[str]:
        return subprocess.Popen(
            self.compose("up", "--no-build", *args),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, **self.env},
        )

    def containers(self) -> list[str]:
        """The ids of the project's containers, running or exited."""
        listed = subprocess.run(
            self.compose("ps", "-a", "-q"),
            capture_output=True,
            text=True,
            env={**os.environ, **self.env},
            timeout=60,
        )
        return listed.stdout.split()

    def run_dir(self, scenario: str) -> Path:
        return self.directory / "runs" / scenario

    def down(self) -> None:
        subprocess.run(
            self.compose("down", "--volumes", "--remove-orphans", "--timeout", "5"),
            capture_output=True,
            env={**os.environ, **self.env},
            timeout=120,
        )


@pytest.fixture
def projects(tmp_path: Path, image: None) -> Iterator[list[Project]]:
    made: list[Project] = []
    yield made
    for p in made:
        p.down()


def new_project(made: list[Project], tmp_path: Path, label: str) -> Project:
    """A project directory with ./runs owned by ``OWNER`` (when this test runs as root, as CI
    does; otherwise by whoever runs it), and the repository's compose file."""
    directory = tmp_path / label
    (directory / "runs").mkdir(parents=True)
    if os.getuid() == 0:
        os.chown(directory / "runs", OWNER, OWNER)
    p = Project(f"fc{os.getpid()}-{label}", directory, ROOT / "docker-compose.yml")
    made.append(p)
    return p


def generate(directory: Path, scenario: str, overrides: Sequence[str], *extra: str) -> Path:
    """``formation compose SCENARIO --set ... --out DIRECTORY/docker-compose.yml``."""
    out = directory / "docker-compose.yml"
    sets = [x for o in overrides for x in ("--set", o)]
    cmd = [sys.executable, "-m", "formation", "compose", scenario, *sets, *extra, "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


def inprocess_trace(tmp_path: Path, scenario: str, overrides: Sequence[str]) -> bytes:
    result = run_inprocess(load_scenario(scenario, overrides), tmp_path / "inprocess")
    assert result.ok, result.error
    return (result.run_dir / TRACE_FILE).read_bytes()


def expected_owner() -> int:
    return OWNER if os.getuid() == 0 else os.getuid()


def assert_ran_compiled_as_the_owner(run_dir: Path, processes: int) -> dict:
    manifest = json.loads((run_dir / "manifest.json").read_text())
    who = {k: (v["compiled"], v["uid"]) for k, v in manifest["participants"].items()}
    assert len(who) == processes, who
    assert set(who.values()) == {(True, expected_owner())}, who
    assert manifest["versions"]["message_path"] == "compiled (mypyc)"
    return manifest


def assert_report_written_by_the_owner(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary, "an empty summary"
    assert len(list((run_dir / "figures").glob("*.png"))) >= 3
    owners = {f.stat().st_uid for f in run_dir.parent.rglob("*")}
    assert owners == {expected_owner()}, f"files in ./runs owned by {owners}"


def test_the_repository_compose_file_runs_the_default_scenario_as_in_process(
    projects: list[Project], tmp_path: Path
) -> None:
    """The README's command: it returns by itself when the run is over, with the plant's exit
    status; the trace is the in-process one, bit for bit; summary and figures are written."""
    p = new_project(projects, tmp_path, "default")
    up = p.up("--exit-code-from", "plant")
    assert up.returncode == 0, up.stdout[-4000:] + up.stderr[-2000:]
    run_dir = p.run_dir("ch3_consensus")
    assert (run_dir / TRACE_FILE).read_bytes() == inprocess_trace(tmp_path, "ch3_consensus", [])
    manifest = assert_ran_compiled_as_the_owner(run_dir, processes=8)
    assert manifest["status"] == "ok"
    assert_report_written_by_the_owner(run_dir)


def test_fmu_robots_and_a_planned_kill_with_restart_in_containers(
    projects: list[Project], tmp_path: Path
) -> None:
    """Every robot through the builtin FMU; r3's controller killed at 2 s and restarted inside
    its container (it rejoins at 3 s), r6's killed for good at 4 s: the in-process trace."""
    sets = ['robot.backend="fmu"', "time.duration_s=5", KILLS]
    p = new_project(projects, tmp_path, "fmu")
    p.file = generate(p.directory, "ch3_consensus", sets)
    up = p.up("--exit-code-from", "plant")
    assert up.returncode == 0, up.stdout[-4000:] + up.stderr[-2000:]
    run_dir = p.run_dir("ch3_consensus")
    assert (run_dir / TRACE_FILE).read_bytes() == inprocess_trace(tmp_path, "ch3_consensus", sets)
    manifest = assert_ran_compiled_as_the_owner(run_dir, processes=8)
    assert {r["backend"] for r in manifest["scenario"]["robots"]} == {"fmu"}
    assert [(r["robot"], r["tick"]) for r in manifest["rejoins"]] == [("r3", 300)]
    assert_report_written_by_the_owner(run_dir)


def test_a_user_scenario_and_its_fmus_are_mounted_into_the_containers(
    projects: list[Project], tmp_path: Path, diffdrive_fmu: Path
) -> None:
    """A scenario file of the user's with its law module and its FMU beside it (relative paths),
    and a second FMU named by an absolute path elsewhere: compose mounts them, read-only, and the
    robots run on them as in process (the same states and commands; the header names the FMUs'
    paths as each saw them)."""
    p = new_project(projects, tmp_path, "user")
    (p.directory / "models").mkdir()
    shutil.copy(diffdrive_fmu, p.directory / "models" / "diffdrive.fmu")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(diffdrive_fmu, elsewhere / "other.fmu")
    fmu_map = (
        '{inputs = {omega_R = "omegaRight", omega_L = "omegaLeft"}, outputs = {x = "X", y = "Y", '
        'theta = "PSI"}, initial = {x = "X_start", y = "Y_start", theta = "PSI_start"}, '
        'pose = "axle", angles = "deg"}'
    )
    sets = ["time.duration_s=3"]
    for r, fmu in (("r1", "models/diffdrive.fmu"), ("r2", str(elsewhere / "other.fmu"))):
        sets += [f'robots.{r}.backend="fmu"', f'robots.{r}.fmu="{fmu}"']
        sets += [f"robots.{r}.fmu_map={fmu_map}"]
        # (the FMU's own wheel radius and half track: a model that differs stops the run)
        sets += [f"robots.{r}.wheel_radius_m=0.1", f"robots.{r}.half_axle_m=0.25"]
    mine = p.directory / "mine.toml"  # with a law of the user's beside it (examples/)
    mine.write_text((ROOT / "examples" / "integral_consensus.toml").read_text())
    shutil.copy(ROOT / "examples" / "my_laws.py", p.directory / "my_laws.py")
    p.file = generate(p.directory, str(mine), sets)
    text = p.file.read_text()
    assert f"{p.directory}:/scenario:ro" in text and "/fmus/r2/other.fmu:ro" in text
    up = p.up("--exit-code-from", "plant")
    assert up.returncode == 0, up.stdout[-4000:] + up.stderr[-2000:]
    run_dir = p.run_dir(load_scenario(mine).name)
    composed = Trace.load(run_dir)
    local = run_inprocess(load_scenario(mine, sets), tmp_path / "inprocess")
    assert local.ok, local.error
    expected = Trace.load(local.run_dir)
    assert composed.state.tobytes() == expected.state.tobytes()
    assert composed.command.tobytes() == expected.command.tobytes()
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["fmus"]["r1"]["file"] == "/scenario/models/diffdrive.fmu"
    assert manifest["fmus"]["r2"]["file"] == "/fmus/r2/other.fmu"
    assert manifest["scenario"]["robots"][0]["controller"]["law"] == "my_laws:IntegralConsensus"


def test_a_failed_compose_run_exits_non_zero_and_keeps_what_it_wrote(
    projects: list[Project], tmp_path: Path
) -> None:
    """A controller's container frozen mid-run: the plant misses its tick deadline and aborts;
    `docker compose up` returns the plant's status (1), with trace, manifest and report."""
    sets = ["time.duration_s=600", "run.tick_timeout_s=2"]
    p = new_project(projects, tmp_path, "failed")
    p.file = generate(p.directory, "ch3_consensus", sets)
    run = p.start("--exit-code-from", "plant")
    trace = p.run_dir("ch3_consensus") / TRACE_FILE
    try:
        wait_until(lambda: trace.exists() and trace.stat().st_size > 20_000, 180, "ticks written")
        frozen = subprocess.run(p.compose("pause", "agent-r2"), capture_output=True, text=True)
        assert frozen.returncode == 0, frozen.stderr
        out, _ = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 1, out[-4000:]
    manifest = json.loads((p.run_dir("ch3_consensus") / "manifest.json").read_text())
    assert manifest["status"] == "aborted"
    assert "missed its deadline" in manifest["error"] and "robot r2" in manifest["error"]
    assert_report_written_by_the_owner(p.run_dir("ch3_consensus"))


def _this_host() -> str:
    """This machine's address as another host would use it (its first, from ``hostname -I``)."""
    out = subprocess.run(["hostname", "-I"], capture_output=True, text=True)
    addresses = [a for a in out.stdout.split() if ":" not in a and not a.startswith("127.")]
    if not addresses:
        pytest.skip("this machine has no IPv4 address but loopback: no second host can reach it")
    return addresses[0]


def test_robots_on_a_second_host_join_the_router_of_the_first(
    projects: list[Project], tmp_path: Path
) -> None:
    """`formation compose --remote r4,r5,r6`: host A runs the router (published on a port of its
    own), the plant, the reference and r1-r3; host B (a second compose project) runs r4-r6,
    clients of A's router at ``$FORMATION_ROUTER``; every process waits up to 2 minutes for the
    others to start. The trace is the in-process one."""
    sets = ["time.duration_s=10", "run.start_timeout_s=120"]
    a, b = new_project(projects, tmp_path, "a"), new_project(projects, tmp_path, "b")
    a.file = generate(a.directory, "ch3_consensus", sets, "--remote", "r4,r5,r6")
    remote = a.file.with_name("docker-compose.remote.yml")
    b.file = Path(shutil.copy(remote, b.directory / remote.name))  # host B needs its file only
    port = {"FORMATION_ROUTER_PORT": str(free_port())}
    a.env, b.env = port, {**port, "FORMATION_ROUTER": _this_host()}
    assert "agent-r4" not in a.file.read_text() and "agent-r1" not in b.file.read_text()
    run = a.start("--exit-code-from", "plant")
    try:
        time.sleep(1.0)  # (B may start first: its agents wait, restarted, until the router is up)
        joined = b.up(timeout_s=300)
        out, _ = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, out[-4000:]
    assert joined.returncode == 0, joined.stdout[-3000:] + joined.stderr[-2000:]
    run_dir = a.run_dir("ch3_consensus")
    assert (run_dir / TRACE_FILE).read_bytes() == inprocess_trace(tmp_path, "ch3_consensus", sets)
    manifest = assert_ran_compiled_as_the_owner(run_dir, processes=8)
    hosts = {k: v["host"] for k, v in manifest["participants"].items()}
    b_containers = b.containers()
    assert len(b_containers) == 3
    assert {hosts[f"agent/r{i}"] for i in (4, 5, 6)} <= {c[:12] for c in b_containers}
    assert not list(b.run_dir("ch3_consensus").parent.iterdir())  # B writes nothing


def test_compose_up_returns_by_itself_three_times_in_a_row(
    projects: list[Project], tmp_path: Path
) -> None:
    """`docker compose up --build --exit-code-from plant` now and then never returned: every
    service but the router ended, compose missed the exits and waited until killed. Every
    service, the router too, now ends by itself when the run is over: three runs in a row each
    return with the plant's status, every container exited 0."""
    p = new_project(projects, tmp_path, "thrice")
    for i in range(3):
        t0 = time.monotonic()
        up = p.up("--exit-code-from", "plant", timeout_s=300)
        assert up.returncode == 0, (i, up.stdout[-3000:], up.stderr[-3000:])
        states = subprocess.run(
            ["docker", "inspect", "--format", "{{.Name}} {{.State.Status}} {{.State.ExitCode}}"]
            + p.containers(),
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout.split("\n")
        routers = [s for s in states if "router" in s]
        assert routers and all(s.endswith("exited 0") for s in routers), states
        assert all(s.endswith("exited 0") for s in states if s.strip()), states
        assert Trace.load(p.run_dir("ch3_consensus")).complete
        print(f"compose up {i + 1}: {time.monotonic() - t0:.1f} s")
