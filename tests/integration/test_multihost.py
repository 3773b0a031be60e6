"""Several hosts on one machine: router, plant, reference and every agent each in its own
network namespace with its own address, linked by a bridge, connecting by address as
containers do (through the router). Needs root and iproute2; CI runs as root.

    [router 10.213.N.1]  [plant .2]  [reference .3]  [r1 .4] ... [r6 .9]
            \\________________ bridge br-fcN ________________/
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import network_hosts

from formation.run.inprocess import run_inprocess
from formation.run.manifest import new_run_id
from formation.run.processes import launch, process_specs, wait_all, write_scenario_files
from formation.run.signals import StopFlag
from formation.run.wiring import router_plan
from scenarios import load_scenario

pytestmark = pytest.mark.integration


@pytest.fixture
def hosts() -> Iterator[tuple[str, list[str]]]:
    with network_hosts(9) as made:
        yield made


def test_hosts_in_namespaces_through_a_router_give_the_inprocess_trace(
    hosts, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    subnet, names = hosts
    s = load_scenario("ch3_consensus", ["time.duration_s=2"])
    run_dir = tmp_path / "multi"
    run_dir.mkdir()
    sf = write_scenario_files(s, run_dir)
    plan = router_plan(s, host=f"{subnet}.1", port=7447)
    plan["router"] = type(plan["router"])(mode="router", listen=(f"tcp/{subnet}.1:7447",))
    specs = process_specs(sf, s, run_dir, new_run_id(), plan, quiet=True)
    order = ["router", "plant", "reference", *[f"agent-{r}" for r in s.ids]]
    host_of = dict(zip(order, names))
    for sp in specs:
        sp.prefix = ["ip", "netns", "exec", host_of[sp.name]]
    procs = launch(specs)
    codes = wait_all(procs, StopFlag())
    logs = {
        sp.name: (run_dir / "logs" / f"{sp.name}.log").read_text(errors="replace") for sp in specs
    }
    assert all(c == 0 for c in codes.values()), (codes, logs)
    ref = run_inprocess(s, tmp_path / "i")
    assert (run_dir / "trace.msgpack").read_bytes() == (ref.run_dir / "trace.msgpack").read_bytes()
    m = json.loads((run_dir / "manifest.json").read_text())
    assert m["status"] == "ok"
