"""What goes wrong in the processes layout, with real processes over real zenoh: a process
killed, late, missing or stopped by a signal, the plant killed, a foreign session on the bus.
Each is named, nothing hangs, and the trace up to the failure stays readable."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import same_trace, wait_until

from bus import BusConfig, Command, Keys, ZenohTransport, encode, run_prefix
from formation import run_inprocess, run_processes
from formation.run.processes import Instrument
from formation.run.progress import Progress
from plant import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration


def test_sigkill_of_an_agent_stops_the_plant_within_a_second(start_layout) -> None:  # type: ignore[no-untyped-def]
    s = load_scenario("ch3_consensus", ["time.duration_s=600"])
    lay = start_layout(s)
    wait_until(lambda: lay.ticks_written() > 50_000, 60, "the run to get going")
    t_kill = time.monotonic()
    lay.procs["agent-r3"].send_signal(signal.SIGKILL)
    code = lay.wait("plant", timeout_s=30)
    t_stop = time.monotonic() - t_kill
    assert code == 1
    tr = Trace.load(lay.run_dir)
    assert tr.end is not None and tr.end["status"] == "aborted"
    reason = tr.end["reason"]
    assert "robot r3 went away at tick" in reason, reason
    k = int(reason.split("at tick ")[1].split()[0])
    assert (
        len(tr.t) in (k, k + 1) and (tr.tick == range(len(tr.t))).all()
    )  # readable up to that tick
    assert lay.manifest()["status"] == "aborted" and "robot r3" in lay.manifest()["error"]
    print(f"plant exited {t_stop:.3f} s after the SIGKILL")
    assert t_stop < 1.0, t_stop  # seen through the token in ms; the plant has written and exited
    assert Trace.load(lay.run_dir).end["k"] == k  # the end record names the tick
    for name, p in lay.procs.items():
        if name != "agent-r3":
            assert p.wait(timeout=10) in (0, 1)


def test_a_late_agent_is_waited_for(tmp_path: Path) -> None:
    """(And a process started under a wrapping command, as a profiler starts one, runs as ever.)"""
    s = load_scenario("ch3_consensus", ["time.duration_s=1"])
    marker = tmp_path / "wrapped.pid"
    wrap = {
        "agent-r2": ["sh", "-c", f'echo $$ > {marker}; exec "$@"', "sh"]
    }  # its pid, then the agent in its place
    r = run_processes(
        s, tmp_path / "late", quiet=True, instrument=Instrument({"agent-r5": 3.0}, wrap)
    )
    assert r.ok, r.error
    # its delay, less the others' start-up (up to a second and more on a loaded machine; an
    # unheld start waits 0.1-0.5 s)
    assert r.manifest["timings"]["start_wait_s"] >= 1.5
    assert same_trace(
        Trace.load(tmp_path / "late"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    )
    pids = {p["name"]: p["pid"] for p in r.manifest["launcher"]["processes"]}
    assert int(marker.read_text()) == pids["agent-r2"]


def test_a_start_longer_than_the_timeout_goes_on_while_participants_keep_coming(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """As on a machine that starts hundreds of interpreters: the controllers come 2 s apart,
    10 s in all, with a start timeout of 5 s. The plant waits from each arrival, and the
    reference and the first controllers, which see the plant, leave the start to it; the
    progress line says who is there so far."""
    s = load_scenario("ch3_consensus", ["time.duration_s=0.5", "run.start_timeout_s=5"])
    delays = {f"agent-r{i}": 2.0 * (i - 1) for i in range(2, 7)}
    progress = Progress(s.time.dt_s)  # (the plant's lines reach the launcher's stderr)
    r = run_processes(s, tmp_path / "slow", progress=progress, instrument=Instrument(delays))
    assert r.ok, r.error
    assert r.manifest["timings"]["start_wait_s"] >= 9.0
    starts = re.findall(r"start: (\d)/7 present, (\d)/7 ready \((\d+) s\)", capfd.readouterr().err)
    assert starts, "no start line"
    # (before tick 0: not every one ready yet)
    assert all(int(k) < 7 and int(k) <= int(p) <= 7 and int(w) >= 2 for p, k, w in starts), starts
    assert same_trace(
        Trace.load(tmp_path / "slow"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    )


def test_a_missing_agent_is_named_after_the_start_timeout(start_layout) -> None:  # type: ignore[no-untyped-def]
    s = load_scenario("ch3_consensus", ["time.duration_s=1", "run.start_timeout_s=12"])
    lay = start_layout(s, skip=("agent-r2",))
    assert lay.wait("plant", timeout_s=60) == 1
    err = lay.manifest()["error"]
    assert err.startswith("start timeout after 12 s in which no one appeared or became ready"), err
    assert "s since the plant started): never appeared: " in err, err
    never = err.split("never appeared: ")[1].split(";")[0].split(", ")
    assert "robot r2" in never, err
    # Its neighbours r1, r3, r5 are up but cannot be ready without it. The plant usually lists
    # them as "present but waiting"; with zenoh 1.10 peers, a permanently unreachable peer
    # sometimes keeps other tokens from reaching the plant too, and they are listed as never
    # appeared (known limitation, see the processes issue note). Never as ready:
    assert "robot r4" not in err.split("present but waiting")[-1] or "robot r4" in never
    for name in ("agent-r1", "agent-r3", "agent-r4", "agent-r5", "agent-r6", "reference"):
        assert (
            lay.wait(name, timeout_s=30) == 1
        )  # by the plant's abort or its going away (their own timeout if they never saw it)
        assert any(
            w in lay.log(name)
            for w in ("aborted the run", "went away", "did not start within 12 s")
        ), lay.log(name)


def test_foreign_session_messages_are_ignored_and_counted(start_layout, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    # long enough that the run is still going when the rogue's last message lands, about 1.5 s
    # after it sees the run (the final counters are sent at the end: 1500 ticks, under 3 s since
    # the controllers run as SCHED_BATCH, ended once with 19 of the 20 counted); 4000 ticks take
    # 4 s even at 1000 ticks/s
    s = load_scenario("ch3_consensus", ["time.duration_s=40"])
    lay = start_layout(s)
    keys = Keys(run_prefix(lay.run_id))
    plant_ep = lay.plan["plant"].listen[0]
    r1_ep = lay.plan["agent-r1"].listen[0]
    rogue = ZenohTransport(BusConfig(mode="peer", connect=(plant_ep, r1_ep), gossip=False))
    try:
        seen: set[str] = set()
        rogue.watch_tokens(keys.tokens_all, lambda k, alive: seen.add(k) if alive else None)
        wait_until(
            lambda: keys.alive("plant", "plant") in seen and keys.alive("agent", "r1") in seen,
            30,
            "the rogue to see the run",
        )
        cmd_key = keys.command("r1")
        to_plant = rogue.publisher(cmd_key)
        to_r1 = rogue.publisher(keys.measurement("r1"))
        time.sleep(
            1.0
        )  # let the rogue's publishers be known (its messages are the ones under test)
        for k in range(20):
            to_plant.put(b"\x93garbage")
            to_plant.put(encode(Command("r1", k, (1.0, 0.0)), "another-run", "r1"))
            to_plant.put(
                encode(Command("r2", k, (9.0, 9.0)), lay.run_id, "r2")
            )  # r2 posing on r1's key
            to_r1.put(
                encode(Command("r1", k, (1.0, 0.0)), lay.run_id, "plant")
            )  # a command kind on a measurement key
            time.sleep(0.02)
        assert lay.wait("plant", timeout_s=120) == 0, lay.manifest()["error"]
    finally:
        rogue.close()
    for name, p in lay.procs.items():
        assert p.wait(timeout=20) == 0, (name, lay.log(name))
    m = lay.manifest()
    rej = m["rejected_messages"]
    assert (
        rej.get("malformed", 0) >= 20
        and rej.get("wrong_run", 0) >= 20
        and rej.get("wrong_sender", 0) >= 20
    ), rej
    assert m["participants"]["agent/r1"]["rejected"].get("wrong_kind", 0) >= 20
    ref = run_inprocess(s, tmp_path / "clean")
    assert same_trace(Trace.load(lay.run_dir), Trace.load(ref.run_dir))


def test_sigint_to_formation_run_stops_every_process_and_leaves_a_readable_trace(
    tmp_path: Path,
) -> None:
    out = tmp_path / "int"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "formation",
            "run",
            "ch3_consensus",
            "--out",
            str(out),
            "--quiet",
            "--no-report",
            "--set",
            "time.duration_s=600",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    wait_until(
        lambda: (
            (out / "trace.msgpack").exists() and (out / "trace.msgpack").stat().st_size > 30_000
        ),
        60,
        "ticks",
    )
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err  # 128 + SIGINT, as a shell reports it
    assert b"WARNING" not in err and not any(
        b"WARNING" in f.read_bytes() for f in (out / "logs").iterdir()
    )
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "interrupted", m["error"]
    assert re.fullmatch(r"interrupted by SIGINT after \d+ ticks", m["error"]), m["error"]
    for p in m["launcher"]["processes"]:
        with pytest.raises(ProcessLookupError):
            os.kill(p["pid"], 0)
    tr = Trace.load(out)
    assert len(tr.t) > 10 and tr.end is not None and tr.end["status"] == "aborted"


def test_sigkill_of_the_plant_leaves_a_readable_trace(start_layout) -> None:  # type: ignore[no-untyped-def]
    s = load_scenario("ch3_consensus", ["time.duration_s=600"])
    lay = start_layout(s)
    wait_until(lambda: lay.ticks_written() > 50_000, 60, "the run to get going")
    lay.procs["plant"].send_signal(signal.SIGKILL)
    lay.wait("plant", timeout_s=10)
    tr = Trace.load(lay.run_dir)
    assert len(tr.t) > 50 and tr.end is None and not tr.complete  # every flushed tick is there
    assert (tr.tick == range(len(tr.t))).all()
    for name, p in lay.procs.items():  # the others see the plant's token go and stop
        if name != "plant":
            assert p.wait(timeout=20) == 1, name
            assert "the plant went away" in lay.log(name)


def test_an_unplanned_death_still_stops_the_run_when_others_are_planned(start_layout) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='kill_agent', at_s=50.0, until_s=55.0, robot='r3'}]"
    s = load_scenario("ch3_consensus", [ev, "time.duration_s=60"])
    lay = start_layout(s)
    wait_until(lambda: lay.ticks_written() > 20_000, 60, "ticks")
    lay.procs["agent-r2"].kill()
    assert lay.wait("plant", timeout_s=30) != 0
    m = lay.manifest()
    assert m["status"] == "aborted" and "robot r2 went away" in m["error"], m["error"]
