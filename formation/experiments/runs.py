"""One run of a sweep: run in its own process (a pool's worker, a cluster's, or the sweep's
own), its result stored beside it and reused when the sweep is resumed."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from formation.experiments.cluster import Job, failed_run
from formation.files import write_atomic

KEY_FILE = "sweep-key"  # in each run directory: the key of the scenario it ran


def run_one(args: Job) -> dict[str, Any]:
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


def on_a_pool(
    workers: int, items: list[tuple[int, Job]], finished: Callable[[int, dict[str, Any]], None]
) -> None:
    """The runs on a pool of worker processes; on Ctrl-C, each worker's run is stopped (a stop
    signal: a run in processes stops them in order), and what does not end is killed."""
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers, initializer=_start_worker)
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


def _start_worker() -> None:
    """A pool worker chooses its message path as every entry point does (before the packages:
    compiled modules whose sources changed are not used), and leaves a terminal's Ctrl-C to
    the sweep, which stops its workers itself."""
    from formation.message_path import choose

    choose()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def absolute(job: Job) -> Job:
    """The job with its scenario file's and run directory's paths absolute (a worker's working
    directory is its own)."""
    scenario, overrides, run_dir, layout = job
    if Path(scenario).is_file():
        scenario = str(Path(scenario).resolve())
    return Job(scenario, overrides, str(Path(run_dir).resolve()), layout)


def run_one_safely(job: Job) -> dict[str, Any]:
    """One run; one that raises is a failed result (its error), not the end of the sweep."""
    try:
        return run_one(job)
    except Exception as exc:  # noqa: BLE001 - any error of one run: reported, the others go on
        return failed_run(job, exc)


def _indexed(item: tuple[int, Job]) -> tuple[int, dict[str, Any]]:
    i, job = item
    return i, run_one_safely(job)


def scenario_key(scenario: Any) -> str:
    """What identifies a run: its fully resolved scenario (every default, override and seed),
    hashed. Each run's directory carries it in its name and in ``sweep-key``: a changed
    override is a new run in a new directory, never a stale result."""
    text = json.dumps(scenario.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
