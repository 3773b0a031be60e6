"""Dependency rules: the numeric cores import no I/O; agents and plant never import each other;
only bus/zenoh_transport.py imports zenoh."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE_MODULES = ("formation.curves", "formation.errors", "formation.geometry", "formation.integrate", "formation.stats")


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def test_agents_and_plant_never_import_each_other() -> None:
    for f in files("agents"):
        assert not any(m == "plant" or m.startswith("plant.") for m in imports(f)), f
    for f in files("plant"):
        assert not any(m == "agents" or m.startswith("agents.") for m in imports(f)), f


def test_runtime_packages_use_only_the_core_of_formation() -> None:
    for pkg in ("agents", "plant", "bus", "scenarios"):
        for f in files(pkg):
            for m in imports(f):
                if m == "formation" or m.startswith("formation."):
                    assert m in CORE_MODULES, (f, m)


def test_numeric_cores_import_no_io() -> None:
    banned = {"zenoh", "fmpy", "matplotlib", "argparse", "msgpack", "socket", "subprocess"}
    for name in ("agents/laws.py", "agents/contract.py", "formation/geometry.py", "formation/integrate.py",
                 "formation/curves.py"):
        mods = {m.split(".")[0] for m in imports(ROOT / name)}
        assert not mods & banned, (name, mods & banned)


def test_only_the_transport_imports_zenoh() -> None:
    for pkg in ("agents", "plant", "bus", "scenarios", "formation"):
        for f in files(pkg):
            if f.name == "zenoh_transport.py":
                continue
            assert "zenoh" not in {m.split(".")[0] for m in imports(f)}, f


def test_a_consensus_controller_process_imports_neither_numpy_nor_the_plant() -> None:
    """Every robot is a process: what one imports is paid N times at start (numpy alone was
    ~40 % of an agent's start-up CPU and ~11 MB of its memory; the plant's side and the
    launcher's, which formation.processes used to import for every role, ~15 % of its imports)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import formation.cli, formation.processes, bus.zenoh_transport\n"
        "from agents.node import AgentNode\n"
        "from agents.reference import ReferenceNode\n"
        "from bus.codec import latency_summary\n"
        "from scenarios import load_scenario\n"
        "s = load_scenario('ch3_consensus').agent_view()\n"
        "nodes = [AgentNode(s, r, 'run', 'p') for r in s.ids]\n"
        "latency_summary({'shared': [1000, 2000, 4000]})\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'matplotlib', 'fmpy', 'plant')\n"
        "             or m in ('formation.launch', 'bus.memory')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stdout[:500]
