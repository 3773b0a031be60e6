"""Which code runs the message path: the modules compiled at install, or their sources.

``setup.py`` compiles the modules every message and tick go through (mypyc, where a C compiler
is available) and builds the C codec ``bus._wire``, and records the hash of each source in
``_compiled.json``. Python imports a compiled module in place of its source, so after a source
is edited the compiled one would still run. The entry points (the ``formation`` command, which
every process of a run is, the test suite and the benchmarks) therefore call ``choose()`` before
they import anything else of the project: where a source changed since it was compiled, a
compiled module is missing or ``FORMATION_PURE_PYTHON=1`` is set, it makes every recorded module
load from its source (all of them: compiled modules call each other directly, so a mix would
still run old code), keeps the C codec out (the codec has a Python path of its own) and says so
once. ``status()`` says what runs; the manifest records it.

Importing this module changes nothing; a script of yours that imports the packages without
calling ``choose()`` gets what Python finds (the compiled modules, after an install).
``choose()`` also sets, for this process and those it starts, what every process of a run
shares: the FMU host's entry point, and numpy's BLAS on one thread.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType

ROOT = (
    Path(__file__).resolve().parent.parent
)  # where the packages are (the checkout, or site-packages)
RECORD = Path(__file__).with_name("_compiled.json")
PURE_ENV = "FORMATION_PURE_PYTHON"
COMPILED = "compiled (mypyc)"
NOT_COMPILED = (
    "not compiled at install (no C compiler or Python headers, mypyc refused the code, or "
    "FORMATION_PURE_PYTHON=1; `pip install -v -e .` shows which)"
)
FMU_HOST_ENV = "FORMATION_FMU_HOST"  # (plant.fmu.host.HOST_MODULE_ENV)
PROBE = "bus.codec"  # a compiled module every process imports: what it is, the rest is


def source_of(root: Path, module: str) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def check(
    root: Path, record_path: Path, env: Mapping[str, str]
) -> tuple[bool, str, list[str], list[str]]:
    """(the compiled code can run, why not, the compiled modules, the C modules) of an install."""
    try:
        record = json.loads(record_path.read_text())
        modules: dict[str, str] = dict(record["modules"])
        group = str(record["group"])
        c_modules: dict[str, str] = dict(record.get("c", {}))
    except FileNotFoundError:
        return False, NOT_COMPILED, [], []
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return False, f"unreadable {record_path.name} ({exc})", [], []
    names, c_names = sorted(modules), sorted(c_modules)
    if env.get(PURE_ENV) == "1":
        return False, f"{PURE_ENV}=1", names, c_names
    for name in c_names:
        why = _out_of_date(
            root, name, source_of(root, name).with_suffix(".c"), c_modules[name], "built", "builds"
        )
        if why:
            return False, why, names, c_names
    if not (root / f"{group}__mypyc{importlib.machinery.EXTENSION_SUFFIXES[0]}").exists():
        return (
            False,
            "the compiled library is missing (compiling failed at install)",
            names,
            c_names,
        )
    for name in names:
        why = _out_of_date(root, name, source_of(root, name), modules[name], "compiled", "compiles")
        if why:
            return False, why, names, c_names
    return True, "", names, c_names


def _out_of_date(root: Path, name: str, src: Path, recorded: str, made: str, makes: str) -> str:
    """Why module ``name``, made from ``src``, cannot run (nothing if it can)."""
    if not src.with_name(src.stem + importlib.machinery.EXTENSION_SUFFIXES[0]).exists():
        return f"{name} was not {made} (compiling failed at install)"
    try:
        digest = hashlib.sha256(src.read_bytes()).hexdigest()
    except OSError:
        return f"{src.relative_to(root)} is missing"
    if digest != recorded:
        rel = src.relative_to(root)
        return f"{rel} changed since it was {made} (`pip install -e .` {makes} it again)"
    return ""


class PythonOnly(importlib.abc.MetaPathFinder):
    """Load the compiled modules from their ``.py`` files and keep the C modules out."""

    def __init__(self, root: Path, names: Sequence[str], c_names: Sequence[str] = ()) -> None:
        self.root = root
        self.names = frozenset(names)
        self.c_names = frozenset(c_names)

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname in self.c_names:
            raise ModuleNotFoundError(
                f"{fullname} is not used: the message path runs its Python code", name=fullname
            )
        if fullname not in self.names:
            return None
        return importlib.util.spec_from_file_location(fullname, source_of(self.root, fullname))


_chosen: str | None = None


def choose(env: Mapping[str, str] | None = None) -> str:
    """Make the message path run the compiled modules if they are those of the sources, else
    the sources (saying why once per run: the processes it starts inherit the choice through
    ``FORMATION_PURE_PYTHON``). Returns ``status()``. Call it before importing the packages."""
    global _chosen
    env = os.environ if env is None else env
    if _chosen is not None:
        return _chosen
    # the FMU host a plant starts is an entry point too (plant/fmu/host.py starts this module)
    os.environ.setdefault(FMU_HOST_ENV, "formation.run.fmu_host")
    # numpy's OpenBLAS starts a pool of threads that spin for a while on the run's cores; no
    # process of a run does linear algebra that a pool would speed up
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    compiled, why, names, c_names = check(ROOT, RECORD, env)
    if compiled or not names:
        _chosen = COMPILED if compiled else f"python ({why})"
        return _chosen
    early = [n for n in names if n in sys.modules]
    sys.meta_path.insert(0, PythonOnly(ROOT, names, c_names))
    if env.get(PURE_ENV) != "1":
        os.environ[PURE_ENV] = "1"
        print(
            f"formation: running the Python code of the message path, not the compiled one: {why}",
            file=sys.stderr,
        )
    if early:
        print(
            f"formation: {', '.join(early)} were imported before the message path was chosen",
            file=sys.stderr,
        )
    _chosen = f"python ({why})"
    return _chosen


def status() -> str:
    """What runs the message path: ``compiled (mypyc)`` or ``python (why)``."""
    if _chosen is not None:
        return _chosen
    module = sys.modules.get(PROBE)
    path = getattr(module, "__file__", None) or ""
    if path.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)):
        return COMPILED
    return (
        "python (the message path was not chosen: formation.message_path.choose() was not called)"
    )
