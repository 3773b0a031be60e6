"""One process per robot over real zenoh (peers on 127.0.0.1, multicast scouting off).

Layout of the chapter-3 run: plant, reference and six agents, each its own OS process, wired
with the zenoh links the graph needs (plant <-> every agent and the reference; reference <->
the pinned r1, r4; agent <-> its neighbours)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from harness import free_port, same_trace, wait_until

from bus.codec import encode
from bus.config import BusConfig
from bus.keys import Keys, run_prefix
from bus.messages import Command
from bus.zenoh_transport import ZenohTransport
from formation.launch import run_inprocess
from formation.launcher import run_processes
from plant.trace import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration


def test_processes_layout_gives_the_inprocess_trace_bit_for_bit(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=6"])
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    i = run_inprocess(s, tmp_path / "i")
    assert i.ok
    assert same_trace(Trace.load(tmp_path / "p"), Trace.load(tmp_path / "i"))
    assert (tmp_path / "p" / "trace.msgpack").read_bytes() == (
        tmp_path / "i" / "trace.msgpack"
    ).read_bytes()
    m = p.manifest
    assert m["layout"] == "processes" and m["status"] == "ok"
    assert all(proc["exit_code"] == 0 for proc in m["launcher"]["processes"])
    assert len({proc["pid"] for proc in m["launcher"]["processes"]}) == 8  # really 8 processes
    assert m["rejected_messages"] == {}
    # lockstep: woken controllers and the reference do not preempt the running process (every
    # thread, zenoh's included); the plant is scheduled as usual
    sched = {name: info["scheduling"] for name, info in m["participants"].items()}
    assert sched == {
        **{f"agent/{r}": "batch" for r in s.ids},
        "reference/reference": "batch",
        "plant": "other",
    }
    # zenoh's threads as the transport sets them: the receiving runtime reads every link and
    # runs the handlers (the acceptor's and network's sockets handed over to it), one writes
    for name, info in m["participants"].items():
        threads = info["threads"]
        assert "rx-0" in threads and "tx-0" in threads, (name, threads)
        assert not any(t.startswith(("acc-", "net-")) for t in threads), (name, threads)


def test_agents_receive_only_from_their_neighbours(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=2"])
    r = run_processes(s, tmp_path / "p", quiet=True)
    assert r.ok, r.error
    keys = Keys(r.manifest["key_prefix"])
    for rid in s.ids:
        info = r.manifest["participants"][f"agent/{rid}"]
        allowed = {keys.measurement(rid), keys.control} | {
            keys.shared(j) for j in s.neighbours[rid]
        }
        if s.is_pinned(rid):
            allowed.add(keys.reference_state)
        assert set(info["received"]) <= allowed, (rid, set(info["received"]) - allowed)
        assert {k for k in info["subscriptions"] if not k.startswith("liveliness:")} == allowed
        for j in s.neighbours[rid]:
            assert info["received"][keys.shared(j)] == s.time.ticks + 1
        assert info["received"][keys.measurement(rid)] == s.time.ticks + 1
        assert info["received"][keys.control] == 1  # the end announcement
        assert not any("*" in k for k in info["subscriptions"] if not k.startswith("liveliness:"))
        assert set(info["publications"]) == {
            keys.shared(rid),
            keys.command(rid),
            keys.info("agent", rid),
        }
    # what the plant counted: by its subscriptions (a command a tick from each robot) and by hand
    # (each process's reports: when it is ready and when it is done)
    plant = r.manifest["participants"]["plant"]["received"]
    assert {rid: plant[keys.command(rid)] for rid in s.ids} == {
        rid: s.time.ticks + 1 for rid in s.ids
    }
    assert {rid: plant[keys.info("agent", rid)] for rid in s.ids} == {rid: 2 for rid in s.ids}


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
    r = run_processes(s, tmp_path / "late", quiet=True, delays={"agent-r5": 3.0}, wrap=wrap)
    assert r.ok, r.error
    assert (
        r.manifest["timings"]["start_wait_s"] >= 2.0
    )  # its delay, less the others' start-up (an unheld start: 0.1-0.5 s)
    assert same_trace(
        Trace.load(tmp_path / "late"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    )
    pids = {p["name"]: p["pid"] for p in r.manifest["launcher"]["processes"]}
    assert int(marker.read_text()) == pids["agent-r2"]


def test_a_missing_agent_is_named_after_the_start_timeout(start_layout) -> None:  # type: ignore[no-untyped-def]
    s = load_scenario("ch3_consensus", ["time.duration_s=1", "run.start_timeout_s=12"])
    lay = start_layout(s, skip=("agent-r2",))
    assert lay.wait("plant", timeout_s=60) == 1
    err = lay.manifest()["error"]
    assert err.startswith("start timeout after 12 s: never appeared: "), err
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
        )  # by the plant's abort, its going away, or their own timeout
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
    assert proc.returncode == 1, err
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "aborted" and "SIGINT" in (m["error"] or ""), m["error"]
    for p in m["launcher"]["processes"]:
        with pytest.raises(ProcessLookupError):
            os.kill(p["pid"], 0)
    tr = Trace.load(out)
    assert len(tr.t) > 10 and tr.end is not None and tr.end["status"] == "aborted"


def test_processes_launched_by_hand_find_each_other_through_the_plant(tmp_path: Path) -> None:
    """The README's by-hand recipe: the plant listens, every other process connects to it
    (zenoh gossip makes the rest of the mesh)."""
    from harness import free_port

    port = free_port()
    common = ["ch3_consensus", "--set", "time.duration_s=2", "--run-id", f"hand{port}"]
    cli = [sys.executable, "-m", "formation"]
    plant = subprocess.Popen(
        [
            *cli,
            "plant",
            *common,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--out",
            str(tmp_path / "h"),
            "--quiet",
        ],
        stderr=subprocess.PIPE,
    )
    others = [
        subprocess.Popen(
            [*cli, "agent", *common, "--robot", r, "--connect", f"tcp/127.0.0.1:{port}"],
            stderr=subprocess.PIPE,
        )
        for r in ("r1", "r2", "r3", "r4", "r5", "r6")
    ]
    others.append(
        subprocess.Popen(
            [*cli, "reference", *common, "--connect", f"tcp/127.0.0.1:{port}"],
            stderr=subprocess.PIPE,
        )
    )
    try:
        _, err = plant.communicate(timeout=120)
        assert plant.returncode == 0, err
        for p in others:
            _, err = p.communicate(timeout=30)
            assert p.returncode == 0, err
    finally:
        for p in (plant, *others):
            if p.poll() is None:
                p.kill()
                p.communicate()
    ref = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=2"]), tmp_path / "i")
    assert same_trace(Trace.load(tmp_path / "h"), Trace.load(ref.run_dir))


def test_chapter_2_with_its_disturbance_is_the_same_in_both_layouts(tmp_path: Path) -> None:
    s = load_scenario("ch2_five", ["time.duration_s=31"])  # through the disturbance at 30 s
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    a, b = Trace.load(tmp_path / "p"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    assert a.state.tobytes() == b.state.tobytes() and a.command.tobytes() == b.command.tobytes()
    assert all(a.telemetry[k].tobytes() == b.telemetry[k].tobytes() for k in a.telemetry)
    assert a.events == b.events and a.events[0]["k"] == 3000


def test_network_effects_are_the_same_in_both_layouts(tmp_path: Path) -> None:
    s = load_scenario(
        "ch3_consensus",
        [
            "time.duration_s=3",
            "network.delay={model='uniform', max_ticks=3}",
            "network.loss={model='gilbert_elliott', p_gb=0.1, p_bg=0.4}",
        ],
    )
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    a, b = Trace.load(tmp_path / "p"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    assert same_trace(a, b) and a.links == b.links and any(r[3] == -1 for r in a.links)


def test_torque_control_is_the_same_in_both_layouts(tmp_path: Path) -> None:
    s = load_scenario("ch5_nn", ["time.duration_s=0.5"])
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    a, b = Trace.load(tmp_path / "p"), Trace.load(run_inprocess(s, tmp_path / "i").run_dir)
    assert same_trace(a, b)
    agents_file = json.loads((tmp_path / "p" / "scenario-agents.json").read_text())
    assert all("mass_kg" not in r and "friction_viscous_v" not in r for r in agents_file["robots"])


def test_through_a_router_every_process_a_client(tmp_path: Path) -> None:
    """The compose topology (one router, every process its client), as processes."""
    s = load_scenario("ch3_consensus", ["time.duration_s=2"])
    r = run_processes(s, tmp_path / "r", quiet=True, router=True)
    assert r.ok, r.error
    assert r.manifest["launcher"]["processes"][0]["name"] == "router"
    assert all(p["exit_code"] == 0 for p in r.manifest["launcher"]["processes"])
    assert (tmp_path / "r" / "trace.msgpack").read_bytes() == (
        run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack"
    ).read_bytes()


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


def test_planned_kill_and_restart_of_controller_processes_gives_the_inprocess_trace(
    tmp_path: Path,
) -> None:
    """The fault plan SIGKILLs r3's controller at 2 s (restarted by the launcher, it rejoins at
    3 s) and r6's for good at 4 s (its robot holding its last command): every planned death is
    expected, the run ends well, and the trace is the in-process one, bit for bit."""
    ev = (
        "events=[{kind='kill_agent', at_s=2.0, until_s=3.0, robot='r3'},"
        " {kind='kill_agent', at_s=4.0, robot='r6', policy='hold'}]"
    )
    s = load_scenario("ch3_consensus", [ev, "time.duration_s=5"])
    p = run_processes(s, tmp_path / "p", quiet=True)
    assert p.ok, p.error
    procs = p.manifest["launcher"]["processes"]
    killed = [(q["name"], q["exit_code"]) for q in procs if q.get("note") == "killed as planned"]
    assert sorted(killed) == [("agent-r3", -9), ("agent-r6", -9)]
    assert [q["exit_code"] for q in procs if q["name"] == "agent-r3"] == [
        -9,
        0,
    ]  # the old process, then the new
    assert [(r["robot"], r["tick"]) for r in p.manifest["rejoins"]] == [("r3", 300)]
    assert (tmp_path / "p" / "logs" / "agent-r3.restart1.log").exists()
    i = run_inprocess(s, tmp_path / "i")
    assert (tmp_path / "p" / "trace.msgpack").read_bytes() == (
        i.run_dir / "trace.msgpack"
    ).read_bytes()


def test_an_unplanned_death_still_stops_the_run_when_others_are_planned(start_layout) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='kill_agent', at_s=50.0, until_s=55.0, robot='r3'}]"
    s = load_scenario("ch3_consensus", [ev, "time.duration_s=60"])
    lay = start_layout(s)
    wait_until(lambda: lay.ticks_written() > 20_000, 60, "ticks")
    lay.procs["agent-r2"].kill()
    assert lay.wait("plant", timeout_s=30) != 0
    m = lay.manifest()
    assert m["status"] == "aborted" and "robot r2 went away" in m["error"], m["error"]


def test_free_running_on_this_host_runs_in_real_time_and_says_it_is_not_deterministic(
    tmp_path: Path,
) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=3", "run.clock=wall"])
    r = run_processes(s, tmp_path / "f", quiet=True)
    assert r.ok, r.error
    m = json.loads((tmp_path / "f" / "manifest.json").read_text())
    assert m["deterministic"] is False and m["clock"] == "wall"
    assert {info["scheduling"] for info in m["participants"].values()} == {
        "other"
    }  # answering in real time comes first
    assert (
        m["timings"]["wall_s"] >= 3.0 and "late_ticks" in m["timings"]
    )  # 300 ticks of 10 ms: never faster than real time
    tr = Trace.load(tmp_path / "f")
    age = tr.telemetry["cmd_age_ticks"]
    assert (
        len(tr.t) == 301 and np.nanmedian(age) <= 1
    )  # the plant applies the newest command it has


def test_one_zenoh_thread_reads_and_handles_every_message() -> None:
    """The transport's zenoh runtime: no acceptor or network thread between a socket and the
    callback thread (each was a context switch per message); a user's ZENOH_RUNTIME wins."""
    code = (
        "import os, sys, time\n"
        "from bus.config import BusConfig\n"
        "from bus.zenoh_transport import ZenohTransport\n"
        "t = ZenohTransport(BusConfig(mode='peer', listen=(sys.argv[1],)))\n"
        "def names():\n"
        "    return sorted(open(f'/proc/self/task/{x}/comm').read().strip() for x in "
        "os.listdir('/proc/self/task'))\n"
        "end = time.monotonic() + 10\n"  # zenoh's threads are named once they run
        "while names().count('python') > 1 and time.monotonic() < end:\n"
        "    time.sleep(0.01)\n"
        "names = names()\n"
        "t.close()\n"
        "print(' '.join(names))\n"
    )

    def threads(env: dict[str, str]) -> list[str]:
        out = subprocess.run(
            [sys.executable, "-c", code, f"tcp/127.0.0.1:{free_port()}"],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
            check=True,
        )
        return out.stdout.split()

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    ours = threads(env)
    assert "rx-0" in ours and not any(n.startswith(("acc-", "net-")) for n in ours), ours
    stock = threads({**env, "ZENOH_RUNTIME": "(rx: (worker_threads: 1))"})
    assert any(n.startswith("acc-") for n in stock), stock
