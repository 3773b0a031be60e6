"""The plant: every robot's dynamics (native models or FMUs), the plant node that steps them in
lockstep, and the trace it writes (``Trace.load(run_dir)`` reads one back)."""

from plant.backend import Fleet, RobotBackend, make_backend, make_backends, resolve_fmus
from plant.dynamics import DynamicParams
from plant.faults import FaultPlan
from plant.native import DynamicRobot, KinematicRobot, SingleIntegrator
from plant.node import PlantNode
from plant.trace import TRACE_FILE, Trace, TraceWriter, read_records

__all__ = [
    "TRACE_FILE",
    "DynamicParams",
    "DynamicRobot",
    "FaultPlan",
    "Fleet",
    "KinematicRobot",
    "PlantNode",
    "RobotBackend",
    "SingleIntegrator",
    "Trace",
    "TraceWriter",
    "make_backend",
    "make_backends",
    "read_records",
    "resolve_fmus",
]
