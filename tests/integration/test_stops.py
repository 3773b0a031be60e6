"""How a run ends when its processes are stopped from outside, and who is named: SIGHUP (a
closed terminal) as a stop, in both layouts; the launcher killed; a controller that stops
answering; the router gone; a Ctrl-C; the exit codes the manifest records; the plant's log."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import wait_until

from plant import Trace

pytestmark = pytest.mark.integration


def start(out: Path, *args: str, quiet: bool = True) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--out", str(out)]
    cmd += ["--quiet"] if quiet else []
    return subprocess.Popen(
        [*cmd, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # (a terminal's process group of its own)
    )


def ticking(out: Path, size: int = 60_000) -> None:
    trace = out / "trace.msgpack"
    wait_until(lambda: trace.exists() and trace.stat().st_size > size, 60, "ticks")


def manifest(out: Path) -> dict[str, object]:
    data: dict[str, object] = json.loads((out / "manifest.json").read_text())
    return data


def shm() -> set[str]:
    return set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()


def left_behind(before: set[str]) -> set[str]:
    """The files in /dev/shm made since ``before`` that no living process holds: those the
    run's processes, all gone, left (another program's zenoh on this machine holds its own)."""
    new = shm() - before
    if not new:
        return new
    held: set[str] = set()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        with contextlib.suppress(OSError):
            held.update(
                line.rsplit("/", 1)[-1].strip()
                for line in Path(f"/proc/{pid}/maps").read_text().splitlines()
                if "/dev/shm/" in line
            )
        with contextlib.suppress(OSError):
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with contextlib.suppress(OSError):
                    target = os.readlink(f"/proc/{pid}/fd/{fd}")
                    if target.startswith("/dev/shm/"):
                        held.add(target.rsplit("/", 1)[-1])
    return new - held


@pytest.mark.parametrize("layout", ["processes", "inprocess"])
def test_sighup_is_a_stop_in_every_layout(tmp_path: Path, layout: str) -> None:
    """A closed terminal or a dropped SSH session (SIGHUP) killed everything at once: no
    manifest, no summary, no end record, zenoh's files left in /dev/shm. It is a stop: exit 129,
    the manifest says so, the summary is written, the trace ends, nothing is left behind."""
    before = shm()
    out = tmp_path / "run"
    proc = start(out, "--layout", layout, "--set", "time.duration_s=600")
    ticking(out)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGHUP)  # (the terminal's hang-up reaches its whole group)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 129, err
    m = manifest(out)
    assert m["status"] == "interrupted"
    assert re.fullmatch(r"interrupted by SIGHUP after \d+ ticks", str(m["error"])), m["error"]
    trace = Trace.load(out)
    assert trace.end is not None and "SIGHUP" in trace.end["reason"]
    assert (out / "summary.json").exists()
    assert "Traceback" not in err
    assert not (left := left_behind(before)), left
    print(f"{layout}: stopped {took:.2f} s after SIGHUP")


def test_the_processes_of_a_launcher_that_dies_stop_within_a_second(tmp_path: Path) -> None:
    """A SIGKILLed launcher left its eight children running headless to the end of the run. They
    now stop within a second, the plant's manifest saying why."""
    out = tmp_path / "run"
    proc = start(out, "--set", "time.duration_s=600")
    ticking(out)
    children = [int(p) for p in os.listdir("/proc") if p.isdigit() and _parent(int(p)) == proc.pid]
    assert len(children) >= 8
    t0 = time.monotonic()
    proc.kill()
    proc.communicate(timeout=30)
    wait_until(lambda: not any(_alive(c) for c in children), 10, "the launcher's children to stop")
    took = time.monotonic() - t0
    assert took < 1.5, took
    wait_until(lambda: (out / "manifest.json").exists(), 10, "the plant's manifest")
    m = manifest(out)
    assert m["status"] == "interrupted"
    assert "the launcher that started it" in str(m["error"]) and "ended" in str(m["error"])
    print(f"the launcher's children stopped {took:.2f} s after it was killed")


def _parent(pid: int) -> int:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return -1
    return int(fields[1])


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_controller_that_stops_answering_is_named_apart_from_those_that_wait(
    tmp_path: Path,
) -> None:
    """An agent stopped (SIGSTOP) was reported among four "late" robots. It is named as the one
    that did not answer; its neighbours, which wait for its shared state, say so."""
    out = tmp_path / "run"
    proc = start(out, "--set", "time.duration_s=600", "--set", "run.tick_timeout_s=2")
    ticking(out)
    m = json.loads((out / "scenario.json").read_text())
    neighbours = sorted({b if a == "r3" else a for a, b in m["graph"]["edges"] if "r3" in (a, b)})
    pid = next(
        int(p)
        for p in os.listdir("/proc")
        if p.isdigit() and "--robot\0r3" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")
    )
    os.kill(pid, signal.SIGSTOP)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    assert proc.returncode == 1, err
    error = str(manifest(out)["error"])
    assert re.match(r"tick \d+ missed its deadline of 2 s: robot r3 did not answer \(", error), (
        error
    )
    # its neighbours wait for its shared state, unless it stopped after sharing the tick's
    waited = [j for j in neighbours if f"robot {j} waited for r3" in error]
    assert waited == neighbours or "had every input of the tick" in error, error
    others = {"r1", "r2", "r4", "r5", "r6"} - set(neighbours)
    assert not any(f"robot {j} " in error for j in others), error


def test_a_router_that_goes_is_named_as_such(tmp_path: Path) -> None:
    """A killed router was reported as "robot r5 went away", and the agents said "the plant
    went away"."""
    out = tmp_path / "run"
    proc = start(out, "--router", "--set", "time.duration_s=600")
    ticking(out)
    router = next(
        int(p)
        for p in os.listdir("/proc")
        if p.isdigit()
        and "\0router\0" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")
        and _parent(int(p)) == proc.pid
    )
    os.kill(router, signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    error = str(manifest(out)["error"])
    assert "every other process of the run went away at once at tick" in error, error
    assert "the router they all reach went away" in error, error
    agent_log = (out / "logs" / "agent-r2.log").read_text()
    assert "the router went away" in agent_log, agent_log


def test_ctrl_c_is_named_and_exit_codes_are_recorded_as_they_are(tmp_path: Path) -> None:
    """A Ctrl-C to the launcher ended the trace with "robot r4 went away"; processes stopped by
    its SIGTERM were recorded as -9; "see logs/plant.log" pointed to a file empty unless the run
    was --quiet."""
    out = tmp_path / "run"
    proc = start(out, "--set", "time.duration_s=600", "--no-report", quiet=False)
    ticking(out)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    trace = Trace.load(out)
    assert trace.end is not None and "SIGINT" in trace.end["reason"], trace.end
    assert "went away" not in trace.end["reason"]
    m = manifest(out)
    codes = {p["name"]: p["exit_code"] for p in m["launcher"]["processes"]}  # type: ignore[index]
    assert -9 not in codes.values(), codes
    assert codes["plant"] == 130, codes
    log = (out / "logs" / "plant.log").read_text()
    assert "plant of ch3_consensus" in log or "tick " in log, log


def _ends_quietly(err: str) -> None:
    assert "Fatal Python error" not in err and "fatal:" not in err.lower(), err
    assert "Traceback" not in err, err


def test_a_viewed_run_ends_without_noise(tmp_path: Path) -> None:
    """ "Fatal Python error: _enter_buffered_busy" came from the viewer's process at every Ctrl-C
    of a --view run and at the normal end of a --foxglove run."""
    out = tmp_path / "fox"
    done = subprocess.run(
        [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", "inprocess"]
        + ["--set", "time.duration_s=3", "--foxglove", "--foxglove-port", "0", "--quiet"]
        + ["--no-report", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    _ends_quietly(done.stderr)
    out = tmp_path / "view"
    proc = start(out, "--set", "time.duration_s=2", "--view", "--view-port", "0", "--no-report")
    wait_until(lambda: (out / "manifest.json").exists(), 60, "the run to end")
    time.sleep(1.0)  # (the page stays until Ctrl-C)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    _ends_quietly(err)


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_ctrl_c_stops_a_sweep_and_keeps_its_runs(tmp_path: Path, layout: str) -> None:
    """A sweep's Ctrl-C printed "fatal: out of memory" twice (and in processes, went on to the
    next run). It stops the sweep: exit 130, the runs done kept for the same command to resume."""
    out = tmp_path / "sweep"
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation", "sweep", "ch3_consensus", "--layout", layout]
        + ["--grid", "network.delay=0,1,2", "--seeds", "2", "--set", "time.duration_s=300"]
        + ["--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    wait_until(lambda: any(out.glob("runs/*/*/trace.msgpack")), 60, "a run to start")
    time.sleep(1.0)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 15
    said = re.search(r"formation sweep: interrupted after (\d+) of 6 runs \(kept in ", err)
    assert said and int(said[1]) < 6, err  # (runs of 300 s take longer than a second here)
    _ends_quietly(err)


def test_ctrl_c_after_a_sweeps_runs_says_they_are_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A Ctrl-C once every run was done, while the sweep drew its figures, said only
    "interrupted": it says that the runs are kept and that the same command draws the rest."""
    from formation.cli import run as main
    from formation.experiments import sweep

    def ctrl_c(*_: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "plot_sweep", ctrl_c)
    out = tmp_path / "sweep"
    args = ["sweep", "ch3_consensus", "--grid", "network.delay=0,1", "--workers", "1"]
    assert main([*args, "--set", "time.duration_s=0.5", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert f"interrupted after 2 of 2 runs (kept in {out}: the same command writes its " in err
    assert len(list(out.glob("runs/*/trace.msgpack"))) == 2
