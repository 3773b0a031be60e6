"""formation run / report / export: the run directory and its tables."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "formation", *args], capture_output=True, text=True, timeout=300
    )


def test_run_report_export(tmp_path: Path) -> None:
    out = tmp_path / "r"
    p = run(
        "run",
        "ch3_consensus",
        "--layout",
        "inprocess",
        "--out",
        str(out),
        "--set",
        "time.duration_s=3",
    )
    assert p.returncode == 0, p.stderr
    assert "pattern_m" in p.stdout and "decay rate" in p.stdout
    assert "ticks/s" in p.stderr  # progress
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "ok" and manifest["seed"] == 3
    assert manifest["versions"]["eclipse-zenoh"] == "1.10.2"
    assert manifest["timings"]["ticks"] == 301
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 301
    for fig in ("fig3_4_trajectories", "fig3_5_x", "fig3_6_y", "fig3_7_headings", "velocities"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000
    p = run(
        "export",
        str(out),
        "--csv",
        str(tmp_path / "t.csv"),
        "--parquet",
        str(tmp_path / "t.parquet"),
    )
    assert p.returncode == 0, p.stderr
    with open(tmp_path / "t.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows[0].keys() >= {"tick", "t", "robot", "x", "y", "theta", "v", "w"}
    assert len(rows) == 301 * 7
    assert {r["robot"] for r in rows} == {"r1", "r2", "r3", "r4", "r5", "r6", "reference"}
    assert float(rows[-1]["t"]) == 3.0
    table = pq.read_table(tmp_path / "t.parquet")
    assert table.num_rows == len(rows)


def test_bad_input_exit_codes(tmp_path: Path) -> None:
    p = run("run", "ch3_consensus", "--layout", "inprocess", "--set", "time.dt_s=0")
    assert p.returncode == 2 and "time.dt_s: must be > 0" in p.stderr
    p = run("report", str(tmp_path / "nothing"))
    assert p.returncode == 2 and "no trace here" in p.stderr
    p = run("export", str(tmp_path))
    assert p.returncode == 2
    p = run("run", "--layout", "sideways")
    assert p.returncode == 2 and "invalid choice" in p.stderr
    for flag in ("--view-port", "--foxglove-port"):
        p = run("view", str(tmp_path), flag, "99999")
        assert p.returncode == 2 and f"argument {flag}: '99999' is not a port" in p.stderr


def test_bad_security_inputs_are_named_all_at_once(tmp_path: Path) -> None:
    (tmp_path / "certs").mkdir()
    (tmp_path / "certs" / "ca.pem").write_text("x")
    p = run("run", "ch3_consensus", "--tls", str(tmp_path / "certs"), "--set", "time.duration_s=1")
    assert p.returncode == 2
    assert (
        "missing router.pem" in p.stderr
        and "missing agent-r6.key" in p.stderr
        and "missing ca.pem" not in p.stderr
    )
    bad = tmp_path / "acl.json"
    bad.write_text("{not json")
    p = run(
        "router",
        "--acl-file",
        str(bad),
        "--tls-cert",
        str(tmp_path / "nope.pem"),
        "--listen",
        "tcp/127.0.0.1:1",
    )
    assert p.returncode == 2
    assert "--acl-file" in p.stderr and "not a JSON file" in p.stderr
    assert (
        "--tls-cert" in p.stderr
        and "no such file" in p.stderr
        and "--tls-cert and --tls-key go together" in p.stderr
    )


def test_formation_secure_writes_private_credentials_and_the_graph_rules(tmp_path: Path) -> None:
    p = run("secure", "ch3_consensus", "--out", str(tmp_path / "sec"))
    assert p.returncode == 0, p.stderr
    creds = dict(
        line.split(":") for line in (tmp_path / "sec" / "credentials").read_text().splitlines()
    )
    assert set(creds) == {"plant", "reference", *(f"agent-r{i}" for i in range(1, 7))}
    assert len(set(creds.values())) == len(creds)  # one password each
    assert (tmp_path / "sec" / "credentials").stat().st_mode & 0o077 == 0
    acl = json.loads((tmp_path / "sec" / "acl.json").read_text())
    assert acl["default_permission"] == "deny"
    receive = {r["id"]: r["key_exprs"] for r in acl["rules"]}["agent-r6/receive"]
    assert sorted(receive) == sorted(
        [
            "formation/*/robot/r6/measurement",
            "formation/*/robot/r1/shared",
            "formation/*/robot/r5/shared",
            "formation/*/control",
        ]
    )  # r6: neighbours r1, r5; not pinned


def test_the_link_emulator_names_bad_flags() -> None:
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "formation.deploy.netemu",
            "--hub",
            "h",
            "--spokes",
            "a",
            "--delay-ms",
            "-5",
            "--loss",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert (
        "--delay-ms must be >= 0 (got -5.0)" in p.stderr
        and "--loss must be in [0, 1) (got 1.0)" in p.stderr
    )


def test_version_and_every_option_has_help() -> None:
    import argparse

    from formation.parser import build_parser

    out = subprocess.run(
        [sys.executable, "-m", "formation", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.startswith("formation-cosim "), out.stderr
    missing = []

    def walk(parser: argparse.ArgumentParser, name: str) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub, p in action.choices.items():
                    walk(p, f"{name} {sub}")
            elif action.help is None:
                missing.append(f"{name}: {action.dest}")

    walk(build_parser(), "formation")
    assert not missing, missing


def test_a_run_whose_fmus_are_refused_writes_no_run_directory(tmp_path: Path) -> None:
    out = tmp_path / "run"
    for layout in ("inprocess", "processes"):
        done = subprocess.run(
            [sys.executable, "-m", "formation", "run", "--layout", layout, "--out", str(out)]
            + ["--set", 'robots.r1.backend="fmu"', "--set", f'robots.r1.fmu="{tmp_path}/x.fmu"'],
            capture_output=True,
            text=True,
        )
        assert done.returncode == 2, done.stderr
        assert "robots.r1.fmu: no such file" in done.stderr
        assert not out.exists()


def test_to_pandas_is_the_long_table(tmp_path: Path) -> None:
    from formation import run_inprocess
    from plant import Trace
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=0.5"]), tmp_path / "r")
    t = Trace.load(r.run_dir)
    df = t.to_pandas()
    assert len(df) == len(t.t) * (len(t.robots) + 1)  # (and the reference)
    assert list(df.columns) == list(t.to_columns())


def test_sweep_figures_label_their_axes_in_words_and_units() -> None:
    from formation.experiments.plots import axis_label, metric_label

    assert axis_label("network.delay") == "delay (ticks)"
    assert axis_label("controller.beta") == "controller.beta"  # (unknown keys as written)
    assert metric_label("pattern_m_max_last_quarter") == (
        "pattern error (m), largest in the last quarter"
    )
    assert metric_label("heading_rad_final") == "heading error (rad), final"
    assert metric_label("settling_pattern_s") == "settling time of the pattern error (s)"
    assert metric_label("decay_rate") == "decay rate of the pattern error (1/s)"


def test_export_says_when_a_run_was_aborted_or_is_incomplete(tmp_path: Path) -> None:
    from formation import run_inprocess
    from plant import TRACE_FILE
    from scenarios import load_scenario

    # (a mass of 1e-300 kg: the FMU's doStep fails some ticks in)
    sets = ["time.duration_s=1", 'robot.backend="fmu"', "robots.r3.mass_kg=1e-300"]
    r = run_inprocess(load_scenario("ch4_adaptive", sets), tmp_path / "aborted")
    assert not r.ok
    cmd = [sys.executable, "-m", "formation", "export"]
    out = subprocess.run(
        [*cmd, str(r.run_dir), "--csv", str(tmp_path / "a.csv")], capture_output=True, text=True
    )
    assert out.returncode == 0 and "warning: the run was aborted at tick " in out.stderr
    s = load_scenario("ch3_consensus", ["controller.alpha=1e308", "run.tick_timeout_s=0.5"])
    r = run_inprocess(s, tmp_path / "at-once")  # (aborted before its first tick closed)
    out = subprocess.run(
        [*cmd, str(r.run_dir), "--csv", str(tmp_path / "n.csv")], capture_output=True, text=True
    )
    assert out.returncode == 1 and "holds no tick" in out.stderr
    ok = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=1"]), tmp_path / "ok")
    data = (ok.run_dir / TRACE_FILE).read_bytes()
    (ok.run_dir / TRACE_FILE).write_bytes(data[: len(data) // 2])  # cut: no end record
    out = subprocess.run(
        [*cmd, str(ok.run_dir), "--csv", str(tmp_path / "b.csv")], capture_output=True, text=True
    )
    assert out.returncode == 0 and "warning: the run is incomplete (no end record)" in out.stderr


def test_a_missing_extra_is_named_with_its_install_line(tmp_path: Path) -> None:
    """An optional part that is not installed (pyarrow, the Foxglove SDK) is an ImportError
    that names the extra (not a SystemExit from library code); the command says it and exits 1,
    the CSV written before it kept."""
    from formation import run_inprocess
    from primitives import MissingExtra
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=0.2"]), tmp_path / "r")
    code = (
        "import sys\n"
        "sys.modules['pyarrow'] = None\n"  # (an import of it now fails, as where it is missing)
        "from formation.message_path import choose\n"
        "choose()\n"
        "from formation.cli import run\n"
        "sys.exit(run(sys.argv[1:]))\n"
    )
    csv_out, parquet = tmp_path / "t.csv", tmp_path / "t.parquet"
    done = subprocess.run(
        [sys.executable, "-c", code, "export", str(r.run_dir), "--csv", str(csv_out)]
        + ["--parquet", str(parquet)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1, done.stderr
    assert "pyarrow: pip install 'formation-cosim[parquet]'" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and csv_out.stat().st_size > 0
    assert not parquet.exists()
    assert issubclass(MissingExtra, ImportError)


def test_a_large_formation_s_figures_draw_a_bundle_not_a_legend_of_each(tmp_path: Path) -> None:
    """Up to MANY_ROBOTS robots each has a named line; a ring of 300 is drawn as one bundle,
    its median and its extremes (a legend of 300 names would cover the plot), and its report
    says nothing of matplotlib's troubles with such a legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from formation.experiments.generate import ring_scenario
    from formation.observe.lines import MANY_ROBOTS, legend, robot_lines

    t = np.linspace(0.0, 1.0, 11)
    for n in (5, MANY_ROBOTS + 1):
        ys = np.outer(t, np.arange(n, dtype=float))
        fig, ax = plt.subplots()
        robot_lines(ax, t, ys, [f"r{j + 1}" for j in range(n)])
        legend(ax, n)
        names = [x.get_text() for x in ax.get_legend().get_texts()]
        if n == 5:
            assert names == ["r1", "r2", "r3", "r4", "r5"]
        else:
            assert names == [f"each of {n} robots", "median", "lowest and highest"]
            np.testing.assert_allclose(ax.lines[0].get_ydata(), np.median(ys, axis=1))
            np.testing.assert_allclose(ax.lines[2].get_ydata(), ys.max(axis=1))
        plt.close(fig)

    path = tmp_path / "ring_300.json"
    path.write_text(json.dumps(ring_scenario(300, duration_s=0.5)))
    out = tmp_path / "r"
    p = run("run", str(path), "--layout", "inprocess", "--out", str(out), "--quiet")
    assert p.returncode == 0, p.stderr
    assert "Warning" not in p.stderr, p.stderr
    written = sorted(f.name for f in (out / "figures").iterdir())
    assert "fig3_4_trajectories.png" in written and "velocities.png" in written
