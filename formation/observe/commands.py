"""The commands that look at a run: ``formation report``, ``export`` and ``view``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path


def report_runs(run_dirs: Sequence[Path], out: Path | None, show: bool) -> None:
    from formation.observe.report import report, summary_table

    summaries, written = report(run_dirs, out)
    if show:
        for s in summaries:
            print(summary_table(s))
        print(f"wrote {len(written)} figures and {len(summaries)} summary.json")


def cmd_report(args: argparse.Namespace) -> int:
    report_runs(args.run_dirs, args.out, show=True)
    return 0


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
    del trace  # (the MCAP export reads the file again a record at a time: the arrays can go)
    if args.mcap is not None:
        from formation.observe.foxglove import export_mcap

        n = export_mcap(Path(args.run_dir), args.mcap)
        print(f"wrote {n} messages to {args.mcap} (open it in Foxglove)")
    return 0
