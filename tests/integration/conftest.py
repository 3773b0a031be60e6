"""Real processes over real zenoh on 127.0.0.1: ports per test, multicast off, spawned children."""

from __future__ import annotations

from pathlib import Path

import pytest
from harness import Layout
from ros2_harness import ros_env  # noqa: F401 - (the fixture of the ROS 2 tests)

from formation.run.manifest import new_run_id
from formation.run.processes import launch, process_specs, write_scenario_files
from formation.run.wiring import bus_plan, router_plan
from scenarios import Scenario


@pytest.fixture
def start_layout(tmp_path: Path):  # type: ignore[no-untyped-def]
    started: list[Layout] = []

    def start(
        scenario: Scenario,
        delays: dict[str, float] | None = None,
        skip: tuple[str, ...] = (),
        lease_ms: int | None = None,
        router: bool = False,
        auth: bool = False,
    ) -> Layout:
        """The launcher's processes, peers wired along the graph (or clients of a router; with
        ``auth``, per-process credentials and the graph's access-control rules at the router)."""
        run_id = new_run_id()
        run_dir = tmp_path / f"run-{run_id}"
        run_dir.mkdir()
        sf = write_scenario_files(scenario, run_dir)
        if router or auth:
            # the rules of `formation secure` (any run); `formation run --auth` pins the run's
            plan = router_plan(
                scenario, lease_ms=lease_ms, auth_dir=run_dir if auth else None, run_id=None
            )
        else:
            plan = bus_plan(scenario, lease_ms=lease_ms)
        specs = [
            s
            for s in process_specs(sf, scenario, run_dir, run_id, plan, quiet=True)
            if s.name not in skip
        ]
        for s in specs:
            s.delay_s = (delays or {}).get(s.name, 0.0)
        layout = Layout(run_dir, run_id, launch(specs), plan)
        started.append(layout)
        return layout

    yield start
    for layout in started:
        layout.stop_all()
