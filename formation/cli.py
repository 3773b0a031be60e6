"""The ``formation`` command: one function per subcommand (its arguments: ``formation.parser``).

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
import dataclasses
import json
import logging
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bus.cli import bus_config_from_args
from formation.parser import build_parser
from primitives.errors import CosimError, OutputError, ScenarioError, TraceError

if TYPE_CHECKING:
    from bus.config import BusConfig
    from scenarios.schema import Scenario

log = logging.getLogger("formation")


def cmd_check(args: argparse.Namespace) -> int:
    from scenarios import graph as graphs
    from scenarios import load_scenario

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
    print(json.dumps(scenario.to_dict(), indent=2))
    for n in scenario.notes:
        print(f"note: {n}")
    if fmus is not None:
        _print_fmu_check(fmus)
    sp = graphs.spectra(scenario.ids, scenario.graph.edges, scenario.graph.pinned)
    some = len(scenario.ids) > graphs.DENSE_MAX  # (then the two smallest and the largest)
    label = "extreme eigenvalues" if some else "eigenvalues"
    print(f"{label} of L:     " + " ".join(f"{x:.4f}" for x in sp.laplacian))
    if scenario.graph.pinned:
        print(f"{label} of L + B: " + " ".join(f"{x:.4f}" for x in sp.h))
        print(f"lambda_min(L + B) = {sp.lambda_min_h:.4f}")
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


def cmd_run(args: argparse.Namespace) -> int:
    from formation.run.inprocess import claim_run_dir, default_run_dir, new_run_id
    from formation.run.progress import Progress
    from scenarios import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    for n in scenario.notes:
        print(f"note: {n}", file=sys.stderr)
    if args.tls is not None:
        from formation.run.security import tls_problems

        if problems := tls_problems(scenario, args.tls):
            raise ScenarioError(problems, f"--tls {args.tls}")
    run_id = new_run_id()
    run_dir = args.out or default_run_dir(scenario, run_id)
    claim_run_dir(run_dir, args.force)
    progress = Progress(scenario.time.dt_s, enabled=not args.quiet)
    print(
        f"running {scenario.name} ({len(scenario.robots)} robots, {scenario.time.ticks} ticks), "
        f"layout {args.layout}, into {run_dir}",
        file=sys.stderr,
    )
    viewer = _start_viewer(run_dir, args)
    try:
        code = _run_and_report(scenario, run_dir, run_id, progress, args)
        if viewer is not None and args.view and code not in (130, 143):  # (not after Ctrl-C)
            _until_stopped(viewer, "the view stays open until Ctrl-C")
    finally:
        if viewer is not None:
            viewer.terminate()
            viewer.wait(timeout=10)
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
            with _signals_interrupt():
                result = run_inprocess(scenario, run_dir, progress=progress, run_id=run_id)
        except KeyboardInterrupt as exc:
            from formation.run.inprocess import RunResult, read_manifest

            manifest = read_manifest(run_dir)
            result = RunResult(run_dir, "interrupted", manifest.get("error"), manifest)
            if not manifest:
                print(f"formation run: interrupted ({getattr(exc, 'signal', 'SIGINT')})")
                return 130
    else:
        from formation.run.processes import run_processes

        result = run_processes(
            scenario,
            run_dir,
            progress=progress,
            run_id=run_id,
            quiet=args.quiet,
            router=args.router,
            auth=args.auth,
            tls_dir=args.tls,
        )
    return _after_run(result, args)


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP raise ``Interrupted`` in this process (as Ctrl-C raises
    KeyboardInterrupt), so that a run in this process ends its trace and writes its manifest
    however it is stopped (a closed terminal, a dropped SSH session: SIGHUP)."""
    from formation.run.inprocess import Interrupted
    from formation.run.process import terminal_gone

    def handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGHUP:
            terminal_gone()
        raise Interrupted(signal.Signals(signum).name)

    before = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler_before in before.items():
            signal.signal(sig, handler_before)


def _after_run(result: Any, args: argparse.Namespace) -> int:
    """Report a finished run (unless --no-report); its exit status (not 0 if the report could
    not be written)."""
    unreported = False
    if not args.no_report:
        try:
            _report([result.run_dir], None, show=True)
        except OutputError as exc:
            _say(f"formation {args.command}: the run's report could not be written: {exc}", True)
            unreported = True
        except TraceError as exc:
            _say(f"no report: {exc}", err=True)
    if result.status == "interrupted":  # as a shell reports a signal: 128 + its number
        _say(f"formation {args.command}: {result.error}; run directory: {result.run_dir}")
        return 128 + _signal_of(result.error or "").value
    if not result.ok:
        _say(f"formation {args.command}: FAILED: {result.error}", err=True)
        return 1
    _say(f"run directory: {result.run_dir}")
    return 1 if unreported else 0


def _signal_of(error: str) -> signal.Signals:
    """The stop signal an interrupted run's error names (SIGINT if none)."""
    for sig in (signal.SIGHUP, signal.SIGTERM, signal.SIGINT):
        if sig.name in error:
            return sig
    return signal.SIGINT


def _say(text: str, err: bool = False) -> None:
    """Print, where there is still somewhere to print to (a terminal may have hung up)."""
    with contextlib.suppress(OSError, ValueError):
        print(text, file=sys.stderr if err else sys.stdout, flush=True)


def _report(run_dirs: Sequence[Path], out: Path | None, show: bool) -> None:
    from formation.observe.report import report, summary_table

    summaries, written = report(run_dirs, out)
    if show:
        for s in summaries:
            print(summary_table(s))
        print(f"wrote {len(written)} figures and {len(summaries)} summary.json")


def cmd_fmu(args: argparse.Namespace) -> int:
    from plant.fmu.inspect import describe

    sys.stdout.write(describe(args.file))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    _report(args.run_dirs, args.out, show=True)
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


def cmd_realnet(args: argparse.Namespace) -> int:
    from formation.deploy.netemu import link_problems
    from formation.deploy.realnet import realnet_problems, run_realnet
    from formation.run.inprocess import claim_run_dir, default_run_dir, new_run_id
    from scenarios import load_scenario

    if problems := link_problems(args.delay_ms, args.loss) + realnet_problems():
        raise ScenarioError(problems, "formation realnet")
    overrides = list(args.overrides) + ([] if args.lockstep else ["run.clock=wall"])
    scenario = load_scenario(args.scenario, overrides)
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


def cmd_compose(args: argparse.Namespace) -> int:
    from formation.deploy.compose import compose_files, remote_path
    from scenarios import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    remote = [r.strip() for r in args.remote.split(",") if r.strip()]
    unknown = [r for r in remote if r not in scenario.ids]
    if unknown:
        raise ScenarioError(
            [f"--remote {r!r}: no such robot (robots: {', '.join(scenario.ids)})" for r in unknown],
            str(args.scenario),
        )
    if remote and args.out is None:
        raise ScenarioError(["--remote writes two files: give --out FILE"], "formation compose")
    remote_file = remote_path(args.out).name if args.out is not None else ""
    text, second = compose_files(scenario, args.scenario, args.overrides, remote, remote_file)
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    if second is not None:
        remote_path(args.out).write_text(second)
        print(f"wrote {remote_path(args.out)} (its agents: {', '.join(remote)})", file=sys.stderr)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    import datetime as dt

    from formation.experiments.sweep import run_sweep
    from scenarios import load_scenario

    if not args.grid:
        raise ScenarioError(["give at least one --grid key=v1,v2,..."], "sweep")
    if args.seeds is not None and args.seeds < 1:
        raise ScenarioError([f"--seeds must be >= 1 (got {args.seeds})"], "sweep")
    base = load_scenario(args.scenario, args.overrides)
    out = args.out or Path(base.output.dir) / f"sweep-{base.name}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    if args.cluster is not None and args.cluster.startswith("local:"):
        n = args.cluster.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ScenarioError(
                [f"--cluster {args.cluster}: local:N needs N >= 1 workers"], "sweep"
            )
    from formation.experiments.sweep import SweepInterrupted

    try:
        res = run_sweep(
            args.scenario,
            args.grid,
            args.seeds,
            out,
            args.overrides,
            args.layout,
            args.workers,
            cluster=args.cluster,
        )
    except SweepInterrupted as exc:
        _say(
            f"\nformation sweep: {exc} (kept in {exc.out}: the same command runs the rest)",
            err=True,
        )
        return 130
    print((out / "summary.md").read_text())
    failed = sum(r["status"] != "ok" for r in res["rows"])
    print(f"{len(res['rows'])} runs ({failed} failed); tables and figures in {out}")
    return 1 if failed else 0


def cmd_view(args: argparse.Namespace) -> int:
    from formation.observe.page import serve

    return serve(
        args.run_dir,
        page_port=None if args.no_page else args.view_port,
        foxglove_port=args.foxglove_port if args.foxglove else None,
        open_browser=not args.no_browser,
        until_stdin_closes=args.until_stdin_closes,
    )


def cmd_export(args: argparse.Namespace) -> int:
    from formation.observe.export import export_csv, export_parquet
    from plant.trace import Trace

    if args.csv is None and args.parquet is None and args.mcap is None:
        print(
            "formation export: give --csv FILE, --parquet FILE and/or --mcap FILE", file=sys.stderr
        )
        return 2
    trace = Trace.load(args.run_dir)
    if trace.note:
        print(f"warning: {trace.note}", file=sys.stderr)
    if len(trace.t) == 0:
        print(
            f"formation export: {args.run_dir} holds no tick (the run stopped before its first: "
            f"{(trace.end or {}).get('reason') or 'no end record'}): nothing to export",
            file=sys.stderr,
        )
        return 1
    if trace.end is None:
        print(
            f"warning: the run is incomplete (no end record): {len(trace.t)} ticks exported",
            file=sys.stderr,
        )
    elif trace.end.get("status") != "ok":
        print(
            f"warning: the run was {trace.end.get('status')} at tick {trace.end.get('k')}: "
            f"{trace.end.get('reason')}",
            file=sys.stderr,
        )
    if args.csv is not None:
        n = export_csv(trace, args.csv)
        print(f"wrote {n} rows to {args.csv}")
    if args.parquet is not None:
        n = export_parquet(trace, args.parquet)
        print(f"wrote {n} rows to {args.parquet}")
    if args.mcap is not None:
        from formation.observe.foxglove import export_mcap

        n = export_mcap(Path(args.run_dir), args.mcap)
        print(f"wrote {n} messages to {args.mcap} (open it in Foxglove)")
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


def cmd_plant(args: argparse.Namespace) -> int:
    from formation.run.inprocess import claim_run_dir, default_run_dir
    from formation.run.process import echo_to, plant_main
    from formation.run.progress import Progress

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
    after = None if args.no_report else (lambda d: _report([d], None, show=not args.quiet))
    return plant_main(scenario, run_dir, run_id, bus, progress, after=after)


def cmd_agent(args: argparse.Namespace) -> int:
    from formation.run.process import agent_main

    scenario, run_id, bus = _role_setup(args)
    if args.robot not in scenario.ids:
        raise ScenarioError(
            [f"--robot {args.robot!r}: no such robot (robots: {', '.join(scenario.ids)})"],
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


COMMANDS = {
    "plant": cmd_plant,
    "agent": cmd_agent,
    "reference": cmd_reference,
    "run": cmd_run,
    "router": cmd_router,
    "secure": cmd_secure,
    "realnet": cmd_realnet,
    "compose": cmd_compose,
    "sweep": cmd_sweep,
    "check": cmd_check,
    "fmu": cmd_fmu,
    "report": cmd_report,
    "export": cmd_export,
    "view": cmd_view,
}


def run(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command; its exit status. (``formation.__main__`` calls it once
    the message path is chosen.)"""
    from formation.run.process import die_with_launcher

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
