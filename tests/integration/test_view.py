"""``formation view`` in a real browser (Debian's headless Chromium, driven by Playwright): the
live page follows a run and draws what the trace holds; a finished run replays and seeks; the
run's trace is the same with the viewer open. And Foxglove: the MCAP export read back, the
live WebSocket server received by a protocol client."""

from __future__ import annotations

import contextlib
import itertools
import json
import queue
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harness import with_poses_not_finite

from formation import run_inprocess
from plant import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    found = next((b for b in map(shutil.which, BROWSERS) if b), None)
    if found is None:
        pytest.skip(f"no browser here ({', '.join(BROWSERS)}): apt-get install -y chromium")
    sync = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra)")
    with sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=found, args=["--no-sandbox"])
        yield b
        b.close()


class Started:
    """A ``formation`` command whose stderr is read as it comes (for the addresses it prints)."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "formation", *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.said: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.said.append(line)
            self.lines.put(line)

    def line(self, prefix: str, timeout_s: float = 60) -> str:
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                raise AssertionError(f"no '{prefix}' line: {''.join(self.said)}") from None
            if line.startswith(prefix):
                return line

    def address(self, prefix: str) -> str:
        return self.line(prefix).split()[1]

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.reader.join(timeout=10)
        assert self.proc.stderr is not None
        self.proc.stderr.close()
        return code


@contextlib.contextmanager
def page_of(browser: Any, run_dir: Path, query: str = "") -> Iterator[Any]:
    """A finished run's page in the browser; its viewer stops cleanly after."""
    viewer = Started(["view", str(run_dir), "--view-port", "0", "--no-browser"])
    try:
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(viewer.address("view:") + query)
        yield page
    finally:
        assert viewer.stop() == 0


DRAWN = """() => {
  const v = window.formationView, ctx = document.getElementById("world").getContext("2d");
  return { ...v, pixels: v.robots.map((r) =>
    Array.from(ctx.getImageData(Math.round(r.px), Math.round(r.py), 1, 1).data)) };
}"""


CANVAS_BOX = """(c) => {
  const b = c.getBoundingClientRect();
  return [b.left, b.top, b.width / c.width];
}"""  # (the page's canvas: where it is, and its pixels' size on the page)


def check_drawn(view: dict[str, Any], trace: Trace) -> None:
    """The robots drawn at the shown tick are the trace's, where the page says, in their colour."""
    i = int(np.nonzero(trace.tick == view["tick"])[0][0])
    assert [r["id"] for r in view["robots"]] == trace.robots
    robots = view["robots"]
    for j, (r, px) in enumerate(zip(robots, view["pixels"])):
        assert (r["x"], r["y"], r["theta"]) == tuple(trace.state[i, j, :3]), r["id"]
        # each robot's point is drawn last, in its colour (another's, drawn later, may cover it)
        on_top = max(
            k for k, q in enumerate(robots) if np.hypot(q["px"] - r["px"], q["py"] - r["py"]) < 3
        )
        c = robots[on_top]["color"]
        assert px == [int(c[k : k + 2], 16) for k in (1, 3, 5)] + [255], (r["id"], px, c)


def test_the_live_view_follows_a_run_and_draws_what_the_trace_holds(
    browser: Any, tmp_path: Path
) -> None:
    out = tmp_path / "live"
    sets = ["--set", "time.duration_s=30"]
    run = Started(["run", "ch3_consensus", "--view", "--view-port", "0", "--out", str(out)] + sets)
    try:
        url = run.address("view:")
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        asked: list[str] = []
        page.on("request", lambda request: asked.append(request.url))
        page.goto(url)
        page.wait_for_function("window.formationView.ready && window.formationView.tick > 50")
        assert asked and all(u.startswith(url) for u in asked), asked  # nothing from elsewhere
        view = page.evaluate(DRAWN)
        page.screenshot(path=str(tmp_path / "live.png"), full_page=True)
        check_drawn(view, Trace.load(out))  # (the trace as far as it is written)
        assert view["robots"][0]["x"] != Trace.load(out).state[0, 0, 0]  # they have moved
        shown = page.text_content("#tick")
        assert shown is not None and int(shown) >= 50
        page.wait_for_function("window.formationView.done", timeout=120_000)
        assert page.text_content("#status") == "finished"
        run.line("the view stays open until Ctrl-C")  # (the run and its report are done)
    finally:
        code = run.stop()
    assert code == 0, "".join(run.said)
    assert (tmp_path / "live.png").stat().st_size > 10_000
    alone = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=30"]), tmp_path / "i")
    assert (out / "trace.msgpack").read_bytes() == (alone.run_dir / "trace.msgpack").read_bytes()


def test_a_finished_run_replays_and_seeks_with_the_slider(browser: Any, tmp_path: Path) -> None:
    s = load_scenario(
        "ch3_consensus",
        [
            "time.duration_s=3",
            "events=[{kind='cut_link', at_s=1.0, until_s=2.0, robot='r2', from='r1'}]",
        ],
    )
    r = run_inprocess(s, tmp_path / "done")
    trace = Trace.load(r.run_dir)
    with page_of(browser, r.run_dir) as page:
        page.wait_for_function("window.formationView.ready && window.formationView.count === 301")
        assert page.text_content("#play") == "play" and page.text_content("#tick") == "0"
        page.select_option("#speed", "1")  # (3 s of replay: long enough to pause it)
        page.click("#play")  # it plays, and the slider's position follows
        page.wait_for_function("window.formationView.tick > 0")
        page.click("#play")  # paused
        assert page.text_content("#play") == "play"
        page.eval_on_selector(
            "#slider", "(el) => { el.value = 150; el.dispatchEvent(new Event('input')); }"
        )
        page.wait_for_function("window.formationView.tick === 150")
        check_drawn(page.evaluate(DRAWN), trace)
        assert page.text_content("#tick") == "150" and page.text_content("#time") == "1.50"
        links = page.evaluate("fetch('/api/ticks?from=150').then((r) => r.json())")
        assert links["ticks"][0]["l"][0] == 3  # r1-r2, the first edge, is cut at 1.5 s
        page.screenshot(path=str(tmp_path / "replay.png"), full_page=True)
        page.eval_on_selector(
            "#slider", "(el) => { el.value = 20; el.dispatchEvent(new Event('input')); }"
        )
        page.wait_for_function("window.formationView.tick === 20")
        check_drawn(page.evaluate(DRAWN), trace)


def test_the_page_keeps_the_poses_of_the_ticks_it_draws_within_its_budget(
    browser: Any, tmp_path: Path
) -> None:
    """The page has every tick's time and error, but fetches the robots' poses only for the
    ticks it draws (the shown one and its trail) and keeps those of the last drawn within a
    budget (here 10 KB: the drawn ticks' alone, twice over): seeking through a long run draws
    each tick as the trace holds it, and what the page holds does not grow."""
    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=30"]), tmp_path / "r")
    trace = Trace.load(r.run_dir)
    with page_of(browser, r.run_dir, "?poses_mb=0.01") as page:
        page.wait_for_function("window.formationView.ready && window.formationView.count === 3001")
        assert page.evaluate("window.formationView.kept") == 1  # (tick 0: no trail)
        for k in (500, 1001, 1500, 2999, 3000, 7):
            page.eval_on_selector(
                "#slider", f"(el) => {{ el.value = {k}; el.dispatchEvent(new Event('input')); }}"
            )
            page.wait_for_function(f"window.formationView.tick === {k}")
            view = page.evaluate(DRAWN)
            check_drawn(view, trace)
            assert view["count"] == 3001 and view["kept"] <= 2 * 101, (k, view["kept"])
        assert page.text_content("#time") == "0.07"


def test_a_robot_with_no_finite_pose_is_left_out_of_its_tick(browser: Any, tmp_path: Path) -> None:
    """A robot whose pose is not finite at a tick (a model gone wrong) is not drawn then, nor
    its links and trail there, and the page goes on without an error; at the next tick it is."""
    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=0.3"]), tmp_path / "r")
    with_poses_not_finite(r.run_dir, {5: [(1, 0)], 6: [(2, 2)]})  # r2's x NaN, then r3's theta
    trace = Trace.load(r.run_dir)
    with page_of(browser, r.run_dir) as page:
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.wait_for_function("window.formationView.ready && window.formationView.count === 31")
        for k, left_out in ((5, "r2"), (6, "r3"), (7, None)):
            page.eval_on_selector(
                "#slider", f"(el) => {{ el.value = {k}; el.dispatchEvent(new Event('input')); }}"
            )
            page.wait_for_function(f"window.formationView.tick === {k}")
            drawn = [rb["id"] for rb in page.evaluate("window.formationView.robots")]
            assert drawn == [rid for rid in trace.robots if rid != left_out], k
        check_drawn(page.evaluate(DRAWN), trace)
    assert errors == []


def test_a_large_formation_is_drawn_small_and_names_its_pinned_robots_only(
    browser: Any, tmp_path: Path
) -> None:
    """Past 20 robots the page draws them small and names only the pinned ones (a ring of 60's
    names would cover it); each is still drawn where the trace says, and a few are all named."""
    from formation.experiments.generate import ring_scenario
    from scenarios import scenario_from_dict

    for n, named in ((6, None), (60, ["r1", "r31"])):
        s = scenario_from_dict(ring_scenario(n, duration_s=0.3, pinned=[0, n // 2]))
        r = run_inprocess(s, tmp_path / f"ring{n}")
        trace = Trace.load(r.run_dir)
        with page_of(browser, r.run_dir) as page:
            page.wait_for_function("window.formationView.ready && window.formationView.done")
            view = page.evaluate(DRAWN)
            check_drawn(view, trace)
            assert [x["id"] for x in view["robots"] if x["named"]] == (named or trace.robots)
            assert [x["id"] for x in view["robots"] if x["labelled"]] == (named or trace.robots)
            assert page.is_visible("#pinned-key") == (named is not None)  # (the rings' key)


def test_a_large_formation_pinned_all_over_is_named_in_a_few_places_and_found_by_pointing(
    browser: Any, tmp_path: Path
) -> None:
    """The generator's ring pins every third robot: of 300, the page names 8 of the 100 pinned,
    spread round the ring, none written over another; every pinned robot is ringed, and the
    pointer on any robot names it with its pose at the shown tick. A finished run opens at its
    start, paused. Pinned robots side by side: of their names, those that would cover another
    are left out."""
    from formation.experiments.generate import ring_scenario
    from scenarios import scenario_from_dict

    s = scenario_from_dict(ring_scenario(300, duration_s=0.2))
    pinned = set(s.graph.pinned)
    assert len(pinned) == 100
    r = run_inprocess(s, tmp_path / "ring300")
    trace = Trace.load(r.run_dir)
    with page_of(browser, r.run_dir) as page:
        page.wait_for_function("window.formationView.ready && window.formationView.done")
        view = page.evaluate(DRAWN)
        assert view["tick"] == 0 and page.input_value("#slider") == "0"
        check_drawn(view, trace)
        named = [x for x in view["robots"] if x["named"]]
        assert len(named) == 8 and {x["id"] for x in named} <= pinned
        assert {x["id"] for x in view["robots"] if x["pinned"]} == pinned
        assert page.is_visible("#pinned-key")  # (the legend says what the rings are)
        angles = sorted(np.arctan2(x["y"], x["x"]) for x in named)  # (the ring is about 0, 0)
        assert max(np.diff(angles + [angles[0] + 2 * np.pi])) < 2 * np.pi / 8 + 0.2
        assert [x for x in view["robots"] if x["labelled"]] == named  # (far apart: all written)
        box = page.eval_on_selector("#world", CANVAS_BOX)
        for j in (7, 150, 299):
            robot = view["robots"][j]
            page.mouse.move(box[0] + robot["px"] * box[2], box[1] + robot["py"] * box[2])
            page.wait_for_function(f"window.formationView.pointed === {robot['id']!r}")
            x, y = trace.state[0, j, :2]
            assert page.inner_text("#tip").startswith(f"{robot['id']}"), page.inner_text("#tip")
            assert f"x = {x:.2f} m, y = {y:.2f} m" in page.inner_text("#tip")
        page.mouse.move(box[0] + 2, box[1] + 2)  # (a corner: nobody there)
        page.wait_for_function("window.formationView.pointed === null")
        assert page.is_hidden("#tip")
    # (robots 11 to 20 of 60: round the top of the ring, side by side, their names level)
    s = scenario_from_dict(ring_scenario(60, duration_s=0.1, pinned=list(range(10, 20))))
    r = run_inprocess(s, tmp_path / "side-by-side")
    with page_of(browser, r.run_dir) as page:
        page.wait_for_function("window.formationView.ready && window.formationView.done")
        view = page.evaluate("window.formationView")
        named = [x["id"] for x in view["robots"] if x["named"]]
        labelled = [x["id"] for x in view["robots"] if x["labelled"]]
        assert named == ["r11", "r12", "r13", "r14", "r16", "r17", "r18", "r19"]
        assert labelled[0] == "r11" and set(labelled) < set(named)
        boxes = view["labels"]
        assert len(boxes) == len(labelled)
        for a, b in itertools.combinations(boxes, 2):  # (none covers another)
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1], (a, b)


def test_a_directory_without_a_trace_is_said_on_the_page(browser: Any, tmp_path: Path) -> None:
    (tmp_path / "trace.msgpack").write_bytes(b"not a trace at all")
    viewer = Started(["view", str(tmp_path), "--view-port", "0", "--no-browser"])
    try:
        page = browser.new_page()
        page.goto(viewer.address("view:"))
        page.wait_for_function(
            "document.getElementById('status').textContent.includes('not a formation trace')"
        )
    finally:
        assert viewer.stop() == 0


def test_the_mcap_export_holds_the_trace_in_foxglove_messages(tmp_path: Path) -> None:
    pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support (the test extra)")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from formation.observe.metrics import offsets

    s = load_scenario(
        "ch3_consensus",
        [
            "time.duration_s=2",
            "network.loss=0.3",
            (
                "events=[{kind='cut_link', at_s=0.5, until_s=1.0, robot='r2', from='r1'}, "
                "{kind='displace', at_s=1.0, robot='r3', dx_m=0.5}]"
            ),
        ],
    )
    r = run_inprocess(s, tmp_path / "run")
    trace = Trace.load(r.run_dir)
    out = tmp_path / "run.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "formation", "export", str(r.run_dir), "--mcap", str(out)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    from mcap.decoder import DecoderFactory as Factory

    class Json(Factory):
        def decoder_for(self, message_encoding: str, schema: Any) -> Any:
            return json.loads if message_encoding == "json" else None

    got: dict[str, list[tuple[int, Any]]] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), Json()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            got.setdefault(channel.topic, []).append((message.log_time, decoded))
    assert schemas == {
        "/robots": "foxglove.PosesInFrame",
        "/reference": "foxglove.PoseInFrame",
        "/scene": "foxglove.SceneUpdate",
        "/telemetry": "formation.Telemetry",
        "/events": "foxglove.Log",
    }
    n = len(trace.t)
    assert all(len(got[t]) == n for t in ("/robots", "/reference", "/scene", "/telemetry"))
    off = offsets(trace)
    assert off is not None
    for i, ((ns, poses), (_, ref), (_, tel)) in enumerate(
        zip(got["/robots"], got["/reference"], got["/telemetry"])
    ):
        assert ns == round(trace.t[i] * 1e9)
        for j, p in enumerate(poses.poses):
            x, y, th = trace.state[i, j, :3]
            assert (p.position.x, p.position.y) == (x, y)
            assert abs(p.orientation.z - np.sin(th / 2)) < 1e-12
            assert abs(p.orientation.w - np.cos(th / 2)) < 1e-12
        assert (ref.pose.position.x, ref.pose.position.y) == tuple(trace.reference[i, :2])
        e = np.max(np.hypot(*(trace.state[i, :, :2] - off - trace.reference[i, :2]).T))
        assert tel["formation_error_m"] == pytest.approx(e, abs=1e-12)
        assert tel["robots"]["r2"]["v"] == trace.state[i, 1, 3]
    cut = got["/scene"][int(0.75 / 0.01)][1].entities[0].lines[0]
    assert (round(cut.colors[0].r, 2), round(cut.colors[0].g, 2)) == (0.45, 0.0)  # r1-r2 cut
    texts = [m.message for _, m in got["/events"]]
    assert texts[:2] == [
        'tick 50: cut_link r2 {"from": "r1", "until_s": 1.0}',
        'tick 100: displace r3 {"dtheta_rad": 0.0, "dx_m": 0.5, "dy_m": 0.0}',
    ]
    assert texts[-1] == "run ok at tick 200"


def test_a_large_formation_in_foxglove_names_its_pinned_robots_only(tmp_path: Path) -> None:
    """As on the page: past 20 robots the scene names only the pinned ones (a ring of 60's
    names would cover it); every link is still drawn between its robots' poses, and every robot
    is in /telemetry. A ring of 6 names every robot."""
    pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support (the test extra)")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from formation.experiments.generate import ring_scenario
    from formation.observe.foxglove import export_mcap
    from scenarios import scenario_from_dict

    for n, named in ((6, None), (60, ["r1", "r31"])):
        s = scenario_from_dict(ring_scenario(n, duration_s=0.05, pinned=[0, n // 2]))
        r = run_inprocess(s, tmp_path / f"ring{n}")
        trace = Trace.load(r.run_dir)
        out = tmp_path / f"ring{n}.mcap"
        export_mcap(r.run_dir, out)
        scenes = []
        with open(out, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, _, _, scene in reader.iter_decoded_messages(topics=["/scene"]):
                scenes.append(scene.entities[0])
        assert len(scenes) == len(trace.t)
        at = {rid: j for j, rid in enumerate(trace.robots)}
        for i, scene in enumerate(scenes):
            assert [t.text for t in scene.texts] == (named or trace.robots)
            for t in scene.texts:
                x, y = trace.state[i, at[t.text], :2]
                assert (t.pose.position.x, t.pose.position.y) == (x, y + 0.3)
            points = [(p.x, p.y) for p in scene.lines[0].points]
            ends = [e for edge in s.graph.edges for e in edge]
            assert points == [tuple(trace.state[i, at[e], :2]) for e in ends]


def test_foxglove_clients_receive_a_running_simulation(tmp_path: Path) -> None:
    pytest.importorskip("foxglove", reason="foxglove-sdk (the test extra)")
    websockets = pytest.importorskip("websockets.sync.client", reason="websockets (the test extra)")
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame

    out = tmp_path / "live"
    run = Started(
        ["run", "ch3_consensus", "--foxglove", "--foxglove-port", "0", "--out", str(out)]
        + ["--set", "time.duration_s=60", "--quiet"]
    )
    try:
        address = run.address("foxglove:")
        with websockets.connect(address, subprotocols=["foxglove.sdk.v1"]) as ws:
            channels: dict[str, int] = {}
            while not {"/robots", "/telemetry", "/scene"} <= set(channels):
                msg = ws.recv(timeout=60)
                if isinstance(msg, str):
                    data = json.loads(msg)
                    if data.get("op") == "advertise":
                        channels.update({c["topic"]: c["id"] for c in data["channels"]})
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [{"id": 7, "channelId": channels["/robots"]}],
                    }
                )
            )
            poses: list[tuple[int, Any]] = []
            while len(poses) < 20:
                msg = ws.recv(timeout=60)
                if isinstance(msg, bytes) and msg[0] == 1:  # message data: opcode, id, time
                    assert int.from_bytes(msg[1:5], "little") == 7
                    ns = int.from_bytes(msg[5:13], "little")
                    poses.append((ns, PosesInFrame.FromString(msg[13:])))
    finally:
        run.stop()
    trace = Trace.load(out)
    for ns, p in poses:
        i = int(round(ns / 1e9 / 0.01))
        assert len(p.poses) == 6 and p.frame_id == "world"
        assert (p.poses[0].position.x, p.poses[0].position.y) == tuple(trace.state[i, 0, :2])
