"""``formation compose``: the compose files of a run."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from primitives.errors import ScenarioError

if TYPE_CHECKING:
    from scenarios.schema import Scenario


def cmd_compose(args: argparse.Namespace) -> int:
    from formation.deploy.compose import compose_files, remote_path
    from scenarios import load_scenario
    from scenarios.checker import robot_names

    scenario = load_scenario(args.scenario, args.overrides)
    remote = [r.strip() for r in args.remote.split(",") if r.strip()]
    unknown = [r for r in remote if r not in scenario.ids]
    if unknown:
        raise ScenarioError(
            [
                f"--remote {r!r}: no such robot (robots: {robot_names(scenario.ids)})"
                for r in unknown
            ],
            str(args.scenario),
        )
    if remote and args.out is None:
        raise ScenarioError(["--remote writes two files: give --out FILE"], "formation compose")
    remote_file = remote_path(args.out).name if args.out is not None else ""
    text, second = compose_files(scenario, args.scenario, args.overrides, remote, remote_file)
    _warn_if_too_big(scenario, len(scenario.robots) - len(remote))
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    if second is not None:
        remote_path(args.out).write_text(second)
        print(f"wrote {remote_path(args.out)} (its agents: {', '.join(remote)})", file=sys.stderr)
    return 0


def _warn_if_too_big(scenario: Scenario, here: int) -> None:
    """Say (the file is written all the same: it may be meant for a larger host) what this
    machine could not hold of the file's containers: one a robot here, the plant, the reference."""
    from formation.run.sizing import refusal

    if problems := refusal(scenario, here=here, peer_links=False):  # (through the router)
        print(
            f"note: this machine could not start this file's containers ({here} agents here): "
            + "; ".join(problems)
            + ". Move agents to other hosts (--remote), or run it in one process "
            "(formation run --layout inprocess).",
            file=sys.stderr,
        )
