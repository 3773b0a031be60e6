"""docker-compose: generated from the scenario, checked statically (tests/integration/
test_compose_up.py runs it)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from formation.deploy.compose import compose_files
from scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_repository_compose_file_is_the_generated_one() -> None:
    text = compose_files(load_scenario("ch3_consensus"), "ch3_consensus")[0]
    assert (ROOT / "docker-compose.yml").read_text() == text, (
        "regenerate: formation compose ch3_consensus --out docker-compose.yml"
    )


def test_compose_file_passes_the_compose_spec_schema(tmp_path: Path) -> None:
    exe = shutil.which("check-jsonschema") or str(Path(sys.executable).parent / "check-jsonschema")
    kill = "events=[{kind='kill_agent', at_s=2.0, until_s=3.0, robot='r3'}]"
    for name, sets in (
        ("ch3_consensus", ["time.duration_s=5"]),
        ("ch2_five", ["time.duration_s=5"]),
        ("ch5_nn", ["time.duration_s=5"]),
        ("ch3_consensus", [kill]),
    ):
        f = tmp_path / f"{name}-{len(sets[0])}.yml"
        f.write_text(
            compose_files(
                load_scenario(name, [o for o in sets if o.startswith("events")]), name, sets
            )[0]
        )
        out = subprocess.run(
            [exe, "--builtin-schema", "vendor.compose-spec", str(f)], capture_output=True, text=True
        )
        assert out.returncode == 0, out.stdout + out.stderr
    main, remote = compose_files(load_scenario("ch3_consensus"), "ch3_consensus", (), ["r6"])
    for i, text in enumerate((main, remote or "")):
        f = tmp_path / f"split-{i}.yml"
        f.write_text(text)
        out = subprocess.run(
            [exe, "--builtin-schema", "vendor.compose-spec", str(f)], capture_output=True, text=True
        )
        assert out.returncode == 0, out.stdout + out.stderr


def _services(text: str) -> dict[str, dict[str, Any]]:
    """A generated compose file's services, as compose reads them."""
    return dict(yaml.safe_load(text)["services"])


def test_one_service_per_role_differing_only_in_command() -> None:
    s = load_scenario("ch2_five")
    text = compose_files(s, "ch2_five")[0]
    services = _services(text)
    assert list(services) == ["router", "plant", *[f"agent-{r.lower()}" for r in s.ids]]
    others = [{k: v for k, v in b.items() if k != "command"} for n, b in services.items()]
    assert all(o == others[1] for o in others[1:])  # (ch2 has no reference)
    assert "mass_kg" not in text and "L_d_m" not in text  # the scenario file stays the one source


def test_a_planned_kill_is_survived_inside_the_container() -> None:
    kill = (
        "events=[{kind='kill_agent', at_s=2.0, until_s=3.0, robot='r3'}, "
        "{kind='kill_agent', at_s=4.0, robot='r5'}]"
    )
    text = compose_files(load_scenario("ch3_consensus", [kill]), "ch3_consensus", [kill])[0]
    services = _services(text)
    # restarted or held for good, the agent's supervisor does it: the container outlives the kill
    planned = [n for n, b in services.items() if "--restart-planned" in b["command"]]
    assert planned == ["agent-r3", "agent-r5"]
    assert not any("restart" in b for b in services.values())


def test_the_image_is_built_once_and_the_router_is_awaited() -> None:
    services = _services(compose_files(load_scenario("ch3_consensus"), "ch3_consensus")[0])
    assert [n for n, b in services.items() if "build" in b] == ["router"]
    assert "healthcheck" in services["router"]
    assert all(
        b["depends_on"] == {"router": {"condition": "service_healthy"}}
        for n, b in services.items()
        if n != "router"
    )


def test_remote_robots_get_a_file_of_their_own() -> None:
    s = load_scenario("ch3_consensus")
    main, remote = compose_files(s, "ch3_consensus", ["time.duration_s=5"], ["r6", "r4"])
    assert remote is not None
    here, there = _services(main), _services(remote)
    assert set(here) == {
        "router",
        "plant",
        "reference",
        "agent-r1",
        "agent-r2",
        "agent-r3",
        "agent-r5",
    }
    assert set(there) == {"agent-r4", "agent-r6"}
    assert here["router"]["ports"] == ["${FORMATION_ROUTER_PORT:-7447}:7447"]  # for the other host
    assert all(
        any(a.startswith("tcp/${FORMATION_ROUTER:?") for a in b["command"])
        and b["restart"] == "on-failure"
        for b in there.values()
    )
    assert [n for n, b in there.items() if "build" in b] == ["agent-r4"]
    assert all("time.duration_s=5" in b["command"] for b in there.values())
    assert compose_files(s, "ch3_consensus")[1] is None


def test_host_paths_that_yaml_would_misread_stay_one_string(tmp_path: Path) -> None:
    """A scenario's folder whose name holds ": " and " #" (a comment and a mapping to a YAML
    written as text) is mounted as it is: the file reads back with that path."""
    folder = tmp_path / "my: runs #2"
    folder.mkdir()
    scenario = folder / "mine.toml"
    scenario.write_text((ROOT / "scenarios" / "ch3_consensus.toml").read_text())
    text = compose_files(load_scenario(scenario), str(scenario))[0]
    volumes = _services(text)["plant"]["volumes"]
    assert f"{folder}:/scenario:ro" in volumes


def test_an_unknown_remote_robot_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from formation.cli import run as main

    rc = main(["compose", "ch3_consensus", "--remote", "r4,r9", "--out", str(tmp_path / "c.yml")])
    assert rc != 0
    assert "r9" in capsys.readouterr().err
    assert not (tmp_path / "c.yml").exists()


def test_a_file_this_machine_could_not_start_is_written_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A compose file of 5,000 agents is written (it may be meant for a larger host), with a
    note of what this machine lacks for it and the ways out; the thesis's six get no note."""
    import json

    from formation.cli import run as main
    from formation.experiments.generate import ring_scenario

    big = tmp_path / "ring_5000.json"
    big.write_text(json.dumps(ring_scenario(5000, duration_s=0.1)))
    assert main(["compose", str(big), "--out", str(tmp_path / "big.yml")]) == 0
    err = capsys.readouterr().err
    assert "note: this machine could not start this file's containers (5000 agents here)" in err
    assert "memory: 5002 processes need about" in err and "--remote" in err
    assert "file descriptors" not in err  # (the plant reaches them through the router)
    assert len(_services((tmp_path / "big.yml").read_text())) > 5000
    assert main(["compose", "ch3_consensus", "--out", str(tmp_path / "six.yml")]) == 0
    assert "note:" not in capsys.readouterr().err


def test_docker_compose_reads_the_repository_file() -> None:
    if (
        shutil.which("docker") is None
        or subprocess.run(["docker", "compose", "version"], capture_output=True).returncode != 0
    ):
        pytest.skip(
            "no docker CLI with its compose plugin on this machine: `docker compose config` is not"
            " run (the file is checked against the compose spec above; tests/integration/"
            "test_compose_up.py runs it where an engine is)"
        )
    out = subprocess.run(
        ["docker", "compose", "-f", str(ROOT / "docker-compose.yml"), "config", "-q"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
