"""Scenarios: the schema (frozen dataclasses, SI units), the TOML files shipped in this folder,
and the loader that turns a file and ``--set`` overrides into a validated ``Scenario``."""

from primitives.errors import ScenarioError
from scenarios.controllers import resolve_entry_point
from scenarios.graph import spectra
from scenarios.loader import (
    DEFAULT_SCENARIO,
    build_scenario,
    load_scenario,
    scenario_from_dict,
    scenario_path,
    shipped_scenarios,
)
from scenarios.schema import (
    ControllerSpec,
    EventSpec,
    GraphSpec,
    Outage,
    ReferenceSpec,
    RobotSpec,
    RunSpec,
    Scenario,
    TimeSpec,
)

__all__ = [
    "DEFAULT_SCENARIO",
    "ControllerSpec",
    "EventSpec",
    "GraphSpec",
    "Outage",
    "ReferenceSpec",
    "RobotSpec",
    "RunSpec",
    "Scenario",
    "ScenarioError",
    "TimeSpec",
    "build_scenario",
    "load_scenario",
    "resolve_entry_point",
    "scenario_from_dict",
    "scenario_path",
    "shipped_scenarios",
    "spectra",
]
