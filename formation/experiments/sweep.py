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

import csv
import hashlib
import itertools
import json
import math
import multiprocessing as mp
import os
import re
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation.experiments.cluster import Job, failed_run, progress_line, run_on_cluster
from formation.files import write_atomic
from primitives.errors import ScenarioError

MAIN_METRICS = (
    "pattern_m_max_last_quarter",
    "centroid_m_max_last_quarter",
    "settling_pattern_m_s",
    "disagreement_final",
)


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


def scenario_key(scenario: Any) -> str:
    """What identifies a run: its fully resolved scenario (every default, override and seed),
    hashed. Each run's directory carries it in its name and in ``sweep-key``: a changed
    override is a new run in a new directory, never a stale result."""
    text = json.dumps(scenario.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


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


KEY_FILE = "sweep-key"  # in each run directory: the key of the scenario it ran


def _run_one(args: Job) -> dict[str, Any]:
    """Worker: one run (in its own process), its summary and metrics; a complete run of the
    same resolved scenario already in ``run_dir`` is reused."""
    scenario_arg, overrides, run_dir, layout = args
    from formation.observe.metrics import summarize
    from formation.observe.report import SUMMARY_FILE
    from formation.run.inprocess import run_inprocess
    from plant.trace import Trace
    from scenarios import load_scenario

    out = Path(run_dir)
    scenario = load_scenario(scenario_arg, overrides)
    key = scenario_key(scenario)
    summary_file = out / SUMMARY_FILE
    key_file = out / KEY_FILE
    if (done := stored_result(out, key)) is not None:
        return done
    if out.exists():  # this scenario's run, cut short: start it afresh
        shutil.rmtree(out)
    if layout == "processes":
        from formation.run.processes import run_processes

        result = run_processes(scenario, out, quiet=True)
        if result.status == "interrupted":  # (a stop signal: the sweep stops, its runs kept)
            raise KeyboardInterrupt(result.error)
    else:
        result = run_inprocess(scenario, out)
    summary = summarize(Trace.load(out))
    write_atomic(summary_file, json.dumps(summary.to_dict(), indent=2) + "\n", "the summary")
    write_atomic(key_file, key + "\n", "the sweep key")  # last: a run cut short is run again
    return {
        "run_dir": run_dir,
        "metrics": summary.sweep_metrics(),
        "status": result.status,
        "error": result.error,
        "cached": False,
    }


def stored_result(run_dir: Path, key: str) -> dict[str, Any] | None:
    """The result of a complete run of the scenario ``key`` stored in ``run_dir``, or None."""
    from formation.observe.report import SUMMARY_FILE
    from formation.observe.summary import Summary

    summary_file, key_file = run_dir / SUMMARY_FILE, run_dir / KEY_FILE
    try:
        if key_file.read_text().strip() != key:
            return None
        summary = json.loads(summary_file.read_text())
    except (OSError, ValueError):
        return None
    if not summary.get("complete"):
        return None
    return {
        "run_dir": str(run_dir),
        "metrics": Summary.from_dict(summary).sweep_metrics(),
        "status": "ok",
        "cached": True,
    }


def run_sweep(
    scenario_arg: str,
    grid_items: Sequence[str],
    seeds: int | None,
    out: Path,
    base_overrides: Sequence[str] = (),
    layout: str = "inprocess",
    workers: int | None = None,
    progress: bool = True,
    cluster: str | None = None,
) -> dict[str, Any]:
    """Run the sweep (on this machine's cores, or on the dask cluster at ``cluster``, which may
    be ``local:N``); returns {"rows": per-run rows, "summary": per-point rows}."""
    from scenarios import load_scenario

    grid = parse_grid(grid_items)
    pts = points(grid, seeds)
    problems = []
    seedless = True  # no grid point has anything the seed draws
    for p in (
        pts[: max(1, len(pts) // max(1, seeds or 1))] if seeds else pts
    ):  # validate each grid point once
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
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[Job] = []
    keys: list[str] = []
    for p in pts:  # a run's directory is named by its point and its resolved scenario's key
        overrides = [*base_overrides, *p.overrides]
        key = scenario_key(load_scenario(scenario_arg, overrides))
        keys.append(key)
        jobs.append(
            Job(str(scenario_arg), overrides, str(out / "runs" / f"{p.slug}@{key}"), layout)
        )
    results: list[dict[str, Any]] = [{}] * len(jobs)
    todo = []
    for i, (job, key) in enumerate(zip(jobs, keys)):
        stored = stored_result(Path(job.run_dir), key)  # resumed here, for a cluster too
        if stored is None:
            todo.append(i)
        else:
            results[i] = stored
    t0 = time.monotonic()
    done = len(jobs) - len(todo)

    def finished(i: int, res: dict[str, Any]) -> None:
        nonlocal done
        results[i] = res
        done += 1
        if res["status"] != "ok":
            print(
                f"\nrun {pts[i].slug} failed ({res['status']}): {res.get('error')} "
                f"[overrides: {' '.join(jobs[i][1]) or 'none'}]",
                file=sys.stderr,
            )
        if progress:
            progress_line(done, len(jobs), t0)

    if cluster is not None:
        resolved = [
            json.dumps(load_scenario(scenario_arg, jobs[i][1]).to_dict()) for i in todo
        ]  # (for workers that cannot see the scenario's file)
        run_on_cluster(
            [_absolute(jobs[i]) for i in todo],
            resolved,
            cluster,
            out,
            run_one_safely,
            lambda j, res: finished(todo[j], res),
        )
    else:
        workers = workers or (1 if layout == "processes" else max(1, os.cpu_count() or 1))
        try:
            if workers == 1:  # (here: a Ctrl-C stops the run in progress as it stops any run)
                for i in todo:
                    finished(i, run_one_safely(jobs[i]))
            else:
                _on_a_pool(workers, [(i, jobs[i]) for i in todo], finished)
        except KeyboardInterrupt:
            raise SweepInterrupted(done, len(jobs), out) from None
    if progress:
        sys.stderr.write("\n")
    metric_names: dict[str, None] = {}  # every metric any run has, in order: a failed run's NaN
    for res in results:
        metric_names.update(dict.fromkeys(res["metrics"]))
    rows: list[dict[str, Any]] = []
    for p, res in zip(pts, results):
        row: dict[str, Any] = {k: v for k, v in p.values}
        row["seed"] = p.seed
        row["status"] = res["status"]
        row["run_dir"] = str(Path(jobs[len(rows)][2]).relative_to(out))  # (the sweep moves whole)
        row.update({m: res["metrics"].get(m, math.nan) for m in metric_names})
        rows.append(row)
    summary = summarize_points(rows, [k for k, _ in grid])
    write_tables(out, rows, summary, [k for k, _ in grid])
    plot_sweep(out, summary, grid)
    return {"rows": rows, "summary": summary}


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the runs done are kept (the same command resumes the rest)."""

    def __init__(self, done: int, total: int, out: Path) -> None:
        super().__init__(f"interrupted after {done} of {total} runs")
        self.done, self.total, self.out = done, total, out


def _on_a_pool(
    workers: int, items: list[tuple[int, Job]], finished: Callable[[int, dict[str, Any]], None]
) -> None:
    """The runs on a pool of worker processes; on Ctrl-C, each worker's run is stopped (a stop
    signal: a run in processes stops them in order), and what does not end is killed."""
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers, initializer=_leave_ctrl_c_to_the_sweep)
    try:
        for i, res in pool.imap_unordered(_indexed, items):
            finished(i, res)
    except KeyboardInterrupt:
        procs = list(getattr(pool, "_pool", []))
        for proc in procs:
            if proc.is_alive() and proc.pid is not None:
                os.kill(proc.pid, signal.SIGTERM)
        end = time.monotonic() + 10
        for proc in procs:
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.kill()
        pool.terminate()
        pool.join()
        raise
    pool.close()
    pool.join()


def _leave_ctrl_c_to_the_sweep() -> None:
    """A pool worker does not take a terminal's Ctrl-C: the sweep stops its workers itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _absolute(job: Job) -> Job:
    """The job with its scenario file's and run directory's paths absolute (a worker's working
    directory is its own)."""
    scenario, overrides, run_dir, layout = job
    if Path(scenario).is_file():
        scenario = str(Path(scenario).resolve())
    return Job(scenario, overrides, str(Path(run_dir).resolve()), layout)


def run_one_safely(job: Job) -> dict[str, Any]:
    """One run; one that raises is a failed result (its error), not the end of the sweep."""
    try:
        return _run_one(job)
    except Exception as exc:  # noqa: BLE001 - any error of one run: reported, the others go on
        return failed_run(job, exc)


def _indexed(item: tuple[int, Job]) -> tuple[int, dict[str, Any]]:
    i, job = item
    return i, run_one_safely(job)


def summarize_points(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Mean and standard deviation over seeds of every metric, per grid point."""
    import numpy as np

    groups: dict[tuple[str, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(str(r[k]) for k in keys), []).append(r)
    metrics = [k for k in rows[0] if k not in (*keys, "seed", "status", "run_dir")] if rows else []
    out = []
    for gk, rs in groups.items():
        row: dict[str, Any] = dict(zip(keys, gk))
        row["runs"] = len(rs)
        row["failed"] = sum(r["status"] != "ok" for r in rs)
        for m in metrics:
            vals = np.array([float(r.get(m, math.nan)) for r in rs])
            finite = vals[np.isfinite(vals)]
            row[f"{m}_mean"] = float(finite.mean()) if len(finite) else math.nan
            row[f"{m}_std"] = (
                float(finite.std()) if len(finite) > 1 else 0.0 if len(finite) else math.nan
            )
            row[f"{m}_never"] = int(len(vals) - len(finite))
        out.append(row)
    return out


def write_tables(
    out: Path,
    rows: Sequence[dict[str, Any]],
    summary: Sequence[dict[str, Any]],
    keys: Sequence[str],
) -> None:
    for name, data in (("results.csv", rows), ("summary.csv", summary)):
        with open(out / name, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(data[0]))
            w.writeheader()
            w.writerows(data)
    shown = [m for m in MAIN_METRICS if f"{m}_mean" in summary[0]]
    lines = [
        "| " + " | ".join([*keys, "runs", *shown]) + " |",
        "|" + "---|" * (len(keys) + 1 + len(shown)),
    ]
    for r in summary:
        cells = [str(r[k]) for k in keys] + [str(r["runs"])]
        for m in shown:
            mean, std, never = r[f"{m}_mean"], r[f"{m}_std"], r[f"{m}_never"]
            cell = "never" if not math.isfinite(mean) else f"{mean:.4g} ± {std:.2g}"
            if never and math.isfinite(mean):
                cell += f" ({never} never)"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")


# a swept key's words and unit, for the figures' axes (others are shown as they are written)
KEY_LABELS = {
    "network.delay": "delay (ticks)",
    "network.delay_s": "delay (s)",
    "network.loss": "loss probability",
    "network.range_m": "range (m)",
    "controller.alpha": "alpha",
    "time.dt_s": "time step (s)",
    "seed": "seed",
}
# a metric's words, from its name's parts: what it measures, where, its unit
METRIC_WORDS = {
    "pattern_m": "pattern error (m)",
    "centroid_m": "centroid error (m)",
    "heading_rad": "heading error (rad)",
    "turn_rate_radps": "turn-rate error (rad/s)",
    "peak_abs_v_mps": "peak |v| (m/s)",
    "peak_abs_w_radps": "peak |w| (rad/s)",
    "decay_rate": "decay rate of the pattern error (1/s)",
}
WHERE = {"_final": "final", "_max_last_quarter": "largest in the last quarter"}


def axis_label(key: str) -> str:
    return KEY_LABELS.get(key, key)


def metric_label(metric: str) -> str:
    """``pattern_m_max_last_quarter`` -> ``pattern error (m), largest in the last quarter``."""
    for suffix, where in WHERE.items():
        if metric.endswith(suffix) and metric[: -len(suffix)] in METRIC_WORDS:
            return f"{METRIC_WORDS[metric[: -len(suffix)]]}, {where}"
    if metric.startswith("settling_") and metric.endswith("_s"):
        what = METRIC_WORDS.get(metric[len("settling_") : -2] + "_m", metric[9:-2])
        return f"settling time of the {what.split(' (')[0]} (s)"
    return METRIC_WORDS.get(metric, metric)


def plot_sweep(
    out: Path, summary: Sequence[dict[str, Any]], grid: Sequence[tuple[str, list[str]]]
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    written = []
    shown = [
        m
        for m in MAIN_METRICS
        if f"{m}_mean" in summary[0] and any(math.isfinite(r[f"{m}_mean"]) for r in summary)
    ]
    if len(grid) == 1:
        ((k, vs),) = grid
        x = np.arange(len(vs))
        for m in shown:
            fig, ax = plt.subplots(figsize=(7, 4))
            mean = [next(r for r in summary if r[k] == v)[f"{m}_mean"] for v in vs]
            std = [next(r for r in summary if r[k] == v)[f"{m}_std"] for v in vs]
            ax.errorbar(x, mean, yerr=std, marker="o", capsize=3)
            ax.set_xticks(x, vs)
            ax.set_xlabel(axis_label(k))
            ax.set_ylabel(metric_label(m))
            if all(v > 0 for v in mean if math.isfinite(v)):
                ax.set_yscale("log")
            ax.grid(True, lw=0.3)
            fig.tight_layout()
            p = figs / f"curve_{m}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)
    elif len(grid) >= 2:
        (k1, v1), (k2, v2) = grid[0], grid[1]
        for m in shown:
            z = np.full((len(v2), len(v1)), np.nan)
            for r in summary:
                if r[k1] in v1 and r[k2] in v2:
                    z[v2.index(r[k2]), v1.index(r[k1])] = r[f"{m}_mean"]
            fig, ax = plt.subplots(figsize=(1.2 * len(v1) + 3, 0.8 * len(v2) + 2.5))
            data = np.log10(np.where(z > 0, z, np.nan)) if np.nanmin(z) > 0 else z
            im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(v1)), v1)
            ax.set_yticks(range(len(v2)), v2)
            ax.set_xlabel(axis_label(k1))
            ax.set_ylabel(axis_label(k2))
            for (i, j), val in np.ndenumerate(z):
                ax.text(
                    j,
                    i,
                    "n/a" if not math.isfinite(val) else f"{val:.2g}",
                    ha="center",
                    va="center",
                    color="w",
                    fontsize=8,
                )
            fig.colorbar(im, ax=ax, label=("log10 " if data is not z else "") + metric_label(m))
            ax.set_title(f"{metric_label(m)} (mean over seeds)")
            fig.tight_layout()
            p = figs / f"heatmap_{m}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)
    return written
