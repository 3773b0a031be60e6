"""``formation sweep``: a grid of runs, here or on a cluster; ``formation generate``: a scenario
of many robots."""

from __future__ import annotations

import argparse
import json
import math
import sys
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
        rest = "runs the rest" if exc.done < exc.total else "writes its tables and figures"
        say(f"\nformation sweep: {exc} (kept in {exc.out}: the same command {rest})", err=True)
        return 130
    print((out / "summary.md").read_text())
    failed = sum(r["status"] != "ok" for r in res["rows"])
    print(f"{len(res['rows'])} runs ({failed} failed); tables and figures in {out}")
    return 1 if failed else 0


def cmd_generate(args: argparse.Namespace) -> int:
    """Write a generated scenario (``formation.experiments.generate``) as JSON, checked by the
    loader first: every problem with the flags at once, and no file for a scenario that would
    not load."""
    from formation.experiments.generate import geometric_scenario, ring_scenario
    from scenarios import scenario_from_dict

    n, problems = args.robots, []
    least = 3 if args.graph == "ring" else 2
    if n < least:
        problems.append(f"a {args.graph} needs at least {least} robots (got {n})")
    if not args.duration > 0:
        problems.append(f"--duration must be > 0 s (got {args.duration:g})")
    pinned: list[int] | None = None
    if args.pinned is not None:
        if args.graph != "ring":
            problems.append("--pinned is for rings (a geometric graph pins one robot of each part)")
        ids = [x.strip() for x in args.pinned.split(",") if x.strip()]
        pinned = [int(x[1:]) - 1 for x in ids if x[:1] == "r" and x[1:].isdigit()]
        wrong = [x for x in ids if not (x[:1] == "r" and x[1:].isdigit() and 1 <= int(x[1:]) <= n)]
        if wrong or not ids:
            problems.append(
                f"--pinned {args.pinned}: robots are r1 ... r{n}"
                + (f" (not {', '.join(wrong)})" if wrong else "")
            )
    if args.graph != "ring" and args.no_chords:
        problems.append("--no-chords is for rings")
    if args.graph == "ring" and (args.mean_degree is not None or args.seed is not None):
        problems.append("--mean-degree and --seed are for geometric graphs")
    degree = 6.0 if args.mean_degree is None else args.mean_degree
    if not 0 < degree < math.inf:
        problems.append(f"--mean-degree must be a number > 0 (got {degree:g})")
    if args.seed is not None and args.seed < 0:
        problems.append(f"--seed must be >= 0 (got {args.seed})")
    if args.out is not None and args.out.suffix != ".json":
        problems.append(f"--out {args.out}: write a .json file (the loader reads it as it is)")
    if problems:
        raise ScenarioError(problems, "the command line")
    if args.graph == "ring":
        data = ring_scenario(n, duration_s=args.duration, chords=not args.no_chords, pinned=pinned)
    else:
        data = geometric_scenario(
            n, mean_degree=degree, seed=args.seed or 0, duration_s=args.duration
        )
    scenario = scenario_from_dict(data)  # (what is written loads: checked here)
    text = json.dumps(data, indent=1) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.write_text(text)
    say(
        f"wrote {args.out}: {scenario.name}, {n} robots, {len(scenario.graph.edges)} links, "
        f"{len(scenario.graph.pinned)} pinned; `formation check {args.out}`, `formation run "
        f"{args.out} --layout inprocess`",
        err=True,
    )
    return 0
