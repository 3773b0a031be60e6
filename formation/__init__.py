"""formation-cosim's application: the ``formation`` command, the layouts of a run, sweeps,
reports and exports. Nothing else of the project imports it.

Its Python API is loaded on first use (``from formation import run_inprocess``), so that
importing the package runs nothing: the entry points first choose which code runs the message
path (``formation.message_path.choose``), then import the rest.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# name -> the module that defines it
_API = {
    "RunResult": "formation.run.inprocess",
    "run_inprocess": "formation.run.inprocess",
    "run_processes": "formation.run.processes",
    "run_sweep": "formation.experiments.sweep",
    "summarize": "formation.observe.metrics",
    "Summary": "formation.observe.summary",
    "RunLayout": "formation.observe.layout",
    "report": "formation.observe.report",
    "export_csv": "formation.observe.export",
    "export_parquet": "formation.observe.export",
    "ring_scenario": "formation.experiments.generate",
}
__all__ = [
    "RunLayout",
    "RunResult",
    "Summary",
    "export_csv",
    "export_parquet",
    "report",
    "ring_scenario",
    "run_inprocess",
    "run_processes",
    "run_sweep",
    "summarize",
]


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'formation' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
