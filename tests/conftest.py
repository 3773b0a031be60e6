"""Shared fixtures: scenario runs over the in-memory bus, each run once per test session.

The suite is an entry point: it chooses which code runs the message path (the compiled modules
where they are those of the sources) before anything else of the project is imported.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

from formation.message_path import choose

choose()  # (first: the rest imports the packages)

import pytest
from hypothesis import settings

from formation import RunResult, run_inprocess
from plant import Trace
from scenarios import load_scenario

RunFn = Callable[..., tuple[RunResult, Trace]]

# CI replays a fixed set of property-test examples (the same every run, so a landing never hangs on
# a new random draw); developers' runs keep exploring new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session")
def _run_cache(tmp_path_factory: pytest.TempPathFactory) -> RunFn:
    cache: dict[tuple[str, tuple[str, ...]], tuple[RunResult, Trace]] = {}

    def run(
        name: str, overrides: Sequence[str] = (), fresh: bool = False
    ) -> tuple[RunResult, Trace]:
        key = (name, tuple(overrides))
        if fresh or key not in cache:
            out = tmp_path_factory.mktemp("run")
            result = run_inprocess(load_scenario(name, overrides), out)
            assert result.ok, result.error
            cache[key] = (result, Trace.load(out))
            if fresh:
                return cache.pop(key)
        return cache[key]

    return run


@pytest.fixture
def run_scenario(_run_cache: RunFn) -> RunFn:
    """Run a shipped scenario in process with overrides; return the result and its trace.

    Runs are cached for the session (a trace is read-only data); ``fresh=True`` runs again.
    """
    return _run_cache


@pytest.fixture(scope="session")
def unitbot(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Path]:
    """Robot FMUs built from tests/fixtures/unitbot (C of its own, in its own units): ``unitbot(
    wheels=False, declared=True, w_rad=False)`` builds one (once a session) and returns its
    path: wheel speeds in rpm and a pose in cm and degrees (``wheels``), or v in m/s and w in
    deg/s (rad/s with ``w_rad``) with the heading in degrees; its model description declares
    its units (``declared``) or none."""
    import importlib.util

    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler: the unit robots' FMUs cannot be built")
    where = Path(__file__).resolve().parent / "fixtures" / "unitbot" / "build.py"
    spec = importlib.util.spec_from_file_location("unitbot_build", where)
    assert spec is not None and spec.loader is not None
    builder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    dest = tmp_path_factory.mktemp("unitbot")
    built: dict[tuple[bool, bool, bool], Path] = {}

    def make(wheels: bool = False, declared: bool = True, w_rad: bool = False) -> Path:
        key = (wheels, declared, w_rad)
        if key not in built:
            built[key] = builder.build(dest, wheels, declared, w_rad)
        return built[key]

    return make


@pytest.fixture(scope="session")
def diffdrive_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The hand-written robot FMU of tests/fixtures/diffdrive (not made by the project's FMU
    code): its C source compiled with gcc against fmpy's FMI headers, zipped with its model
    description."""
    import fmpy

    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.skip("no C compiler: the hand-written FMU cannot be built")
    src = Path(__file__).resolve().parent / "fixtures" / "diffdrive"
    dest = tmp_path_factory.mktemp("diffdrive")
    so = dest / "diffdrive.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    cmd = [gcc, "-shared", "-fPIC", "-O2", f"-I{headers}", str(src / "diffdrive.c"), "-o", str(so)]
    subprocess.run(cmd, check=True, capture_output=True)
    fmu = dest / "diffdrive.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.write(src / "modelDescription.xml", "modelDescription.xml")
        z.write(so, "binaries/linux64/diffdrive.so")
        z.write(src / "diffdrive.c", "sources/diffdrive.c")
    return fmu
