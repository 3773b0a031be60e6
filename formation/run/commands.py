"""The commands of a run's processes and what comes before a run: ``formation plant``,
``agent``, ``reference``, ``router``, ``secure``, ``check`` and ``fmu inspect``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bus.cli import bus_config_from_args
from primitives.errors import ScenarioError

if TYPE_CHECKING:
    from bus.config import BusConfig
    from scenarios.schema import Scenario

BRIEF_EIGENVALUES = 6  # a large formation's check prints the smallest this many and the largest


def cmd_check(args: argparse.Namespace) -> int:
    from scenarios import graph as graphs
    from scenarios import load_scenario
    from scenarios.checker import MANY_ROBOTS

    scenario = load_scenario(args.scenario, args.overrides)
    fmus: Any = None
    if any(r.backend == "fmu" for r in scenario.robots):
        # every FMU opened and its mapping checked (every problem at once), then tried by how
        # its robot moves
        from plant.fmu.motion import check_fleet

        fmus = check_fleet(scenario)
        if fmus.problems:
            raise ScenarioError(fmus.problems, scenario.source)
    from agents.check import check_scenario_laws

    problems = check_scenario_laws(scenario)  # deterministic, explicit state, finite outputs
    if problems:
        raise ScenarioError(problems, scenario.source)
    # a large formation's resolved scenario and spectra run to tens of thousands of lines
    brief = len(scenario.robots) > MANY_ROBOTS and not args.resolved
    if brief:
        print(
            f"{scenario.source}: {len(scenario.robots)} robots, {len(scenario.graph.edges)} "
            f"links, {len(scenario.graph.pinned)} pinned (`--resolved` prints it resolved)"
        )
    else:
        print(json.dumps(scenario.to_dict(), indent=2))
    for n in scenario.notes:
        print(f"note: {n}")
    if fmus is not None:
        _print_fmu_check(fmus)
    sp = graphs.spectra(scenario.ids, scenario.graph.edges, scenario.graph.pinned)
    some = len(scenario.ids) > graphs.DENSE_MAX  # (then the two smallest and the largest)
    label = "extreme eigenvalues" if some else "eigenvalues"
    top = max((*sp.laplacian, *sp.h), default=1.0)

    def listed(values: tuple[float, ...]) -> str:
        texts = [graphs.shown(x, top) for x in values]
        if brief and len(texts) > BRIEF_EIGENVALUES + 1:
            return (
                " ".join([*texts[:BRIEF_EIGENVALUES], "...", texts[-1]]) + f" ({len(texts)} in all)"
            )
        return " ".join(texts)

    print(f"{label} of L:     " + listed(sp.laplacian))
    if scenario.graph.pinned:
        print(f"{label} of L + B: " + listed(sp.h))
        print(f"lambda_min(L + B) = {graphs.shown(sp.lambda_min_h, top)}")
    print(
        f"{scenario.source}: OK ({len(scenario.robots)} robots, {scenario.time.ticks} ticks of "
        f"{scenario.time.dt_s:g} s)"
    )
    return 0


def _print_fmu_check(fmus: Any) -> None:
    """What ``formation check`` found of the FMU robots: units, unmapped parameters, motion."""
    for rid, units in fmus.units.items():
        by_source: dict[str, list[str]] = {}
        for var, (unit, source) in units.items():
            by_source.setdefault(source, []).append(f"{var} {unit}")
        if by_source:
            said = "; ".join(f"{', '.join(vs)} ({source})" for source, vs in by_source.items())
            print(f"robot {rid}: units of its FMU's variables: {said}")
    for rid, free in fmus.unmapped.items():
        if free:
            listed = ", ".join(f"{k} = {v}" for k, v in free.items())
            print(f"robot {rid}: parameters of its FMU nothing maps (they keep these): {listed}")
    for line in fmus.lines:
        print(line)


def cmd_fmu(args: argparse.Namespace) -> int:
    from plant.fmu.inspect import describe

    sys.stdout.write(describe(args.file))
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from formation.run.process import router_main

    try:
        bus = bus_config_from_args(args)
    except ValueError as exc:
        raise ScenarioError([str(exc)], "bus flags") from None
    if not bus.listen:
        bus = dataclasses.replace(bus, listen=("tcp/0.0.0.0:7447",))
    return router_main(bus, args.until_run)


def cmd_secure(args: argparse.Namespace) -> int:
    from formation.run.security import ACL_FILE, CREDENTIALS_FILE, SECRETS_DIR, write_security
    from scenarios import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    creds = write_security(scenario, args.out, args.run_id)
    print(
        f"wrote {args.out / CREDENTIALS_FILE} ({len(creds)} users), {args.out / ACL_FILE} and "
        f"each user's password in {args.out / SECRETS_DIR}/ (readable by you only)"
    )
    print(
        "router:  formation router --listen tcp/0.0.0.0:7447 --auth-file "
        f"{args.out / CREDENTIALS_FILE} --acl-file {args.out / ACL_FILE}"
    )
    print(
        "each process: --mode client --connect tcp/ROUTER_HOST:7447 --user NAME --password-file "
        f"{args.out / SECRETS_DIR}/NAME (copy that file to the process's host, mode 600)"
    )
    return 0


def _role_setup(args: argparse.Namespace) -> tuple[Scenario, str, BusConfig]:
    """The scenario, run id and bus configuration of a process of a run, from its flags."""
    from scenarios import load_scenario

    overrides = list(args.overrides)
    if getattr(args, "start_timeout", None) is not None:
        overrides.append(f"run.start_timeout_s={args.start_timeout}")
    scenario = load_scenario(args.scenario, overrides)
    try:
        bus = bus_config_from_args(args)
    except ValueError as exc:
        raise ScenarioError([str(exc)], "bus flags") from None
    return scenario, args.run_id or scenario.name, bus


def cmd_plant(args: argparse.Namespace, after: Callable[[Path], None] | None = None) -> int:
    """The plant process; ``after(run_dir)`` (its report) once the run is written."""
    from formation.run.manifest import claim_run_dir, default_run_dir
    from formation.run.process import plant_main
    from formation.run.progress import Progress
    from formation.run.signals import echo_to

    echo_to(args.echo_fd)
    scenario, run_id, bus = _role_setup(args)
    run_dir = args.out or default_run_dir(scenario, run_id)
    claim_run_dir(run_dir, args.force)
    progress = Progress(scenario.time.dt_s, enabled=not args.quiet)
    if not args.quiet:
        print(
            f"plant of {scenario.name} (run {run_id}) writing {run_dir}; waiting for "
            f"{len(scenario.robots)} agents",
            file=sys.stderr,
        )
    return plant_main(scenario, run_dir, run_id, bus, progress, after=after)


def cmd_agent(args: argparse.Namespace) -> int:
    from formation.run.process import agent_main
    from scenarios.checker import robot_names

    scenario, run_id, bus = _role_setup(args)
    if args.robot not in scenario.ids:
        raise ScenarioError(
            [f"--robot {args.robot!r}: no such robot (robots: {robot_names(scenario.ids)})"],
            str(args.scenario),
        )
    if args.restart_planned:
        from formation.run.process import supervise_agent

        argv = [a for a in args.argv if a != "--restart-planned"]
        return supervise_agent(argv, scenario, args.robot, run_id, bus)
    return agent_main(scenario, args.robot, run_id, bus)


def cmd_reference(args: argparse.Namespace) -> int:
    from formation.run.process import reference_main

    scenario, run_id, bus = _role_setup(args)
    if scenario.reference is None:
        raise ScenarioError(
            ["this scenario has no [reference]: there is no reference process to run"],
            str(args.scenario),
        )
    return reference_main(scenario, run_id, bus)
