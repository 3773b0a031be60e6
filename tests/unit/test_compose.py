"""docker-compose: generated from the scenario, checked statically (no Docker engine here)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from formation.compose import compose_file
from scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_repository_compose_file_is_the_generated_one() -> None:
    text = compose_file(load_scenario("ch3_consensus"), "ch3_consensus")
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
            compose_file(
                load_scenario(name, [o for o in sets if o.startswith("events")]), name, sets
            )
        )
        out = subprocess.run(
            [exe, "--builtin-schema", "vendor.compose-spec", str(f)], capture_output=True, text=True
        )
        assert out.returncode == 0, out.stdout + out.stderr


def test_one_service_per_role_differing_only_in_command() -> None:
    s = load_scenario("ch2_five")
    text = compose_file(s, "ch2_five")
    body = text.split("\nservices:\n", 1)[1]
    services = [
        ln.strip()[:-1]
        for ln in body.splitlines()
        if ln.startswith("  ") and not ln.startswith("   ") and ln.strip().endswith(":")
    ]
    assert services == [
        "router",
        "plant",
        *[f"agent-{r.lower()}" for r in s.ids],
    ]  # ch2 has no reference
    assert text.count("<<: *formation") == len(s.ids) + 1
    assert "mass_kg" not in text and "L_d_m" not in text  # the scenario file stays the one source


def test_a_planned_restart_is_docker_s_restart_policy() -> None:
    kill = (
        "events=[{kind='kill_agent', at_s=2.0, until_s=3.0, robot='r3'}, "
        "{kind='kill_agent', at_s=4.0, robot='r5'}]"
    )
    text = compose_file(load_scenario("ch3_consensus", [kill]), "ch3_consensus", [kill])
    blocks = {
        b.split(":", 1)[0]: b for b in re.split(r"\n  (?=\S)", text) if b.startswith("agent-")
    }
    assert [n for n, b in blocks.items() if "restart: on-failure" in b] == [
        "agent-r3"
    ]  # r5 is killed for good


def test_docker_compose_up_needs_an_engine() -> None:
    if (
        shutil.which("docker") is None
        or subprocess.run(["docker", "info"], capture_output=True).returncode != 0
    ):
        pytest.skip(
            "no Docker engine on this machine: `docker compose up` is not run; the file is checked "
            "statically above and the same topology runs as processes through a router "
            "(tests/integration)"
        )
    out = subprocess.run(
        ["docker", "compose", "-f", str(ROOT / "docker-compose.yml"), "config", "-q"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
