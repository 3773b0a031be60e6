"""``formation sweep``: a grid of runs, here or on a cluster."""

from __future__ import annotations

import argparse
from pathlib import Path

from formation.run.progress import say
from primitives.errors import ScenarioError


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
            args.cluster if args.cluster is not None else args.workers,
        )
    except SweepInterrupted as exc:
        say(
            f"\nformation sweep: {exc} (kept in {exc.out}: the same command runs the rest)",
            err=True,
        )
        return 130
    print((out / "summary.md").read_text())
    failed = sum(r["status"] != "ok" for r in res["rows"])
    print(f"{len(res['rows'])} runs ({failed} failed); tables and figures in {out}")
    return 1 if failed else 0
