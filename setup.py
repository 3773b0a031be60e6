"""The build: metadata is in pyproject.toml; here, the compiled message path.

The modules every message and every tick go through (``COMPILED``) are compiled to C by mypyc
(part of mypy: the same type annotations the suite checks) when the machine has a C compiler
and Python's headers, and the lockstep messages' codec ``bus/_wire.c`` is built beside them.
Python imports a compiled module in place of its source; the entry points run the sources
instead (``formation/message_path.py``), saying why, when a source has changed since it was
compiled (``pip install -e .`` compiles again) or when ``FORMATION_PURE_PYTHON=1`` asks for it.
Where compiling is impossible or fails, the install is the pure Python one: the same code and
results, slower.

``FORMATION_PURE_PYTHON=1`` at install time skips compiling altogether.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
GROUP = "formation_message_path"  # the name of the shared library of the compiled modules

# the message path: the transports' callbacks (zenoh's, and the bus of a run in one process),
# the codec, the nodes and their inbox, the link model, the plant's dynamics and faults, its FMU
# robots' side of each tick, the reference plan, the base's numerics and latency histograms (the
# control laws stay Python: users write their own)
COMPILED = [
    "bus/codec.py",
    "bus/node.py",
    "bus/links.py",
    "bus/inbox.py",
    "bus/zenoh_transport.py",
    "bus/memory.py",
    "bus/receiver.py",
    "agents/node.py",
    "agents/inputs.py",
    "agents/running_law.py",
    "agents/reference.py",
    "plant/node.py",
    "plant/session.py",
    "plant/barrier.py",
    "plant/faults.py",
    "plant/timing.py",
    "plant/native.py",
    "plant/dynamics.py",
    "plant/backend.py",
    "plant/fmu/robot.py",
    "plant/fmu/host.py",
    "plant/fmu/isolated.py",
    "plant/fmu/host_process.py",
    "primitives/integrate.py",
    "primitives/geometry.py",
    "primitives/profiles.py",
    "primitives/stats.py",
]


# C written by hand: the lockstep messages' canonical msgpack (bus/codec.py checks anything else
# in Python, and everything wherever this is not built); the link model's 64-bit hashing
# (bus/links.py has it in Python too); an FMU robot's tick in one call and
# the channel between the plant and its FMU host (plant/fmu: fmpy's calls and a pipe where it is
# not built)
C_EXTENSIONS = {
    "bus._wire": "bus/_wire.c",
    "bus._mix": "bus/_mix.c",
    "plant.fmu._fmi_step": "plant/fmu/_fmi_step.c",
}


def _module(path: str) -> str:
    return path.removesuffix(".py").replace("/", ".")


def compiled_extensions() -> list:
    """mypyc's extensions for ``COMPILED``, or none (pure Python) if they cannot be made."""
    if os.environ.get("FORMATION_PURE_PYTHON") == "1":
        print("formation-cosim: FORMATION_PURE_PYTHON=1: not compiling", file=sys.stderr)
        return []
    said = io.StringIO()  # mypy's report, if it refuses the code
    try:
        from mypyc.build import mypycify

        with contextlib.redirect_stdout(said):
            exts = mypycify(
                [
                    "--explicit-package-bases",
                    "--ignore-missing-imports",
                    "--no-warn-unused-ignores",
                    *COMPILED,
                ],
                opt_level="3",
                group_name=GROUP,
            )
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - mypyc missing or refusing: install the Python
        lines = [line for line in said.getvalue().splitlines() if line.strip()][:5]
        why = "; ".join(lines) or f"{type(exc).__name__}: {exc}"
        print(
            f"formation-cosim: not compiling the message path ({why}); the pure Python code is "
            "installed",
            file=sys.stderr,
        )
        return []
    for ext in exts:
        ext.optional = (
            True  # no C compiler or headers: the Python code, which message_path.py notices
        )
        if sys.platform != "win32":
            # never fuse a * b + c into one rounding (GCC does on ARM by default): the compiled
            # arithmetic stays Python's, bit for bit, on every machine
            ext.extra_compile_args = [
                *ext.extra_compile_args,
                "-ffp-contract=off",
            ]  # (a list they share)
    for name, src in C_EXTENSIONS.items():
        exts.append(
            Extension(
                name,
                [src],
                optional=True,
                extra_compile_args=["-O2"] if sys.platform != "win32" else [],
            )
        )
    return exts


# the sources as they are compiled now (before anything can change them)
HASHES = {_module(p): hashlib.sha256((HERE / p).read_bytes()).hexdigest() for p in COMPILED}
C_HASHES = {
    name: hashlib.sha256((HERE / src).read_bytes()).hexdigest()
    for name, src in C_EXTENSIONS.items()
}


class BuildExt(build_ext):
    """Builds the extensions, then records what they were compiled from where they went: in the
    checkout for an editable install, in the wheel otherwise (a wheel built from a checkout
    leaves that checkout's record alone)."""

    def run(self) -> None:
        super().run()
        if self.extensions:
            library = Path(self.get_ext_fullpath(f"{GROUP}__mypyc"))
            record = library.parent / "formation" / "_compiled.json"
            record.parent.mkdir(parents=True, exist_ok=True)
            built = {n: h for n, h in C_HASHES.items() if Path(self.get_ext_fullpath(n)).exists()}
            record.write_text(
                json.dumps({"group": GROUP, "modules": HASHES, "c": built}, indent=1) + "\n"
            )


os.chdir(HERE)  # mypyc names modules by their paths from here
setup(ext_modules=compiled_extensions(), cmdclass={"build_ext": BuildExt})
