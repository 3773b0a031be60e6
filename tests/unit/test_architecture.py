"""The layout's rules, checked on the source: which package may import which (and, inside the
application, which room which), no import cycle anywhere (imports inside functions included),
importing changes nothing, the numeric cores import no I/O, only the transport imports zenoh,
and a controller process imports neither numpy nor the plant.

    formation                 the application: imported by nothing of the project
    agents     plant          never each other
    scenarios
    bus
    primitives                imports nothing of the project

    formation's rooms         cli, parser, __main__: any room
      experiments  deploy     experiments: run and observe; deploy: run
      run          observe    never each other
      files, message_path     (shared helpers of the rooms)
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("primitives", "bus", "scenarios", "plant", "agents", "formation")
ALLOWED = {  # package -> the packages of the project it may import (itself included)
    "primitives": {"primitives"},
    "bus": {"primitives", "bus"},
    "scenarios": {"primitives", "bus", "scenarios"},
    "plant": {"primitives", "bus", "scenarios", "plant"},
    "agents": {"primitives", "bus", "scenarios", "agents"},
    "formation": set(PACKAGES),
}
ROOMS = {  # a room of the application -> the modules of formation it may import beyond itself
    "formation.run": {"formation.files", "formation.message_path"},
    "formation.observe": {"formation.files", "formation.lifetime"},
    "formation.experiments": {
        "formation.run",
        "formation.observe",
        "formation.files",
        "formation.message_path",
    },
    "formation.deploy": {"formation.run"},
    "formation.ros2": {
        "formation.observe",
        "formation.files",
        "formation.arguments",
        "formation.lifetime",
    },
}
NUMERIC_CORES = (
    "agents/laws.py",
    "agents/contract.py",
    "agents/leader_follower.py",
    "agents/torque.py",
    "agents/neuro.py",
    "plant/dynamics.py",
    *(f"primitives/{p.name}" for p in (ROOT / "primitives").glob("*.py")),
)
IO = {"zenoh", "fmpy", "matplotlib", "argparse", "msgpack", "socket", "subprocess", "pyarrow", "os"}


def modules() -> dict[str, Path]:
    """Every module of the project's packages, by dotted name."""
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            out[name] = f
    return out


def imports(path: Path, top_level_only: bool = False) -> set[str]:
    """The absolute modules ``path`` imports (anywhere in it, or at its top level only)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(_walk_run(tree))
    out: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _walk_run(node: ast.AST) -> list[ast.AST]:
    """Every node that can run: what stands under ``if TYPE_CHECKING:`` never does."""
    out = [node]
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and getattr(child.test, "id", None) == "TYPE_CHECKING":
            for other in child.orelse:
                out += _walk_run(other)
            continue
        out += _walk_run(child)
    return out


def project(name: str) -> str | None:
    """The package of the project ``name`` belongs to (None for other libraries)."""
    top = name.split(".")[0]
    return top if top in PACKAGES else None


def test_each_package_imports_only_the_packages_below_it() -> None:
    wrong = []
    for name, path in modules().items():
        pkg = name.split(".")[0]
        for m in imports(path):
            other = project(m)
            if other is not None and other not in ALLOWED[pkg]:
                wrong.append(f"{path.relative_to(ROOT)} imports {m}")
    assert not wrong, "\n".join(wrong)


def _room(module: str) -> str | None:
    return next((r for r in ROOMS if module == r or module.startswith(r + ".")), None)


def test_each_room_of_the_application_imports_only_the_rooms_it_may() -> None:
    wrong = []
    for name, path in modules().items():
        room = _room(name)
        if room is None:
            continue
        for m in imports(path):
            if project(m) != "formation" or _room(m) == room:
                continue
            if not any(m == a or m.startswith(a + ".") for a in ROOMS[room]):
                wrong.append(f"{path.relative_to(ROOT)} imports {m}")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle() -> None:
    """Imports inside functions count: a cycle that only runs later is still a cycle. (A
    module's own packages are not counted: Python has them initialised before it.)"""
    mods = modules()
    graph = {
        name: {m for m in imports(path) if m in mods and not name.startswith(m + ".") and m != name}
        for name, path in mods.items()
    }
    done: set[str] = set()

    def visit(name: str, stack: list[str]) -> None:
        if name in stack:
            raise AssertionError(
                "import cycle: " + " -> ".join([*stack[stack.index(name) :], name])
            )
        if name in done:
            return
        for m in sorted(graph[name]):
            visit(m, [*stack, name])
        done.add(name)

    for name in sorted(mods):
        visit(name, [])


def test_importing_any_module_changes_nothing() -> None:
    """No hook installed, no environment written, nothing printed: the entry points choose."""
    code = (
        "import importlib, io, json, os, sys, contextlib\n"
        "before = (list(sys.meta_path), dict(os.environ))\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):\n"
        f"    for name in {sorted(modules())!r}:\n"
        "        if name != 'formation.__main__':\n"
        "            importlib.import_module(name)\n"
        "print(json.dumps([sys.meta_path == before[0], dict(os.environ) == before[1], "
        "out.getvalue()]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    same_hooks, same_env, printed = json.loads(out.stdout.strip().splitlines()[-1])
    assert same_hooks and same_env and printed == ""


def test_numeric_cores_import_no_io() -> None:
    for name in NUMERIC_CORES:
        mods = {m.split(".")[0] for m in imports(ROOT / name)}
        assert not mods & IO, (name, mods & IO)


def test_only_the_transport_imports_zenoh() -> None:
    for name, path in modules().items():
        if name != "bus.zenoh_transport":
            assert "zenoh" not in {m.split(".")[0] for m in imports(path)}, path


def test_a_consensus_controller_process_imports_neither_numpy_nor_the_plant() -> None:
    """Every robot is a process: what one imports is paid N times at start (numpy alone is
    much of an agent's start-up), and a controller has no business with the plant's code."""
    code = (
        "import sys\n"
        "from formation.message_path import choose\n"
        "choose()\n"
        "import formation.cli, formation.run.process, bus.zenoh_transport\n"
        "from agents import AgentNode, ReferenceNode\n"
        "from bus.codec import latency_summary\n"
        "from primitives import Histogram\n"
        "from scenarios import load_scenario\n"
        "s = load_scenario('ch3_consensus').agent_view()\n"
        "nodes = [AgentNode(s, r, 'run', 'p') for r in s.ids] + [ReferenceNode(s, 'run', 'p')]\n"
        "h = Histogram()\n"
        "h.add(1000)\n"
        "latency_summary({'shared': h})\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', "
        "'matplotlib', 'fmpy', 'plant')\n"
        "             or m in ('formation.run.inprocess', 'formation.run.processes')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout[:500]
