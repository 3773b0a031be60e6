"""The ``formation`` command's arguments (``build_parser``); ``formation.cli`` runs them."""

from __future__ import annotations

import argparse
from pathlib import Path

from bus.cli import add_bus_arguments
from formation.arguments import port, positive_float
from formation.ros2.commands import add_ros2_parser


def _add_scenario(p: argparse.ArgumentParser, optional: bool = False) -> None:
    if optional:
        p.add_argument(
            "scenario",
            nargs="?",
            default=None,
            help="scenario file or shipped name (default: ch3_consensus)",
        )
    else:
        p.add_argument("scenario", help="scenario file, or the name of one shipped in scenarios/")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. --set controller.alpha=2 (repeatable)",
    )


def _add_run_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: runs/<scenario>-<time>-<id>); one that holds a run is "
        "refused, unless --force",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="do it anyway: --out may hold a run (its files are removed first: never two runs' "
        "files mixed); and formation run (processes) and realnet start more processes than "
        "this machine holds, which they refuse otherwise",
    )


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("formation-cosim")
    except metadata.PackageNotFoundError:
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation",
        description="Co-simulation of distributed formation control of wheeled robots.",
    )
    parser.add_argument(
        "--log-level",
        default="warning",
        choices=["debug", "info", "warning", "error"],
        help="what the processes log (default warning)",
    )
    parser.add_argument(
        "--version", action="version", version=f"formation-cosim {_version()}", help="its version"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_roles(sub)
    _add_tools(sub)
    _add_analysis(sub)
    _add_sweep_and_export(sub)
    add_ros2_parser(sub)
    return parser


def _add_run(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``formation run``: a scenario in one of the layouts on this machine."""
    p = sub.add_parser("run", help="run a scenario and write its run directory")
    _add_scenario(p, optional=True)
    p.add_argument(
        "--layout",
        choices=["processes", "inprocess"],
        default="processes",
        help="processes: one OS process per robot over zenoh (default); inprocess: one process, "
        "in-memory bus",
    )
    _add_run_dir(p)
    p.add_argument("--no-report", action="store_true", help="do not write summary and figures")
    p.add_argument(
        "--router",
        action="store_true",
        help="processes layout through a zenoh router (clients), as across hosts",
    )
    p.add_argument(
        "--auth",
        action="store_true",
        help="implies --router: the router admits only per-process usrpwd credentials and enforces "
        "the graph's access-control rules",
    )
    p.add_argument(
        "--tls",
        type=Path,
        default=None,
        metavar="DIR",
        help="implies --router: mutual TLS with your certificates in DIR: ca.pem, and "
        "NAME.pem/NAME.key for "
        "router, plant, reference, agent-<id> (with --auth, the rules also check each "
        "certificate's common name)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--realtime",
        nargs="?",
        const=1.0,
        default=None,
        type=positive_float,
        metavar="FACTOR",
        help="pace the run to the wall clock, FACTOR simulated seconds per second (default 1): "
        "run.clock = 'paced' and run.realtime_factor = FACTOR; the trace is unchanged",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="show the run in the browser as it happens (formation view; the page stays after "
        "the run until Ctrl-C)",
    )
    p.add_argument(
        "--foxglove",
        action="store_true",
        help="serve the run to Foxglove as it happens (Foxglove WebSocket protocol, "
        "ws://127.0.0.1:8765 by default)",
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="publish the run as ROS 2 topics as it happens (/clock, /<robot>/odom, "
        "/formation/markers; a process of its own: docs/ros2.md)",
    )
    p.add_argument(
        "--ros2-namespace", default="", metavar="NS", help="put the ROS 2 topics under /NS"
    )
    _add_view_ports(p)


def _add_roles(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """The processes of a run: ``formation plant``, ``agent`` and ``reference``."""
    for role, helptext in (
        ("plant", "run the plant process (dynamics, clock, barrier, trace) of a distributed run"),
        ("agent", "run one robot's controller process"),
        ("reference", "run the virtual-leader process"),
    ):
        p = sub.add_parser(role, help=helptext)
        _add_scenario(p)
        p.add_argument(
            "--run-id",
            default=None,
            help="the run's id; every process of a run uses the same (default: the scenario name)",
        )
        if role == "agent":
            p.add_argument("--robot", required=True, help="the robot this process controls")
            p.add_argument(
                "--restart-planned",
                action="store_true",
                help="run the controller as a child and start it again when the scenario's fault "
                "plan kills and restarts it (one process for the whole run, as a container is)",
            )
        if role == "plant":
            _add_run_dir(p)
            p.add_argument("--quiet", action="store_true", help="no progress line")
            p.add_argument(
                "--no-report", action="store_true", help="do not write summary and figures"
            )
            p.add_argument(
                "--start-timeout",
                type=float,
                default=None,
                help="seconds to wait for the next participant at the start (the plant), or "
                "for the plant (the others)",
            )
            p.add_argument(
                "--echo-fd",
                type=int,
                default=None,
                help="write what it says (progress, errors) to this open file descriptor too "
                "(a launcher's terminal), beside its stderr",
            )
        add_bus_arguments(p)


def _add_tools(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Around a run: ``router``, ``realnet``, ``secure``, ``compose``."""
    p = sub.add_parser("router", help="run a zenoh router (for containers and several hosts)")
    p.add_argument(
        "--until-run",
        default=None,
        metavar="RUN_ID",
        help="end once the run RUN_ID is over (its plant came and went, and then its other "
        "processes; at most 10 s after the plant): a router of one run ends with it",
    )
    add_bus_arguments(p)

    p = sub.add_parser(
        "realnet",
        help="run over a real network with real delay and loss (namespaces and an emulated link "
        "per robot; root)",
    )
    _add_scenario(p, optional=True)
    p.add_argument(
        "--delay-ms",
        type=float,
        default=20.0,
        help="one-way delay of each robot's link, each direction (default 20)",
    )
    p.add_argument(
        "--loss",
        type=float,
        default=0.0,
        help="packet loss probability of each link, each direction (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the emulator's packet drops")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="keep the scenario's lockstep clock (the result is then the deterministic one; "
        "default: free-running)",
    )
    _add_run_dir(p)
    p.add_argument("--no-report", action="store_true", help="do not write summary and figures")

    p = sub.add_parser(
        "secure",
        help="write a router's credentials (one user per process) and the graph's access-control "
        "rules",
    )
    _add_scenario(p)
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="directory for `credentials` (mode 0600) and `acl.json`",
    )
    p.add_argument(
        "--run-id", default=None, help="rules for this run's keys only (default: any run)"
    )

    p = sub.add_parser("compose", help="write the docker-compose file of a scenario")
    _add_scenario(p)
    p.add_argument("--out", type=Path, default=None, help="file to write (default: print)")
    p.add_argument(
        "--remote",
        default="",
        metavar="ID,ID,...",
        help="robots whose agents run on another host: written to OUT's .remote.yml sibling, "
        "clients of this host's router at $FORMATION_ROUTER",
    )


def _add_view_ports(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--view-port",
        type=port,
        default=8642,
        metavar="PORT",
        help="the page's port on 127.0.0.1 (default 8642; 0: any free one)",
    )
    p.add_argument(
        "--foxglove-port",
        type=port,
        default=8765,
        metavar="PORT",
        help="the Foxglove WebSocket server's port (default 8765, Foxglove's; 0: any free one)",
    )


def _add_analysis(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Scenarios and results: ``check``, ``report``, ``sweep``, ``export``."""
    p = sub.add_parser(
        "check", help="validate a scenario; print it resolved with the graph spectra"
    )
    _add_scenario(p)
    p.add_argument(
        "--resolved",
        action="store_true",
        help="print the resolved scenario and every eigenvalue past 20 robots too (by default a "
        "large formation's check prints its spectra's ends and the verdict)",
    )

    p = sub.add_parser("fmu", help="look into an FMU: `formation fmu inspect FILE.fmu`")
    fmu = p.add_subparsers(dest="fmu_command", required=True, metavar="inspect")
    q = fmu.add_parser(
        "inspect", help="print an FMU's variables and a suggested fmu_map for a scenario"
    )
    q.add_argument("file", type=Path, help="the .fmu file")

    p = sub.add_parser(
        "view", help="show a run in the browser: a finished one to replay, or one being written"
    )
    p.add_argument("run_dir", type=Path, help="the run directory (it holds trace.msgpack)")
    p.add_argument(
        "--foxglove",
        action="store_true",
        help="also serve it to Foxglove over its WebSocket protocol (ws://127.0.0.1:8765)",
    )
    p.add_argument("--no-page", action="store_true", help="do not serve the page (with --foxglove)")
    p.add_argument(
        "--no-browser", action="store_true", help="print the page's address, do not open a browser"
    )
    p.add_argument("--until-stdin-closes", action="store_true", help=argparse.SUPPRESS)
    _add_view_ports(p)

    p = sub.add_parser(
        "generate",
        help="write a scenario of many robots (a ring, or a random geometric graph) for scaling "
        "studies",
    )
    p.add_argument("graph", choices=["ring", "geometric"], help="the formation's graph")
    p.add_argument("robots", type=int, help="how many robots")
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default: 5)")
    p.add_argument(
        "--no-chords", action="store_true", help="ring: link only the next robot, not two"
    )
    p.add_argument(
        "--pinned",
        default=None,
        metavar="ID,ID,...",
        help="ring: the robots the reference pins, e.g. r1,r501 (default: every third)",
    )
    p.add_argument("--mean-degree", type=float, default=None, help="geometric: mean degree (6)")
    p.add_argument("--seed", type=int, default=None, help="geometric: where robots are drawn (0)")
    p.add_argument("--out", type=Path, default=None, help="a .json file to write (default: print)")

    p = sub.add_parser("report", help="write figures and summary of one or more runs")
    p.add_argument(
        "run_dirs", nargs="+", type=Path, help="run directories (several: compared in one figure)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="write here instead of into each run directory"
    )


def _add_sweep_and_export(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``formation sweep`` and ``export``."""
    p = sub.add_parser(
        "sweep", help="run a scenario over a grid of overrides and seeds; tables and plots"
    )
    _add_scenario(p)
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a swept key and its values (repeatable)",
    )
    p.add_argument("--seeds", type=int, default=None, help="run each grid point with seeds 0..N-1")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="sweep directory (default: runs/sweep-<scenario>-<time>)",
    )
    p.add_argument(
        "--layout",
        choices=["inprocess", "processes"],
        default="inprocess",
        help="how each run runs (default inprocess: the same results, fastest)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="parallel runs (default: the number of cores)"
    )
    p.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS|local:N",
        help="run on a dask.distributed cluster: a scheduler's address (tcp://HOST:8786), or "
        "local:N to start N worker processes here (docs/deployment.md)",
    )

    p = sub.add_parser("export", help="export a trace as CSV, Parquet and/or MCAP (Foxglove)")
    p.add_argument("run_dir", type=Path, help="the run directory (it holds trace.msgpack)")
    p.add_argument(
        "--csv", type=Path, default=None, help="write one row per tick and robot to this file"
    )
    p.add_argument(
        "--parquet", type=Path, default=None, help="write the same table as Parquet to this file"
    )
    p.add_argument(
        "--mcap",
        type=Path,
        default=None,
        help="write the run as an MCAP file of Foxglove's messages (poses, links, telemetry, "
        "events) to this file",
    )
