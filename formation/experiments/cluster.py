"""``formation sweep --cluster``: a sweep's runs as tasks on a dask.distributed cluster.

One task per run (the same function the local pool runs), so results.csv, the summaries and the
figures are the local pool's, bit for bit. ``local:N`` starts a cluster of N worker processes on
this machine; any other address is a running scheduler (``tcp://HOST:8786``).

Where a worker can see the sweep's directory (shared storage: the same machine, NFS...), it
writes each run there directly. Where it cannot, it runs into a directory of its own and sends
the run's files back, and this process writes them where the user asked. A worker tells by the
sweep's token: a file the client writes in the sweep directory and every task carries.

Resuming is this process's work, before anything is sent: a run whose directory already holds
the complete result of the same resolved scenario is not sent again. A worker that dies mid-run
is replaced by the scheduler, which runs its task elsewhere (dask's ``allowed-failures``); a run
that fails (its run aborted, or an error) is one failed row, and the others go on.
"""

from __future__ import annotations

import io
import secrets
import shutil
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from primitives.errors import MissingExtra, RunError

TOKEN_FILE = ".sweep-token"


class Job(NamedTuple):
    """One run of a sweep, as a worker gets it."""

    scenario: str  # a file or a shipped scenario's name
    overrides: list[str]
    run_dir: str
    layout: str


def run_on_cluster(
    jobs: Sequence[Job],
    resolved: Sequence[str],
    address: str,
    out: Path,
    run_one: Callable[[Job], dict[str, Any]],
    on_result: Callable[[int, dict[str, Any]], None],
) -> None:
    """Run ``jobs`` on the cluster at ``address`` (or ``local:N``); ``on_result(i, result)`` as
    each finishes, in the order they finish. ``resolved``: each job's resolved scenario (JSON),
    which a worker without the sweep's files runs."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise MissingExtra("formation sweep --cluster", "dask.distributed", "cluster") from None
    import logging

    cluster = None
    if address.startswith("local:"):
        n = int(address.split(":", 1)[1])
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout="10s")
        except (OSError, ValueError, TypeError) as exc:
            raise RunError(
                f"--cluster {address}: cannot reach a dask scheduler there ({exc}); start one "
                "with `dask scheduler` (docs/deployment.md) or use local:N"
            ) from None
    token = secrets.token_hex(16)
    (out / TOKEN_FILE).write_text(token + "\n")
    try:
        futures = {
            client.submit(
                cluster_task,
                job,
                resolved[i],
                str(out.resolve()),
                token,
                run_one,
                key=f"formation-run-{i}-{token[:8]}",
                pure=False,
            ): i
            for i, job in enumerate(jobs)
        }
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - the task's own error, or a lost worker's
                res = failed_run(jobs[i], exc)
            if "files" in res:
                unpack(res.pop("files"), Path(jobs[i][2]))
            on_result(i, res)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def cluster_task(
    job: Job, resolved: str, out: str, token: str, run_one: Callable[[Job], dict[str, Any]]
) -> dict[str, Any]:
    """On a worker: run one job where the sweep is (shared storage), or else its resolved
    scenario in a directory of its own, whose files go back with the result."""
    from formation.message_path import choose

    choose()  # (before the packages: a worker is not started by the formation command)
    try:
        shared = (Path(out) / TOKEN_FILE).read_text().strip() == token
    except OSError:
        shared = False
    if shared:
        return run_one(job)
    with tempfile.TemporaryDirectory(prefix="formation-run-") as tmp:
        _, _, run_dir, layout = job
        scenario = Path(tmp) / "scenario.json"
        scenario.write_text(resolved)
        res = run_one(Job(str(scenario), [], str(Path(tmp) / "run"), layout))
        res["run_dir"] = run_dir
        res["files"] = pack(Path(tmp) / "run")
        return res


def failed_run(job: Job, exc: BaseException) -> dict[str, Any]:
    """The row of a run that raised instead of ending: its error, no metrics."""
    return {
        "run_dir": job.run_dir,
        "metrics": {},
        "status": "error",
        "error": f"{type(exc).__name__}: {exc}",
        "cached": False,
    }


def pack(run_dir: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        if run_dir.is_dir():
            tar.add(run_dir, arcname=".")
    return buf.getvalue()


def unpack(data: bytes, run_dir: Path) -> None:
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        tar.extractall(run_dir, filter="data")


def progress_line(done: int, total: int, t0: float) -> None:
    el = time.monotonic() - t0
    eta = el / done * (total - done) if done else float("nan")
    sys.stderr.write(
        f"\rsweep: {done}/{total} runs ({100 * done / total:3.0f} %), {el:5.0f} s elapsed, "
        f"about {eta:4.0f} s left "
    )
    sys.stderr.flush()
