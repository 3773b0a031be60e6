"""``formation sweep --cluster``: the same sweep on dask.distributed workers, bit for bit the
local pool's; a worker killed mid-sweep; workers on other hosts (network namespaces), one of them
without the sweep's storage."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from harness import network_hosts, wait_until

from formation import run_sweep

pytestmark = pytest.mark.integration
distributed = pytest.importorskip("distributed", reason="dask.distributed is the cluster extra")

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "examples" / "ch3_drawn.toml")  # seeds draw its initial poses
GRID = ["controller.alpha=0.5,1,2", "network.delay=0,2"]
TABLES = ("results.csv", "summary.csv", "summary.md")


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 12-run sweep on the local pool: what every cluster must give."""
    out = tmp_path_factory.mktemp("pool") / "sweep"
    run_sweep(SCENARIO, GRID, 2, out, ["time.duration_s=4"])
    return out


def same_results(a: Path, b: Path) -> None:
    for name in TABLES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    figures = sorted(p.name for p in (a / "figures").iterdir())
    assert figures == sorted(p.name for p in (b / "figures").iterdir())
    runs = sorted(str(p.relative_to(a)) for p in a.glob("runs/*/*") if p.is_dir())
    assert runs == sorted(str(p.relative_to(b)) for p in b.glob("runs/*/*") if p.is_dir())
    assert len(runs) == 12
    for run in runs:
        assert (a / run / "trace.msgpack").read_bytes() == (b / run / "trace.msgpack").read_bytes()


def sweep_command(out: Path, cluster: str, duration_s: float = 4) -> list[str]:
    cmd = [sys.executable, "-m", "formation", "sweep", SCENARIO, "--seeds", "2"]
    cmd += [x for g in GRID for x in ("--grid", g)]
    return cmd + ["--set", f"time.duration_s={duration_s}", "--out", str(out), "--cluster", cluster]


def test_a_local_cluster_gives_the_local_pools_results_and_resumes(
    pool_sweep: Path, tmp_path: Path
) -> None:
    out = tmp_path / "sweep"
    cmd = sweep_command(out, "local:2")
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    assert "sweep: 12/12 runs (100 %)" in first.stderr and "left" in first.stderr
    same_results(pool_sweep, out)
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/trace.msgpack")}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/trace.msgpack")} == stamps
    changed = subprocess.run(  # a changed override is a new run, never the stored result
        sweep_command(out, "local:2", duration_s=3), capture_output=True, text=True, timeout=300
    )
    assert changed.returncode == 0, changed.stderr
    assert len([p for p in out.glob("runs/*/*") if p.is_dir()]) == 24


def test_a_failing_run_is_one_failed_row_and_the_others_go_on(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A run that fails (an overflowing gain: its commands are refused) is reported with its
    overrides and its error; the sweep completes the rest."""
    res = run_sweep(
        "ch3_consensus",
        ["controller.alpha=1,1e308"],
        None,
        tmp_path / "sweep",
        ["time.duration_s=1", "run.tick_timeout_s=1"],
        where="local:2",
    )
    status = {r["controller.alpha"]: r["status"] for r in res["rows"]}
    assert status == {"1": "ok", "1e308": "aborted"}, status
    said = capfd.readouterr().err
    assert "run alpha=1e308 failed (aborted): " in said and "was refused" in said, said
    assert "[overrides: time.duration_s=1 run.tick_timeout_s=1 controller.alpha=1e308]" in said


def test_a_worker_killed_mid_sweep_is_replaced_and_the_sweep_completes(
    pool_sweep: Path, tmp_path: Path
) -> None:
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        pids = list(client.run(os.getpid).values())
        out = tmp_path / "sweep"

        def kill_one() -> None:  # once the first run is under way, one worker dies
            wait_until(lambda: any(out.glob("runs/*/*/trace.msgpack")), 120, "a run")
            os.kill(pids[0], signal.SIGKILL)

        killer = threading.Thread(target=kill_one)
        killer.start()
        run_sweep(
            SCENARIO,
            GRID,
            2,
            out,
            ["time.duration_s=4"],
            where=cluster.scheduler_address,
        )
        killer.join()
        assert pids[0] not in client.run(os.getpid).values()  # (the nanny started another)
    same_results(pool_sweep, out)


def test_workers_on_other_hosts_one_without_the_sweeps_storage(
    pool_sweep: Path, tmp_path: Path
) -> None:
    """A scheduler and the sweep on host 1, a worker on host 2 that sees the sweep's directory,
    and one on host 3 that does not (its own mount namespace, an empty tmpfs over the sweep's
    parent): runs of both kinds, the pool's results."""
    dask = str(Path(sys.executable).with_name("dask"))
    with network_hosts(3) as (subnet, names):
        address = f"tcp://{subnet}.1:8786"
        procs = [
            subprocess.Popen(
                ["ip", "netns", "exec", names[0], dask, "scheduler", "--host", f"{subnet}.1"]
                + ["--port", "8786", "--no-dashboard"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        ]
        worker = [dask, "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"]
        procs.append(
            subprocess.Popen(
                ["ip", "netns", "exec", names[1], *worker],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        hidden = f"mount -t tmpfs tmpfs {tmp_path} && exec {' '.join(worker)}"
        procs.append(
            subprocess.Popen(
                ["ip", "netns", "exec", names[2], "unshare", "-m", "sh", "-c", hidden],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        try:
            out = tmp_path / "sweep"
            cmd = sweep_command(out, address)
            probe = (
                "from distributed import Client\n"
                f"with Client({address!r}, timeout='5s') as c:\n"
                "    print(len(c.scheduler_info()['workers']))"
            )
            deadline = time.monotonic() + 90
            while True:  # (until the scheduler and both workers are up, seen from host 1)
                seen = subprocess.run(
                    ["ip", "netns", "exec", names[0], sys.executable, "-c", probe],
                    capture_output=True,
                    text=True,
                )
                if seen.stdout.strip() == "2":
                    break
                assert time.monotonic() < deadline, f"the workers never joined: {seen.stderr}"
                time.sleep(0.5)
            run = subprocess.run(
                ["ip", "netns", "exec", names[0], *cmd],
                capture_output=True,
                text=True,
                timeout=300,
            )
            assert run.returncode == 0, run.stderr
        finally:
            for p in procs:
                p.send_signal(signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
    same_results(pool_sweep, out)
    sources = [(d / "manifest.json").read_text() for d in (out / "runs").glob("*/*") if d.is_dir()]
    sent_back = sum("formation-run-" in m for m in sources)
    assert 0 < sent_back < 12, sent_back  # both workers ran some


def test_a_scheduler_that_is_not_there_is_said_in_a_sentence(tmp_path: Path) -> None:
    for address in ("nonsense", "local:0"):
        done = subprocess.run(
            [sys.executable, "-m", "formation", "sweep", "ch3_consensus", "--grid"]
            + ["controller.alpha=1", "--out", str(tmp_path / "s"), "--cluster", address],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode != 0 and "Traceback" not in done.stderr, done.stderr
        assert f"--cluster {address}: " in done.stderr, done.stderr
