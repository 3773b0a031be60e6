"""Which code runs the message path: the modules compiled by mypyc at install, or their sources.

``setup.py`` compiles the modules of the message path (where a C compiler is available) and
records each source's hash in ``_compiled.json``. A compiled module is imported instead of its
source, so after a source is edited the compiled one would still run: at the first import of
``formation`` (every entry point starts there) this module checks the record, and if a source
has changed, a compiled module is missing or ``FORMATION_PURE_PYTHON=1`` is set, it makes every
recorded module load from its source (all of them: compiled modules call each other directly,
so a mix would still run old code) and says so once. ``STATUS`` says what runs; the manifest
records it. The C modules written by hand (``bus._wire``) are in the record too, with their
sources' hashes: where the Python code runs, or one of them changed since it was built, none of
them is imported (their callers have a Python path of their own).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent  # where the packages are (the checkout, or site-packages)
RECORD = Path(__file__).with_name("_compiled.json")
PURE_ENV = "FORMATION_PURE_PYTHON"
NOT_COMPILED = ("not compiled at install (no C compiler or Python headers, mypyc refused the code, or "
                "FORMATION_PURE_PYTHON=1; `pip install -v -e .` shows which)")


C_MODULES = ("bus._wire",)  # (setup.py's C_EXTENSIONS)


def source_of(root: Path, module: str) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def check(root: Path, record_path: Path, env: dict[str, str] | os._Environ[str]) -> tuple[bool, str, list[str]]:
    """(compiled code in use, why not, the recorded modules)."""
    try:
        record = json.loads(record_path.read_text())
        modules: dict[str, str] = dict(record["modules"])
        group = str(record["group"])
    except FileNotFoundError:
        return False, NOT_COMPILED, []
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return False, f"unreadable {record_path.name} ({exc})", []
    names = sorted(modules)
    if env.get(PURE_ENV) == "1":
        return False, f"{PURE_ENV}=1", names
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    try:
        c_modules: dict[str, str] = dict(record.get("c", {}))
    except (TypeError, ValueError) as exc:
        return False, f"unreadable {record_path.name} ({exc})", names
    for name, recorded in sorted(c_modules.items()):
        why = _out_of_date(root, name, source_of(root, name).with_suffix(".c"), recorded, "built", "builds")
        if why:
            return False, why, names
    if not (root / f"{group}__mypyc{suffix}").exists():
        return False, "the compiled library is missing (compiling failed at install)", names
    for name in names:
        why = _out_of_date(root, name, source_of(root, name), modules[name], "compiled", "compiles")
        if why:
            return False, why, names
    return True, "", names


def _out_of_date(root: Path, name: str, src: Path, recorded: str, made: str, makes: str) -> str:
    """Why module ``name``, made from ``src``, cannot run (nothing if it can)."""
    if not src.with_name(src.stem + importlib.machinery.EXTENSION_SUFFIXES[0]).exists():
        return f"{name} was not {made} (compiling failed at install)"
    try:
        digest = hashlib.sha256(src.read_bytes()).hexdigest()
    except OSError:
        return f"{src.relative_to(root)} is missing"
    if digest != recorded:
        return f"{src.relative_to(root)} changed since it was {made} (`pip install -e .` {makes} it again)"
    return ""


class SourcesFirst(importlib.abc.MetaPathFinder):
    """Load the given modules from their ``.py`` files, ahead of any compiled module."""

    def __init__(self, root: Path, names: Sequence[str]) -> None:
        self.root = root
        self.names = frozenset(names)

    def find_spec(self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in self.names:
            return None
        return importlib.util.spec_from_file_location(fullname, source_of(self.root, fullname))


def _install() -> str:
    compiled, why, names = check(ROOT, RECORD, os.environ)
    built = set(json.loads(RECORD.read_text()).get("c", {})) if compiled else set()
    for name in C_MODULES:
        if name not in built:  # (also a stale build the record does not know of)
            sys.modules.setdefault(name, None)  # type: ignore[arg-type]  # (None: `import` raises ImportError)
    if compiled:
        return "compiled (mypyc)"
    if names:
        sys.meta_path.insert(0, SourcesFirst(ROOT, names))
        early = [n for n in names if n in sys.modules]
        if os.environ.get(PURE_ENV) != "1":
            # once per run: the processes this one starts inherit the choice, silently
            os.environ[PURE_ENV] = "1"
            print(f"formation: running the Python code of the message path, not the compiled one: {why}", file=sys.stderr)
        if early:
            print(f"formation: {', '.join(early)} were imported compiled before formation was: import formation first", file=sys.stderr)
    return f"python ({why})"


STATUS = _install()
