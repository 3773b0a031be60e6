"""The compiled message path (setup.py, formation/message_path.py): in use after the README's
install, the same results as the Python sources bit for bit, and never stale."""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest

from formation import message_path
from plant import read_records

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def test_the_install_compiled_the_message_path() -> None:
    # this machine has a C compiler and Python's headers (the FMU tests need them too)
    assert message_path.status() == message_path.COMPILED, message_path.status()
    import agents.node
    import bus.codec
    import plant.node

    for module in (agents.node, bus.codec, plant.node):
        assert module.__file__ is not None and module.__file__.endswith(".so"), module.__file__


def run(tmp_path: Path, name: str, scenario: str, overrides: list[str], pure: bool) -> bytes:
    env = {k: v for k, v in os.environ.items() if k != message_path.PURE_ENV}
    if pure:
        env[message_path.PURE_ENV] = "1"
    out = tmp_path / name
    sets = [a for o in overrides for a in ("--set", o)]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "formation",
            "run",
            scenario,
            "--layout",
            "inprocess",
            "--no-report",
            "--out",
            str(out),
            *sets,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["versions"]["message_path"] == (
        "python (FORMATION_PURE_PYTHON=1)" if pure else "compiled (mypyc)"
    )
    records, note = read_records(out / "trace.msgpack")
    assert note is None and records[-1]["type"] == "end" and records[-1]["status"] == "ok"
    return msgpack.packb(
        records[1:]
    )  # every record but the header (run id, creation time), as bytes


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("ch3_consensus", ["time.duration_s=5"]),
        # lossy, delayed links (the link model)
        (
            "ch3_consensus",
            [
                "time.duration_s=3",
                "network.delay={model='uniform', max_ticks=3}",
                "network.loss={model='gilbert_elliott', p_gb=0.1, p_bg=0.4}",
            ],
        ),
        ("ch2_five", ["time.duration_s=31"]),  # leader-follower, through the disturbance at 30 s
        ("ch4_adaptive", ["time.duration_s=2"]),  # the dynamic robot (torques) and its integrator
    ],
)
def test_compiled_and_python_give_the_same_trace_bit_for_bit(
    tmp_path: Path, scenario: str, overrides: list[str]
) -> None:
    compiled = run(tmp_path, "compiled", scenario, overrides, pure=False)
    python = run(tmp_path, "python", scenario, overrides, pure=True)
    assert len(compiled) > 10_000
    assert compiled == python


def fake_install(root: Path, source: str = "x = 1\n") -> Path:
    """A checkout with one compiled module ``pkg.mod`` and its record."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    (root / "pkg").mkdir()
    (root / "pkg" / "mod.py").write_text(source)
    (root / "pkg" / f"mod{suffix}").write_bytes(b"")
    (root / f"grp__mypyc{suffix}").write_bytes(b"")
    record = root / "_compiled.json"
    record.write_text(
        json.dumps(
            {"group": "grp", "modules": {"pkg.mod": hashlib.sha256(source.encode()).hexdigest()}}
        )
    )
    return record


def test_an_edited_source_runs_as_python_and_says_which(tmp_path: Path) -> None:
    record = fake_install(tmp_path)
    assert message_path.check(tmp_path, record, {}) == (True, "", ["pkg.mod"], [])
    (tmp_path / "pkg" / "mod.py").write_text("x = 2\n")
    compiled, why, names, _ = message_path.check(tmp_path, record, {})
    assert not compiled and names == ["pkg.mod"]
    assert "pkg/mod.py changed since it was compiled" in why and "pip install -e ." in why


def test_a_failed_compile_or_the_switch_runs_the_python(tmp_path: Path) -> None:
    record = fake_install(tmp_path)
    assert message_path.check(tmp_path, record, {message_path.PURE_ENV: "1"})[:2] == (
        False,
        "FORMATION_PURE_PYTHON=1",
    )
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    (tmp_path / "pkg" / f"mod{suffix}").unlink()
    assert "pkg.mod was not compiled" in message_path.check(tmp_path, record, {})[1]
    (tmp_path / f"grp__mypyc{suffix}").unlink()
    assert "compiled library is missing" in message_path.check(tmp_path, record, {})[1]
    assert message_path.check(tmp_path, tmp_path / "none.json", {}) == (
        False,
        message_path.NOT_COMPILED,
        [],
        [],
    )
    record.write_text("{not json")
    assert "unreadable _compiled.json" in message_path.check(tmp_path, record, {})[1]


def test_a_changed_or_missing_c_module_runs_the_python(tmp_path: Path) -> None:
    record = fake_install(tmp_path)
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    (tmp_path / "pkg" / "fast.c").write_text("/* C */\n")
    (tmp_path / "pkg" / f"fast{suffix}").write_bytes(b"")
    r = json.loads(record.read_text())
    record.write_text(
        json.dumps({**r, "c": {"pkg.fast": hashlib.sha256(b"/* C */\n").hexdigest()}})
    )
    assert message_path.check(tmp_path, record, {}) == (True, "", ["pkg.mod"], ["pkg.fast"])
    (tmp_path / "pkg" / "fast.c").write_text("/* C, edited */\n")
    compiled, why, _, _ = message_path.check(tmp_path, record, {})
    assert not compiled and "pkg/fast.c changed since it was built" in why
    (tmp_path / "pkg" / f"fast{suffix}").unlink()
    assert "pkg.fast was not built" in message_path.check(tmp_path, record, {})[1]


def test_the_python_sources_load_ahead_of_the_compiled_modules(tmp_path: Path) -> None:
    # the finder the fallback installs serves the .py even where an extension module shadows it,
    # and keeps the C modules out
    fake_install(tmp_path, "value = 'from the source'\n")
    finder = message_path.PythonOnly(tmp_path, ["pkg.mod"], ["pkg.fast"])
    assert finder.find_spec("pkg.other", None) is None
    with pytest.raises(ModuleNotFoundError, match="pkg.fast is not used"):
        finder.find_spec("pkg.fast", None)
    spec = finder.find_spec("pkg.mod", None)
    assert spec is not None and spec.origin == str(tmp_path / "pkg" / "mod.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    assert module.value == "from the source"


def test_a_stale_checkout_warns_once_and_runs_every_process_as_python(tmp_path: Path) -> None:
    # a copy of the checkout with the compiled modules, one source edited afterwards
    copy = tmp_path / "checkout"
    for package in ("primitives", "agents", "bus", "plant", "scenarios", "formation"):
        shutil.copytree(ROOT / package, copy / package)
    for library in ROOT.glob("*__mypyc*"):
        shutil.copy(library, copy)
    src = copy / "bus" / "links.py"
    src.write_text(src.read_text() + "\n# edited\n")
    env = {k: v for k, v in os.environ.items() if k != message_path.PURE_ENV}
    env["PYTHONPATH"] = str(copy)
    code = (
        "import os; import formation.message_path as f; status = f.choose(); import bus.links as "
        "m, bus.codec as c; "
        "print(status); print(m.__file__); print(os.environ.get('FORMATION_PURE_PYTHON')); "
        "print(c._WIRE)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    status, path, inherited, wire = proc.stdout.splitlines()
    assert status.startswith("python (bus/links.py changed since it was compiled")
    assert path == str(src)
    assert inherited == "1"  # what it starts runs the Python too, without saying it again
    assert wire == "None"  # and no C of ours either
    assert proc.stderr.count("running the Python code of the message path") == 1
