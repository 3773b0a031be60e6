"""The controllers: the control laws of the thesis (pure: no I/O), the contract every law
follows and its conformance checker, the agent node that runs one robot's law, and the
reference (the virtual leader) with its node."""

from agents.check import ControllerCheckError, check_controller
from agents.contract import (
    Controller,
    LawParams,
    NeighbourState,
    Observation,
    Output,
    ReferenceMotion,
    ReferenceState,
    RobotState,
    Stateless,
)
from agents.node import AgentNode
from agents.reference import ReferenceGenerator, ReferenceNode
from agents.running_law import build_law

__all__ = [
    "AgentNode",
    "Controller",
    "ControllerCheckError",
    "LawParams",
    "NeighbourState",
    "Observation",
    "Output",
    "ReferenceGenerator",
    "ReferenceMotion",
    "ReferenceNode",
    "ReferenceState",
    "RobotState",
    "Stateless",
    "build_law",
    "check_controller",
]
