"""What a new user trips over: a folder named like one of the project's packages in the working
directory, Ctrl-C and SIGTERM of a run in one process."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import wait_until, with_poses_not_finite

from plant import Trace

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def test_a_users_scenarios_folder_does_not_shadow_the_project(tmp_path: Path) -> None:
    """Users keep their files in scenarios/: neither `python -m formation` nor the processes
    the launcher starts import that folder in place of the project's package."""
    (tmp_path / "scenarios").mkdir()
    shutil.copy(ROOT / "scenarios" / "ch3_consensus.toml", tmp_path / "scenarios" / "mine.toml")
    (tmp_path / "scenarios" / "__init__.py").write_text("raise SystemExit('shadowed')\n")
    for cmd in (
        [sys.executable, "-m", "formation", "check", "scenarios/mine.toml"],
        [
            sys.executable,
            "-m",
            "formation",
            "run",
            "scenarios/mine.toml",
            "--set",
            "time.duration_s=1",
            "--quiet",
            "--no-report",
            "--out",
            "run",
        ],
    ):
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
    assert json.loads((tmp_path / "run" / "manifest.json").read_text())["status"] == "ok"


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_run_in_one_process_stopped_by_a_signal_keeps_its_manifest_and_end(
    tmp_path: Path, sig: signal.Signals, code: int
) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation", "run", "--layout", "inprocess", "--quiet"]
        + ["--no-report", "--set", "time.duration_s=6000", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    trace = out / "trace.msgpack"
    wait_until(lambda: trace.exists() and trace.stat().st_size > 100_000, 60, "ticks")
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "interrupted"
    assert m["error"].startswith(f"interrupted by {sig.name} after "), m["error"]
    tr = Trace.load(out)
    assert tr.end is not None and tr.end["status"] == "aborted" and len(tr.t) > 100
    assert b"Traceback" not in err


def test_a_command_that_is_not_finite_is_named_as_rejected(tmp_path: Path) -> None:
    """A gain that overflows: each agent's command arrives and is refused. The run stops at
    once, saying so with the robot, the tick and the value, in both layouts (not "late", not
    "stalled")."""
    from formation import run_inprocess, run_processes
    from scenarios import load_scenario

    s = load_scenario("ch3_consensus", ["controller.alpha=1e308", "run.tick_timeout_s=1"])
    for run in (run_inprocess, run_processes):
        r = run(s, tmp_path / run.__name__)
        assert not r.ok
        assert re.match(
            r"tick 0: the command of robot r\d was refused \(command: non-finite number in \(",
            r.error or "",
        ), r.error


MEMORY_PROBE = """
import gc, sys, tempfile, tracemalloc
from pathlib import Path
from formation.message_path import choose
choose()
from formation import run_inprocess
from plant.node import PlantNode
from scenarios import load_scenario
held = []
close = PlantNode.close
def measured_close(self):
    gc.collect()  # (what the run holds, not garbage the cyclic collector has yet to free)
    held.append(tracemalloc.get_traced_memory()[0])
    close(self)
PlantNode.close = measured_close
for ticks in (1000, 4000, 12000):
    tracemalloc.start()
    s = load_scenario("ch3_consensus", [f"time.duration_s={ticks / 100}"])
    run_inprocess(s, Path(tempfile.mkdtemp()) / "r")
    tracemalloc.stop()
print(held)
"""


def test_a_long_run_in_one_process_does_not_grow_in_memory() -> None:
    """What a run holds at its end (traced allocations still live, in a fresh process): the
    same for 4,000 and for 12,000 ticks, within 50 KB (it grew by 0.7 KB a tick with the latency
    and barrier samples; a first run of 1,000 ticks fills the caches of the process)."""
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_PROBE], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    held = json.loads(out.stdout)
    assert abs(held[2] - held[1]) < 50_000, held


@pytest.fixture
def full_disk(tmp_path: Path):
    """A 200 KB tmpfs: a run's --out there fills it within a few hundred ticks."""
    where = tmp_path / "tiny"
    where.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(where)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.decode().strip()}")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=False)


@pytest.mark.parametrize("layout", ["processes", "inprocess"])
def test_a_full_disk_is_said_in_a_sentence_and_loses_nothing_written(
    full_disk: Path, layout: str
) -> None:
    """No space left: the run stops at once (no deadline waited out) with one sentence naming
    the file and the cause; every process ends cleanly (no traceback); the trace reads up to
    its last written tick; no half-written manifest or summary is left, and its absence is
    explained."""
    out = full_disk / "run"
    run = subprocess.run(
        [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", layout]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    said = run.stdout + run.stderr
    assert run.returncode == 1, said
    assert "Traceback" not in said and "late" not in said and "stalled" not in said, said
    assert f"cannot write the trace {out / 'trace.msgpack'}: No space left on device" in said
    assert f"cannot write the manifest {out / 'manifest.json'}: No space left on device" in said
    assert not list(out.glob("*.tmp")) and not (out / "summary.json").exists()
    tr = Trace.load(out)
    assert len(tr.t) > 100 and (tr.tick == range(len(tr.t))).all()
    assert tr.note is not None and "no end record" in tr.note


def test_a_damaged_header_is_read_from_its_copy_and_the_loss_named(tmp_path: Path) -> None:
    """One flipped bit in a trace's header record lost the whole trace ("not a formation
    trace"); its copy beside the trace (trace.header) now gives the scenario, every tick is
    read, the note names the loss, and the viewer says it."""
    from formation import run_inprocess
    from formation.observe.page import RunView
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=2"]), tmp_path / "r")
    intact = Trace.load(r.run_dir)
    path = r.run_dir / "trace.msgpack"
    data = bytearray(path.read_bytes())
    data[40] ^= 0x10  # (inside the header record)
    path.write_bytes(bytes(data))
    tr = Trace.load(r.run_dir)
    assert tr.note is not None and "the trace's header record is damaged: its copy beside it" in (
        tr.note
    )
    assert tr.robots == intact.robots and (tr.state == intact.state).all()
    assert tr.end is not None and tr.end["status"] == "ok"
    view = RunView(r.run_dir)
    meta = view.meta()
    assert meta["ready"] and "header record is damaged" in (meta["note"] or "")
    (r.run_dir / "trace.header").unlink()
    with pytest.raises(Exception, match="not a formation trace"):
        Trace.load(r.run_dir)


def test_exporting_a_trace_with_no_tick_says_so_and_fails(tmp_path: Path) -> None:
    from plant.trace import TraceWriter

    w = TraceWriter(tmp_path / "trace.msgpack", {"robots": ["r1"], "ticks": 10})
    w.end(0, "aborted", "stopped before its first tick")
    w.close()
    out = subprocess.run(
        [sys.executable, "-m", "formation", "export", str(tmp_path), "--csv", str(tmp_path / "c")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1
    assert "holds no tick (the run stopped before its first: stopped before its first tick)" in (
        out.stderr
    )
    assert not (tmp_path / "c").exists()


def test_a_report_that_cannot_be_written_names_its_path_and_fails(
    full_disk: Path, tmp_path: Path
) -> None:
    """A full disk while the figures are written said "cannot write the report its directory"
    with no path, and exited 0."""
    run = subprocess.run(
        [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", "inprocess"]
        + ["--out", str(full_disk / "run"), "--set", "time.duration_s=0.5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 1, run.stdout + run.stderr
    figures = full_disk / "run" / "figures"
    assert (
        f"the run's report could not be written: cannot write the report's figures in {figures}"
        in run.stderr
    ), run.stderr
    assert "No space left on device" in run.stderr
    assert "run directory:" in run.stdout  # (the run itself is complete)
    assert Trace.load(full_disk / "run").complete


def test_a_finished_run_with_a_long_trace_opens_in_the_viewer_as_finished(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The page opens a finished run at its start, paused; it took a run for finished only once
    its first answer had read the trace's end, so a run of 1,000 robots (a trace read over
    several answers) opened as if still running, at its last tick. The manifest, written as a
    run ends, says so at once; a trace alone is finished once read to its end."""
    from formation import run_inprocess
    from formation.experiments.generate import ring_scenario
    from formation.observe.page import RunView
    from scenarios import scenario_from_dict

    monkeypatch.setattr(RunView, "READ_S", 0.0)  # (each answer reads one part of the trace)
    r = run_inprocess(scenario_from_dict(ring_scenario(60, duration_s=3.0)), tmp_path / "r")
    assert (r.run_dir / "trace.msgpack").stat().st_size > 1.5 * (1 << 20)  # (parts of 1 MB)
    view = RunView(r.run_dir)
    meta = view.meta()
    assert meta["ready"] and view.end is None and meta["done"]
    alone = tmp_path / "trace-only"
    alone.mkdir()
    shutil.copy(r.run_dir / "trace.msgpack", alone)
    view = RunView(alone)
    assert view.meta()["done"] is False
    while not view.ticks_from(0)["done"]:
        pass
    assert view.meta()["done"] and len(view.ticks) == 301


def test_a_start_in_one_process_is_timed_from_when_the_plant_joins(tmp_path: Path) -> None:
    """In one process the controllers are made before the plant joins the bus: a law that takes
    2.5 s to make (one that loads a model, say; 10,000 controllers take 5 s) was timed as a
    start barrier of 2.5 s, and the start line said "1/7 present, 0/7 ready (3 s)" as the plant
    joined, when everyone was there. The start is timed from when the plant joins."""
    root = Path(__file__).resolve().parents[2]
    shutil.copy(root / "tests" / "fixtures" / "laws" / "faulty_laws.py", tmp_path)
    path = tmp_path / "ch3.toml"
    shutil.copy(root / "scenarios" / "ch3_consensus.toml", path)
    out = tmp_path / "run"
    law = 'robots.r3.controller.law="faulty_laws:SlowToBuild"'
    cmd = [sys.executable, "-m", "formation", "run", str(path), "--layout", "inprocess"]
    cmd += ["--out", str(out), "--no-report", "--set", "time.duration_s=0.5", "--set", law]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "start:" not in done.stderr, done.stderr
    timings = json.loads((out / "manifest.json").read_text())["timings"]
    assert timings["start_wait_s"] < 1.0, timings


def test_the_viewer_answers_a_large_formation_in_parts_of_bounded_size(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An answer held up to 1,000 ticks whatever the number of robots: 500 ticks of 10,000
    robots were one answer of 350 MB of JSON, for the viewer to build and the browser to parse.
    It holds at most ``MAX_POSES_PER_REPLY`` robots' poses (at least a tick); the page asks on
    until it has every tick."""
    from formation import run_inprocess
    from formation.experiments.generate import ring_scenario
    from formation.observe import page
    from scenarios import scenario_from_dict

    r = run_inprocess(scenario_from_dict(ring_scenario(60, duration_s=0.5)), tmp_path / "r")
    trace = Trace.load(r.run_dir)
    monkeypatch.setattr(page, "MAX_POSES_PER_REPLY", 600)  # (10 ticks of 60 robots)
    view = page.RunView(r.run_dir)
    got: list[dict[str, object]] = []
    sizes = []
    while True:
        answer = view.ticks_from(len(got))
        sizes.append(len(answer["ticks"]))
        got += answer["ticks"]
        if answer["done"] and len(got) == answer["count"]:
            break
    assert sizes == [10, 10, 10, 10, 10, 1]
    assert [row["k"] for row in got] == list(trace.tick)
    assert all(list(row["p"][7]) == list(trace.state[i, 7, :3]) for i, row in enumerate(got))
    monkeypatch.setattr(page, "MAX_POSES_PER_REPLY", 10)  # (fewer than a tick's: one a time)
    assert len(page.RunView(r.run_dir).ticks_from(0)["ticks"]) == 1


def test_the_viewer_answers_what_is_not_finite_as_null_in_strict_json(tmp_path: Path) -> None:
    """A robot whose state is not finite (a law or model gone wrong) reaches the page as null,
    in JSON a browser parses (JSON has no NaN), and its tick has no pattern error; every other
    pose and error is the trace's."""
    import threading
    import urllib.request

    from formation import run_inprocess
    from formation.observe.metrics import offsets
    from formation.observe.page import ViewServer
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=0.1"]), tmp_path / "r")
    with_poses_not_finite(r.run_dir, {5: [(1, 0), (2, 2)], 6: [(0, 1)]})  # NaN, inf; NaN
    trace = Trace.load(r.run_dir)
    server = ViewServer(r.run_dir)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with urllib.request.urlopen(f"{server.url}api/ticks?from=0", timeout=30) as answer:
            body = answer.read().decode()
    finally:
        server.close()

    def strict(name: str) -> None:
        raise AssertionError(f"{name} in the answer: not JSON")

    got = json.loads(body, parse_constant=strict)["ticks"]
    assert [row["k"] for row in got] == list(trace.tick)
    assert got[5]["p"][1] == [None, trace.state[5, 1, 1], trace.state[5, 1, 2]]
    assert got[5]["p"][2] == [*trace.state[5, 2, :2], None]
    assert got[6]["p"][0] == [trace.state[6, 0, 0], None, trace.state[6, 0, 2]]
    assert got[5]["e"] is None and got[6]["e"] is None
    off = offsets(trace)
    assert off is not None and trace.reference is not None
    for i, row in enumerate(got):
        if i in (5, 6):
            continue
        assert row["p"] == trace.state[i, :, :3].tolist()
        assert row["r"] == trace.reference[i, :3].tolist()
        pattern = np.hypot(*(trace.state[i, :, :2] - off - trace.reference[i, :2]).T).max()
        assert row["e"] == pytest.approx(pattern, abs=1e-12)


def test_the_viewer_answers_the_poses_of_the_ticks_asked_in_binary(tmp_path: Path) -> None:
    """What the page fetches of a tick it draws: each robot's pose as float64s (what is not
    finite stays so), then the links' statuses, padded to 8 bytes; only the ticks written, in
    the order asked, listed in X-Ticks (at most 1,000). The ticks without poses (the page's
    every tick) are their times, references and errors; a list not of integers is refused."""
    import threading
    import urllib.error
    import urllib.request

    from formation import run_inprocess
    from formation.observe.layout import RunLayout
    from formation.observe.page import ViewServer
    from scenarios import load_scenario

    cut = "events=[{kind='cut_link', at_s=0.03, until_s=0.06, robot='r2', from='r1'}]"
    s = load_scenario("ch3_consensus", ["time.duration_s=0.1", cut])
    r = run_inprocess(s, tmp_path / "r")
    with_poses_not_finite(r.run_dir, {5: [(1, 0), (2, 2)]})  # NaN, inf
    trace = Trace.load(r.run_dir)
    layout = RunLayout.of(trace.header)
    server = ViewServer(r.run_dir)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with urllib.request.urlopen(f"{server.url}api/poses?ticks=5,0,4,999", timeout=30) as a:
            ticks, body = a.headers["X-Ticks"], a.read()
        with urllib.request.urlopen(f"{server.url}api/ticks?from=0&poses=0", timeout=30) as a:
            summary = json.loads(a.read())["ticks"]
        many = ",".join(["3"] * 1500)  # (more than an answer holds: the first 1,000)
        with urllib.request.urlopen(f"{server.url}api/poses?ticks={many}", timeout=30) as a:
            assert a.headers["X-Ticks"] == ",".join(["3"] * 1000)
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(f"{server.url}api/poses?ticks=1,two", timeout=30)
        assert refused.value.code == 400
        assert refused.value.read() == b"ticks must be integers, comma-separated"
    finally:
        server.close()
    assert ticks == "5,0,4"
    n, links = len(trace.robots), len(layout.edges)
    size = 24 * n + links + (-links % 8)
    assert len(body) == 3 * size
    for part, i in enumerate((5, 0, 4)):
        at = part * size
        poses = np.frombuffer(body[at : at + 24 * n], "<f8").reshape(n, 3)
        assert np.array_equal(poses, trace.state[i, :, :3], equal_nan=True), i
        statuses = list(body[at + 24 * n : at + 24 * n + links])
        assert statuses == layout.links.statuses(layout.edges, int(trace.tick[i]), trace.t[i])
        assert body[at + 24 * n + links : at + size] == bytes(-links % 8)
    assert np.isnan(trace.state[5, 1, 0]) and np.isinf(trace.state[5, 2, 2])
    assert 3 in list(body[24 * n : 24 * n + links])  # (r1-r2 cut at tick 5)
    assert [set(row) for row in summary] == [{"k", "t", "r", "e"}] * len(trace.tick)
    assert [row["k"] for row in summary] == list(trace.tick)


def test_the_links_of_a_tick_are_each_links_status(tmp_path: Path) -> None:
    """``Links.statuses`` answers a tick where nothing happened at once: it is still, link by
    link and tick by tick, what ``status`` says (lost, delayed, cut and untouched links)."""
    from formation import run_inprocess
    from formation.observe.layout import LINK_CUT, LINK_DELAYED, LINK_LOSING, LINK_OK, RunLayout
    from scenarios import load_scenario

    cut = "events=[{kind='cut_link', at_s=0.2, until_s=0.3, robot='r2', from='r1'}]"
    jitter = "{from='r1', to='r2', delay={model='uniform', min_ticks=0, max_ticks=1}}"
    over = ["time.duration_s=0.5", "network.loss=0.02", f"network.links=[{jitter}]", cut]
    r = run_inprocess(load_scenario("ch3_consensus", over), tmp_path / "r")
    trace = Trace.load(r.run_dir)
    lay = RunLayout.of(trace.header)
    lay.links.add(trace.links)
    seen = set()
    for k, t in zip(trace.tick.tolist(), trace.t.tolist()):
        each = [lay.links.status(a, b, k, t) for a, b in lay.edges]
        assert lay.links.statuses(lay.edges, k, t) == each, k
        seen.update(each)
        if set(each) == {LINK_OK}:
            seen.add("a tick with nothing")
    assert seen == {LINK_OK, LINK_DELAYED, LINK_LOSING, LINK_CUT, "a tick with nothing"}
