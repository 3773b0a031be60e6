"""One process per robot over real zenoh (peers on 127.0.0.1, multicast scouting off).

Layout of the chapter-3 run: plant, reference and six agents, each its own OS process, wired
with the zenoh links the graph needs (plant <-> every agent and the reference; reference <->
the pinned r1, r4; agent <-> its neighbours)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import free_port, same_trace

from bus import Keys
from formation import run_inprocess, run_processes
from formation.run.processes import Wiring
from plant import Trace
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
    r = run_processes(s, tmp_path / "r", quiet=True, wiring=Wiring(router=True))
    assert r.ok, r.error
    assert r.manifest["launcher"]["processes"][0]["name"] == "router"
    assert all(p["exit_code"] == 0 for p in r.manifest["launcher"]["processes"])
    assert (tmp_path / "r" / "trace.msgpack").read_bytes() == (
        run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack"
    ).read_bytes()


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
