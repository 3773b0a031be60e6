"""``formation sweep``: a scenario over a grid of overrides and seeds.

    formation sweep ch3_consensus --grid network.delay=0,1,2,5,10 --grid network.loss=0,0.1,0.3 \\
        --seeds 3

Each run is an ordinary run directory under OUT/runs/, named by its grid point and the key of
its fully resolved scenario (resumable: a complete run of the same scenario is not run again; a
changed override is a new run). OUT/results.csv has one row per run (grid values, seed, metrics,
its directory relative to OUT); OUT/summary.csv
and OUT/summary.md one row per grid point with the mean and standard deviation over seeds;
OUT/figures/ heatmaps (two grid keys) or curves (one key) of the main metrics.
Runs go in parallel over the cores (spawned worker processes), in-process layout by default.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation.experiments.cluster import Job, progress_line, run_on_cluster
from formation.experiments.plots import plot_sweep
from formation.experiments.runs import (
    absolute,
    on_a_pool,
    run_one_safely,
    scenario_key,
    stored_result,
)
from formation.experiments.tables import summarize_points, write_tables
from primitives.errors import ScenarioError


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``key=v1,v2,...`` (or ``key=v1;v2`` when values hold commas) -> (key, [raw values])."""
    grid, problems = [], []
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.strip() or not values.strip():
            problems.append(f"--grid {item!r}: expected key=v1,v2,...")
            continue
        parts = values.split(";") if ";" in values else values.split(",")
        grid.append((key.strip(), [v.strip() for v in parts if v.strip()]))
    keys = [k for k, _ in grid]
    for k in {k for k in keys if keys.count(k) > 1}:
        problems.append(f"--grid {k}: given twice")
    if problems:
        raise ScenarioError(problems, "sweep")
    return grid


@dataclass(frozen=True)
class Point:
    values: tuple[tuple[str, str], ...]
    seed: int | None

    @property
    def overrides(self) -> list[str]:
        out = [f"{k}={v}" for k, v in self.values]
        if self.seed is not None:
            out.append(f"seed={self.seed}")
        return out

    @property
    def slug(self) -> str:
        s = "_".join(f"{k.split('.')[-1]}={v}" for k, v in self.values) or "base"
        s = re.sub(r"[^A-Za-z0-9_.=+-]", "", s)
        return s + (f"/seed-{self.seed}" if self.seed is not None else "")


def points(grid: Sequence[tuple[str, list[str]]], seeds: int | None) -> list[Point]:
    combos = itertools.product(*[[(k, v) for v in vs] for k, vs in grid]) if grid else [()]
    seed_list: list[int | None] = list(range(seeds)) if seeds else [None]
    return [Point(tuple(c), s) for c in combos for s in seed_list]


def what_the_seed_drives(scenario: Any) -> list[str] | None:
    """What of ``scenario`` the seed changes (empty: nothing; None: cannot tell, a law of the
    user's that does not say whether it draws from the seed, with ``SEEDED``)."""
    from scenarios.controllers import law_directory, resolve_entry_point

    out = []
    if "initial" in scenario.raw and any(
        isinstance(r, dict) and r.get("initial") is None for r in scenario.raw.get("robots", [])
    ):
        out.append("the initial poses ([initial])")
    net = scenario.network
    if any(
        s.delay.kind in ("uniform", "geometric", "table") or s.loss.kind != "none"
        for s in (net.default, *net.links.values())
    ):
        out.append("the network's delays and losses")
    unknown = False
    for law in sorted({r.controller.law for r in scenario.robots}):
        try:
            cls = resolve_entry_point(law, law_directory(scenario))
        except Exception:  # noqa: BLE001 - the scenario check has already said what is wrong
            unknown = True
            continue
        seeded = getattr(cls, "SEEDED", None)
        if seeded:
            out.append(f"{law}'s random draws")
        elif seeded is None and not law.startswith("agents."):
            unknown = True
    return None if unknown and not out else out


def run_sweep(
    scenario_arg: str,
    grid_items: Sequence[str],
    seeds: int | None,
    out: Path,
    base_overrides: Sequence[str] = (),
    layout: str = "inprocess",
    where: int | str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the sweep where ``where`` says: on this machine's cores (None: all of them, one for
    the processes layout), on that many workers here (a number), or on the dask cluster at that
    address (``tcp://...``, or ``local:N`` to start one); returns {"rows": per-run rows,
    "summary": per-point rows}."""
    grid = parse_grid(grid_items)
    pts = points(grid, seeds)
    _check_points(scenario_arg, pts, seeds, base_overrides)
    out.mkdir(parents=True, exist_ok=True)
    jobs, results, todo = _jobs(scenario_arg, pts, out, base_overrides, layout)
    t0 = time.monotonic()
    done = len(jobs) - len(todo)

    def finished(i: int, res: dict[str, Any]) -> None:
        nonlocal done
        results[i] = res
        done += 1
        if res["status"] != "ok":
            print(
                f"\nrun {pts[i].slug} failed ({res['status']}): {res.get('error')} "
                f"[overrides: {' '.join(jobs[i].overrides) or 'none'}]",
                file=sys.stderr,
            )
        if progress:
            progress_line(done, len(jobs), t0)

    try:
        _execute(jobs, todo, out, finished, where)
        if progress:
            sys.stderr.write("\n")
        rows = _rows(pts, jobs, results, out)
        summary = summarize_points(rows, [k for k, _ in grid])
        write_tables(out, rows, summary, [k for k, _ in grid])
        plot_sweep(out, summary, grid)
    except KeyboardInterrupt:  # (its runs, or its tables and figures once they are all done)
        raise SweepInterrupted(done, len(jobs), out) from None
    return {"rows": rows, "summary": summary}


def _check_points(
    scenario_arg: str, pts: Sequence[Point], seeds: int | None, base_overrides: Sequence[str]
) -> None:
    """Every grid point's scenario valid (all problems at once); a warning where the seeds
    cannot differ."""
    from scenarios import load_scenario

    problems = []
    seedless = True  # no grid point has anything the seed draws
    for p in pts[: max(1, len(pts) // max(1, seeds or 1))] if seeds else pts:  # (each point once)
        try:
            point = load_scenario(scenario_arg, [*base_overrides, *p.overrides])
        except ScenarioError as exc:
            problems += [f"grid point {p.slug.split('/')[0]}: {x}" for x in exc.problems]
            continue
        seedless = seedless and seeds is not None and what_the_seed_drives(point) == []
    if problems:
        raise ScenarioError(sorted(set(problems)), str(scenario_arg))
    if seeds and seeds > 1 and seedless:
        print(
            f"warning: --seeds {seeds}: nothing in this scenario depends on the seed (its initial "
            "poses are written out, its network draws nothing, its laws draw nothing), so the "
            f"{seeds} runs of each grid point will be identical. Draw the initial poses from the "
            "seed with an [initial] table (README, 'Sweeps').",
            file=sys.stderr,
        )


def _jobs(
    scenario_arg: str, pts: Sequence[Point], out: Path, base_overrides: Sequence[str], layout: str
) -> tuple[list[Job], list[dict[str, Any]], list[int]]:
    """Each point's job (its run directory named by the point and its resolved scenario's
    key), the results already stored (a sweep resumed), and the indices still to run."""
    from scenarios import load_scenario

    jobs: list[Job] = []
    results: list[dict[str, Any]] = []
    todo = []
    for i, p in enumerate(pts):
        overrides = [*base_overrides, *p.overrides]
        key = scenario_key(load_scenario(scenario_arg, overrides))
        run_dir = out / "runs" / f"{p.slug}@{key}"
        jobs.append(Job(str(scenario_arg), overrides, str(run_dir), layout))
        stored = stored_result(run_dir, key)  # resumed here, for a cluster too
        results.append(stored or {})
        if stored is None:
            todo.append(i)
    return jobs, results, todo


def _execute(
    jobs: Sequence[Job],
    todo: Sequence[int],
    out: Path,
    finished: Callable[[int, dict[str, Any]], None],
    where: int | str | None,
) -> None:
    """Run the jobs ``todo`` on the cluster, on a pool of ``workers``, or here one by one."""
    from scenarios import load_scenario

    if isinstance(where, str):
        resolved = [  # (for workers that cannot see the scenario's file)
            json.dumps(load_scenario(jobs[i].scenario, jobs[i].overrides).to_dict()) for i in todo
        ]
        run_on_cluster(
            [absolute(jobs[i]) for i in todo],
            resolved,
            where,
            out,
            run_one_safely,
            lambda j, res: finished(todo[j], res),
        )
        return
    processes = bool(jobs) and jobs[0].layout == "processes"
    workers = where or (1 if processes else max(1, os.cpu_count() or 1))
    if workers == 1:  # (here: a Ctrl-C stops the run in progress as it stops any run)
        for i in todo:
            finished(i, run_one_safely(jobs[i]))
    else:
        on_a_pool(workers, [(i, jobs[i]) for i in todo], finished)


def _rows(
    pts: Sequence[Point], jobs: Sequence[Job], results: Sequence[dict[str, Any]], out: Path
) -> list[dict[str, Any]]:
    """One row per run: its point, seed, status, directory and every metric any run has (in
    order; a failed run's NaN)."""
    metric_names: dict[str, None] = {}
    for res in results:
        metric_names.update(dict.fromkeys(res["metrics"]))
    rows: list[dict[str, Any]] = []
    for p, job, res in zip(pts, jobs, results):
        row: dict[str, Any] = {k: v for k, v in p.values}
        row["seed"] = p.seed
        row["status"] = res["status"]
        row["run_dir"] = str(Path(job.run_dir).relative_to(out))  # (the sweep moves whole)
        row.update({m: res["metrics"].get(m, math.nan) for m in metric_names})
        rows.append(row)
    return rows


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the runs done are kept (the same command resumes the rest)."""

    def __init__(self, done: int, total: int, out: Path) -> None:
        super().__init__(f"interrupted after {done} of {total} runs")
        self.done, self.total, self.out = done, total, out
