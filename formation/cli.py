"""The ``formation`` command: ``run`` (and ``realnet``) here, every other subcommand in the room
of what it does (``formation/<room>/commands.py``); their arguments: ``formation.parser``.

    formation run [SCENARIO] [--layout processes|inprocess] [--router] [--out RUN_DIR] [--set k=v]
    formation plant|agent|reference SCENARIO [bus flags]      the processes of a run, by hand
    formation router [bus flags]
    formation check SCENARIO | report RUN_DIR... | export RUN_DIR | sweep SCENARIO --grid ...
    formation compose | secure | realnet SCENARIO

Exit status: 0 on success, 1 when a run fails, 2 on bad input (scenario, flags, run dir).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from formation.deploy import commands as deploy_commands
from formation.experiments import commands as experiments_commands
from formation.observe import commands as observe_commands
from formation.parser import build_parser
from formation.ros2 import commands as ros2_commands
from formation.run import commands as run_commands
from formation.run.progress import say
from formation.run.signals import signals_interrupt
from primitives.errors import CosimError, OutputError, ScenarioError, TraceError

log = logging.getLogger("formation")


def cmd_run(args: argparse.Namespace) -> int:
    from formation.run.manifest import claim_run_dir, default_run_dir, new_run_id
    from formation.run.progress import Progress
    from scenarios import load_scenario

    paced = (
        []
        if args.realtime is None
        else ["run.clock=paced", f"run.realtime_factor={args.realtime!r}"]
    )
    scenario = load_scenario(args.scenario, [*args.overrides, *paced])
    for n in scenario.notes:
        print(f"note: {n}", file=sys.stderr)
    if args.tls is not None:
        from formation.run.security import tls_problems

        if problems := tls_problems(scenario, args.tls):
            raise ScenarioError(problems, f"--tls {args.tls}")
    if args.layout == "processes" and not args.force:
        from formation.run.sizing import refusal, ways_out

        if problems := refusal(scenario):  # (before anything is written or started)
            raise ScenarioError(
                problems, f"{scenario.name} as processes on this machine", ways_out(scenario)
            )
    run_id = new_run_id()
    run_dir = args.out or default_run_dir(scenario, run_id)
    claim_run_dir(run_dir, args.force)
    progress = Progress(scenario.time.dt_s, enabled=not args.quiet)
    print(
        f"running {scenario.name} ({len(scenario.robots)} robots, {scenario.time.ticks} ticks), "
        f"layout {args.layout}, into {run_dir}",
        file=sys.stderr,
    )
    ros2 = _start_ros2(run_dir, run_id, args)
    viewer = _start_viewer(run_dir, args)
    try:
        code = _run_and_report(scenario, run_dir, run_id, progress, args)
        if ros2 is not None:
            _let_finish(ros2, ROS2_LAST_TICKS_S)
        if viewer is not None and args.view and code not in (130, 143):  # (not after Ctrl-C)
            _until_stopped(viewer, "the view stays open until Ctrl-C")
    finally:
        for helper in (viewer, ros2):
            if helper is not None:
                helper.terminate()
                helper.wait(timeout=10)
    return code


def _until_stopped(viewer: Any, say: str) -> None:
    """Say ``say``, then wait for Ctrl-C or SIGTERM (or the viewer's end)."""
    import threading

    stop = threading.Event()
    sigs = (signal.SIGINT, signal.SIGTERM)
    before = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in sigs}
    print(say, file=sys.stderr, flush=True)
    try:
        while not stop.is_set() and viewer.poll() is None:
            stop.wait(0.2)
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


ROS2_LAST_TICKS_S = 10.0  # how long the ROS 2 publisher has, after the run, for its last ticks


def _let_finish(helper: Any, timeout_s: float) -> None:
    import subprocess

    with contextlib.suppress(subprocess.TimeoutExpired):
        helper.wait(timeout=timeout_s)


def _start_ros2(run_dir: Path, run_id: str, args: argparse.Namespace) -> Any:
    """``formation ros2 RUN_DIR --live`` in a process of its own (--ros2), in the run's ROS
    environment (``agents.ros2_env``)."""
    if not args.ros2:
        return None
    import importlib.util
    import subprocess

    from agents.ros2_env import need_rclpy, ros_environment
    from formation.run.process import PYTHON

    if importlib.util.find_spec("rclpy") is None:
        need_rclpy()  # (raises, saying how to install it)
    env = ros_environment(run_id, run_dir)
    cmd = [*PYTHON, "-m", "formation", "ros2", str(run_dir), "--live", "--until-stdin-closes"]
    if args.ros2_namespace:
        cmd += ["--namespace", args.ros2_namespace]
    print(
        f"ROS 2: publishing on domain {env['ROS_DOMAIN_ID']} "
        f"(ROS_AUTOMATIC_DISCOVERY_RANGE={env['ROS_AUTOMATIC_DISCOVERY_RANGE']})",
        file=sys.stderr,
    )
    return subprocess.Popen(cmd, start_new_session=True, stdin=subprocess.PIPE, env=env)


def _start_viewer(run_dir: Path, args: argparse.Namespace) -> Any:
    """``formation view`` on the run directory, in a process of its own (it reads the trace the
    plant writes; the run never waits for it), for --view and --foxglove."""
    if not (args.view or args.foxglove):
        return None
    import subprocess

    from formation.run.process import PYTHON

    cmd = [*PYTHON, "-m", "formation", "view", str(run_dir), "--view-port", str(args.view_port)]
    if args.foxglove:
        cmd += ["--foxglove", "--foxglove-port", str(args.foxglove_port)]
    if not args.view:
        cmd.append("--no-page")
    # its own session: a Ctrl-C that stops the run leaves the page; its stdin: it ends with this
    # process, however this one ends
    cmd.append("--until-stdin-closes")
    return subprocess.Popen(cmd, start_new_session=True, stdin=subprocess.PIPE)


def _run_and_report(
    scenario: Any, run_dir: Path, run_id: str, progress: Any, args: argparse.Namespace
) -> int:
    from formation.run.inprocess import run_inprocess

    if args.layout == "inprocess":
        try:
            with signals_interrupt():
                result = run_inprocess(scenario, run_dir, progress=progress, run_id=run_id)
        except KeyboardInterrupt as exc:
            from formation.files import read_manifest
            from formation.run.manifest import RunResult

            manifest = read_manifest(run_dir)
            result = RunResult(run_dir, "interrupted", manifest.get("error"), manifest)
            if not manifest:
                print(f"formation run: interrupted ({getattr(exc, 'signal', 'SIGINT')})")
                return 130
    else:
        from formation.run.processes import Wiring, run_processes

        result = run_processes(
            scenario,
            run_dir,
            progress=progress,
            run_id=run_id,
            quiet=args.quiet,
            wiring=Wiring(router=args.router, auth=args.auth, tls_dir=args.tls),
        )
    return _after_run(result, args)


def _after_run(result: Any, args: argparse.Namespace) -> int:
    """Report a finished run (unless --no-report); its exit status (not 0 if the report could
    not be written)."""
    from formation.observe.commands import report_runs

    unreported = False
    if not args.no_report:
        try:
            report_runs([result.run_dir], None, show=True)
        except OutputError as exc:
            say(f"formation {args.command}: the run's report could not be written: {exc}", True)
            unreported = True
        except TraceError as exc:
            say(f"no report: {exc}", err=True)
    if result.status == "interrupted":  # as a shell reports a signal: 128 + its number
        say(f"formation {args.command}: {result.error}; run directory: {result.run_dir}")
        return 128 + _signal_of(result.error or "").value
    if not result.ok:
        say(f"formation {args.command}: FAILED: {result.error}", err=True)
        return 1
    say(f"run directory: {result.run_dir}")
    return 1 if unreported else 0


def _signal_of(error: str) -> signal.Signals:
    """The stop signal an interrupted run's error names (SIGINT if none)."""
    for sig in (signal.SIGHUP, signal.SIGTERM, signal.SIGINT):
        if sig.name in error:
            return sig
    return signal.SIGINT


def cmd_realnet(args: argparse.Namespace) -> int:
    from formation.deploy.netemu import link_problems
    from formation.deploy.realnet import realnet_problems, run_realnet, size_problems
    from formation.run.manifest import claim_run_dir, default_run_dir, new_run_id
    from formation.run.sizing import refusal
    from scenarios import load_scenario

    flags, machine = link_problems(args.delay_ms, args.loss), realnet_problems()
    if flags or machine:
        where = [w for w, p in (("the command line", flags), ("this machine", machine)) if p]
        raise ScenarioError(flags + machine, " and ".join(where))
    overrides = list(args.overrides) + ([] if args.lockstep else ["run.clock=wall"])
    scenario = load_scenario(args.scenario, overrides)
    too_big = [] if args.force else refusal(scenario, peer_links=False)  # (all via the router)
    if problems := size_problems(scenario) + too_big:
        raise ScenarioError(
            problems,
            f"{scenario.name} over an emulated network on this machine",
            "Run it in one process with the link model of the same delay and loss "
            "(formation run --layout inprocess, docs/semantics.md), or emulate fewer robots"
            + (", or start them here anyway with --force." if too_big else "."),
        )
    run_dir = args.out or default_run_dir(scenario, new_run_id())
    claim_run_dir(run_dir, args.force)
    clock = "lockstep" if not scenario.run.free_running else "free-running"
    print(
        f"running {scenario.name} ({len(scenario.robots)} robots, {clock}) over links of "
        f"{args.delay_ms:g} ms and "
        f"{args.loss:g} loss, into {run_dir}",
        file=sys.stderr,
    )
    result = run_realnet(scenario, run_dir, args.delay_ms, args.loss, args.seed)
    return _after_run(result, args)


def cmd_plant(args: argparse.Namespace) -> int:
    """The plant process, its report written once its run is (unless ``--no-report``)."""
    from formation.observe.commands import report_runs
    from formation.run.commands import cmd_plant as plant

    quiet = bool(args.quiet)
    return plant(args, None if args.no_report else lambda d: report_runs([d], None, not quiet))


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "plant": cmd_plant,
    "agent": run_commands.cmd_agent,
    "reference": run_commands.cmd_reference,
    "run": cmd_run,
    "router": run_commands.cmd_router,
    "secure": run_commands.cmd_secure,
    "realnet": cmd_realnet,
    "compose": deploy_commands.cmd_compose,
    "sweep": experiments_commands.cmd_sweep,
    "generate": experiments_commands.cmd_generate,
    "check": run_commands.cmd_check,
    "fmu": run_commands.cmd_fmu,
    "report": observe_commands.cmd_report,
    "export": observe_commands.cmd_export,
    "view": observe_commands.cmd_view,
    "ros2": ros2_commands.cmd_ros2,
}


def run(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command; its exit status. (``formation.__main__`` calls it once
    the message path is chosen.)"""
    from formation.run.signals import die_with_launcher

    die_with_launcher()  # (a process a launcher started ends with it)
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        return COMMANDS[args.command](args)
    except ScenarioError as exc:
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return 2
    except TraceError as exc:
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return 2
    except CosimError as exc:
        print(f"formation {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"formation {args.command}: interrupted", file=sys.stderr)
        return 130
