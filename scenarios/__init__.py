"""Scenario schema, files and loader. See ``scenarios/*.toml`` for the shipped scenarios."""

from formation.errors import ScenarioError
from scenarios.loader import (
    DEFAULT_SCENARIO,
    load_scenario,
    scenario_from_dict,
    scenario_path,
    shipped_scenarios,
)
from scenarios.schema import ControllerSpec, ReferenceSpec, RobotSpec, Scenario, TimeSpec

__all__ = [
    "DEFAULT_SCENARIO",
    "ControllerSpec",
    "ReferenceSpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "TimeSpec",
    "load_scenario",
    "scenario_from_dict",
    "scenario_path",
    "shipped_scenarios",
]
